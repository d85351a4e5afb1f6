"""Supports. References: force balance of a body resting on a penalty table (the
contact forces carry the weight), and the glued base's held nodes."""
import numpy as np

from tacrack.physics.lattice import tet_signed_volume
from tacrack.scenes import local_cube, with_changes
from tacrack.simulation import Simulation


def test_resting_cube_lifts_at_the_corners_and_never_sinks_in():
    cfg = with_changes(local_cube("tiny"), hours=14.0, **{"support.kind": "resting"})
    sim = Simulation(cfg)
    sim.run()
    m, lat = sim.model, sim.lattice
    x = sim.mech.x.to_numpy()
    base = m.x_rest[:, 2] < 1e-9
    weight = lat.node_mass.sum() * cfg.clay.gravity
    # every node is checked against the table: the contact forces k_c * depth sum to
    # the weight, so no node can be deeper than weight / k_c
    assert x[:, 2].min() >= -weight / m.contact_k
    # the drying skin curls the base up at its corners (MODEL.md section 9: ~1.5 mm),
    # while its middle stays on the table
    corner = base & np.isin(m.x_rest[:, 0], [0, 4]) & np.isin(m.x_rest[:, 1], [0, 4])
    centre = base & (np.abs(m.x_rest[:, 0] - 2) < 1e-9) & (np.abs(m.x_rest[:, 1] - 2) < 1e-9)
    assert x[corner, 2].min() > weight / m.contact_k
    assert x[centre, 2].max() < weight / m.contact_k
    # no tet has turned inside out
    assert (tet_signed_volume(x, lat.tet_nodes) > 0).all()


def test_glued_base_holds_and_its_springs_never_break():
    cfg = with_changes(local_cube("tiny"), hours=14.0)
    sim = Simulation(cfg)
    sim.run()
    m = sim.model
    base = m.x_rest[:, 2] < 1e-9
    assert np.array_equal(sim.mech.x.to_numpy()[base], m.x_rest[base])
    sn = sim.lattice.spring_nodes
    both_held = base[sn[:, 0]] & base[sn[:, 1]]
    assert both_held.sum() > 0
    broken = sim.result.broken_set()
    assert len(broken) > 0
    assert not broken & set(np.nonzero(both_held)[0].tolist())


def test_held_sides_layer_under_gravity_runs_past_onset():
    """A 4 x 4 x 0.5 cm glued layer with infinite-layer sides, gravity on, past its first
    breaks (10.75 h): it used to fail there ("relaxation did not converge") because
    pieces hanging only on sideways-held side nodes counted as supported and fell
    (tip sag 35,810 cm). Reference: nothing in a glued layer can move down by more than
    the layer's own sag under gravity, far below a cell (h = 0.25 cm)."""
    from tacrack.physics.supports import HELD_X, HELD_Z, supporting_nodes
    held = np.array([0, HELD_X, HELD_Z, 7])
    assert supporting_nodes(held, np.zeros(4)).tolist() == [False, False, True, True]
    cfg = with_changes(local_cube("tiny"), size=(4.0, 4.0, 0.5), cell_size=0.25,
                       hours=13.0, frame_every_h=1.0, gravity=True, **{"drying.hold_sides": True})
    sim = Simulation(cfg)
    res = sim.run()
    assert res.first_break_h <= 11.0 and res.frames[-1].broken_springs > 0
    x = sim.mech.x.to_numpy()
    assert np.isfinite(x).all()
    assert (sim.model.x_rest[:, 2] - x[:, 2]).max() < 0.1 * cfg.cell_size
