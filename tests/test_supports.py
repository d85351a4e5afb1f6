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


def test_a_piece_cut_from_its_glued_base_rests_on_the_table():
    """A 2 x 2 x 0.5 cm glued box under gravity with every spring between its base (held)
    and the clay above cut, but those along the edge x = 0: a slab hinged there. Before the
    table pushed back on glued scenes' nodes it swung down through the table top, and the
    relaxation never converged (a 2 cm layer's pieces, cut along the plane above its
    floor, reached z = -4 cm). Reference: force balance on the penalty table, as for a
    resting body: the contact forces k_c * depth carry at most the weight, so no node is
    deeper than weight / k_c; and the slab lies on the table (its whole underside within
    that depth of z = 0), held off nothing else."""
    from _helpers import make_mech
    from tacrack.config import DryingConfig, SceneConfig, SupportConfig
    from tacrack.physics.lattice import build_box
    from tacrack.solvers.static import relax
    cfg = SceneConfig(name="t", size=(2.0, 2.0, 0.5), cell_size=0.25, gravity=True,
                      support=SupportConfig(kind="glued"),
                      drying=DryingConfig(threshold_spread=0.0)).validate()
    lat = build_box(cfg.size, cfg.cell_size, density=cfg.clay.density)
    mech = make_mech(lat, cfg)
    m, sn = mech.model, lat.spring_nodes
    base = m.x_rest[:, 2] < 1e-9
    hinge = (m.x_rest[sn[:, 0], 0] < 1e-9) & (m.x_rest[sn[:, 1], 0] < 1e-9)
    alive = mech.state.pull("spring_alive").astype(bool)
    cut = (base[sn[:, 0]] != base[sn[:, 1]]) & ~hinge
    assert cut.sum() > 100 and ((base[sn[:, 0]] != base[sn[:, 1]]) & hinge).sum() > 0
    alive[cut] = False
    mech.state.set("spring_alive", alive)
    mech.state.sync()
    relax(mech, tolerance=1e-6, max_newton=200)
    x = mech.x.to_numpy()
    k_c = cfg.support.contact_stiffness_factor * float(cfg.clay.stiffness(cfg.clay.shrink_limit,
                                                                         cfg.cell_size))
    depth = lat.node_mass.sum() * cfg.clay.gravity / k_c
    assert np.array_equal(x[base], m.x_rest[base])
    assert x[:, 2].min() >= -depth
    underside = np.abs(m.x_rest[:, 2] - cfg.cell_size) < 1e-9
    assert np.abs(x[underside, 2]).max() <= depth


def test_the_table_is_a_block_whose_edge_pushes_sideways():
    """The table is a solid block (top z = 0, edge x = table_x_max). A node inside it, below
    the top and near the edge, is pushed out through the nearer face: reference, the penalty
    energy 0.5 k_c d^2 with d the node's distance to the block's surface, which is
    continuous across the edge (a push through the top for every node with x <= edge made
    the energy jump there by 0.5 k_c z^2: the plate's relaxation stalled on a node of its
    overhang sagging past the edge). Checked: the energy on both sides of the edge, and the
    force against that closed form and against the energy's central difference."""
    import taichi as ti
    from _helpers import hold, make_mech, spring_lattice
    from tacrack.config import SceneConfig, SupportConfig
    edge = 2.0
    cfg = SceneConfig(name="t", size=(1.0, 1.0, 1.0), cell_size=1.0, gravity=False,
                      support=SupportConfig(kind="glued", table_x_max=edge)).validate()
    mech = make_mech(spring_lattice(1.0), cfg)
    k_c = mech.model.contact_k
    assert k_c > 0.0
    hold(mech, np.array([7, 0], dtype=np.int32))
    x0 = mech.x.to_numpy()
    xt = ti.Vector.ndarray(3, ti.f64, shape=2)

    def energy(p):
        x = x0.copy()
        x[1] = p
        xt.from_numpy(x)
        mech.geometry(xt)
        return mech.energy(xt)

    def force(p):
        x = x0.copy()
        x[1] = p
        mech.x.from_numpy(x)
        mech.geometry()
        mech.forces()
        return mech.force.to_numpy()[1]

    z, eps = -0.3, 1e-4
    inside, outside = np.array([edge - eps, 0.0, z]), np.array([edge + eps, 0.0, z])
    # continuous across the edge: 2 eps apart, the two sides differ by the spring's smooth
    # change (at most 2 eps |F_spring|, under 1e-4 of the old jump here) and the contact's
    # 0.5 k_c eps^2, not by the old jump 0.5 k_c z^2
    jump = abs(energy(inside) - energy(outside))
    assert jump < 1e-3 * 0.5 * k_c * z * z
    # inside the edge face by 0.05 cm, 0.3 cm under the top: pushed out along +x by k_c d;
    # 0.5 cm in from the edge, 0.1 cm under the top: pushed up. The force is the spring's
    # (k (l - L) along it, toward node 0) plus that push, and minus the energy's gradient
    k = float(mech.state.pull("spring_k")[0])
    rest = float(mech.state.pull("spring_rest")[0])
    for p, push in ((np.array([edge - 0.05, 0.0, z]), np.array([0.05, 0.0, 0.0])),
                    (np.array([edge - 0.5, 0.0, -0.1]), np.array([0.0, 0.0, 0.1]))):
        d = p - x0[0]
        l = np.linalg.norm(d)
        expected = -k * (l - rest) * d / l + k_c * push
        f = force(p)
        assert np.allclose(f, expected, rtol=1e-9, atol=1e-9 * k_c)
        step = 1e-6
        grad = np.array([(energy(p + step * e) - energy(p - step * e)) / (2 * step)
                         for e in np.eye(3)])
        assert np.allclose(f, -grad, rtol=1e-5, atol=1e-4 * k_c * np.linalg.norm(push))

