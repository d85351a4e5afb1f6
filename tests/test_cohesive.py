"""The cohesive spring (drying.threshold_scaling = 'cohesive', docs/fracture.md).

References: the saw-tooth of sequentially linear analysis (Rots et al. 2008): teeth whose
peaks lie on the linear softening envelope, the work dissipated being the stored energy
each stiffness drop frees (closed form, below); the crack band argument (Bazant and Oh
1983): the ductility that keeps the energy per crack area of the paper's cell, so the
lattice's G is h-independent; brittle (the paper's model, bit for bit) at h >= h_ref."""
import csv

import numpy as np
import pytest

from _helpers import own_stretch_criterion
from tacrack.config import DryingConfig, SceneConfig, SolverConfig
from tacrack.physics import fracture
from tacrack.physics.material import PAPER_CLAY
from tacrack.scenes import local_cube, with_changes
from tacrack.simulation import Simulation

H_REF = PAPER_CLAY.stiffness_reference_cell


@pytest.mark.parametrize("teeth", [2, 3, 4, 8])
@pytest.mark.parametrize("g", [1.3, 2.0, 5.0])
def test_teeth_peaks_lie_on_the_envelope_and_soften_monotonically(teeth, g):
    rho, s = fracture.teeth_tables(g, teeth)
    # force at a tooth's strain, over the peak force: s rho; the envelope (g - rho)/(g - 1)
    np.testing.assert_allclose(s * rho, (g - rho) / (g - 1.0), rtol=1e-14)
    assert rho[0] == 1.0 and s[0] == 1.0
    assert np.all(np.diff(rho) > 0) and np.all(np.diff(s) < 0) and s[-1] > 0


def test_teeth_work_closed_forms():
    # one tooth: the brittle spring, work 1 (in units of 1/2 k eps_c^2)
    assert fracture.teeth_work(3.0, 1) == 1.0
    # two teeth, g = 3: rho = (1, 2), s = (1, 1/4); work = (1 - 1/4) 1 + 1/4 * 4 = 1.75
    assert fracture.teeth_work(3.0, 2) == pytest.approx(1.75, rel=1e-15)
    # many teeth: the triangle under the envelope, 1/2 F_peak eps_f over 1/2 k eps_c^2 = g;
    # the saw-tooth lies below the envelope by O(1/teeth)
    w = fracture.teeth_work(3.0, 4000)
    assert 3.0 - 2.0 * 3.0 / 4000 < w < 3.0


@pytest.mark.parametrize("h", [0.25, 1 / 6, 0.125, 0.0625])
@pytest.mark.parametrize("teeth", [2, 4, 8])
def test_crack_band_keeps_the_reference_cells_energy_per_area(h, teeth):
    g = fracture.crack_band_ductility(h, H_REF, teeth)
    assert fracture.teeth_work(g, teeth) == pytest.approx(H_REF / h, rel=1e-12)
    for a in (1.0, 0.95, 0.89):  # wet to dry
        g_h = fracture.fracture_energy_per_area(PAPER_CLAY, h, a) * fracture.teeth_work(g, teeth)
        assert g_h == pytest.approx(fracture.fracture_energy_per_area(PAPER_CLAY, H_REF, a), rel=1e-12)


def test_coarser_than_the_reference_cell_is_brittle():
    assert fracture.crack_band_ductility(0.5, H_REF, 4) == 1.0
    assert fracture.crack_band_ductility(H_REF, H_REF, 4) == 1.0
    rho, s = fracture.teeth_tables(1.0, 4)
    assert rho.tolist() == [1.0] and s.tolist() == [1.0]


def _pulled_cube(scaling, factor):
    """One cube of the paper's clay at h = 0.25 (finer than the reference cell, so the
    cohesive spring softens), its top face pulled to ``factor`` times the height and held
    there (vertical edges stretch by ``factor``; wet clay's C(1) = 2.188)."""
    cfg = SceneConfig(name="test", size=(0.25, 0.25, 0.25), cell_size=0.25, gravity=False,
                      drying=DryingConfig(threshold_spread=0.0, threshold_scaling=scaling),
                      solver=SolverConfig(fracture="sequential")).validate()
    sim = Simulation(cfg)
    x = sim.mech.x.to_numpy()
    top = x[:, 2] > 0.125
    x[top, 2] = 0.25 * factor
    sim.mech.x.from_numpy(x)
    sim.state.node_held[top] = 4
    sim.state.changed("node_held")
    sim.state.sync()
    return sim


def _stretch(sim):
    x = sim.mech.x.to_numpy()
    sn = sim.lattice.spring_nodes
    length = np.linalg.norm(x[sn[:, 1]] - x[sn[:, 0]], axis=1)
    return length, length / sim.lattice.spring_rest_length


def test_a_spring_past_its_strength_softens_and_keeps_the_softer_force_law():
    c = float(PAPER_CLAY.critical_elongation(1.0))
    sim = _pulled_cube("cohesive", 2.3)
    m, st = sim.mech, sim.state
    rho, s = m.model.tooth_strain, m.model.tooth_stiffness
    assert len(rho) == 4  # the default teeth
    thresholds = 1.0 + (c - 1.0) * rho  # each tooth's critical stretch (wet clay, no spread)
    # 2.3 lies between the peak (2.188) and tooth 1's stretch (2.446): the verticals must end
    # on tooth 1, unbroken, and the other springs untouched (asserted below)
    sim.step(0.0)  # no drying at t = 0: relax and soften/break until nothing is past
    length, stretch = _stretch(sim)
    xr, sn = sim.lattice.node_position, sim.lattice.spring_nodes
    e = xr[sn[:, 1]] - xr[sn[:, 0]]
    vertical = (np.abs(e[:, 0]) + np.abs(e[:, 1]) < 1e-12)  # the vertical edges, pulled to 2.3 h
    assert np.all(stretch[vertical] > thresholds[0]) and np.all(stretch[~vertical] < thresholds[0])
    assert vertical.sum() == 4 and not st.spring_broken.any()
    assert np.all(st.spring_tooth[vertical] == 1) and np.all(st.spring_tooth[~vertical] == 0)
    # the softened spring's force: k s_1 (l - L), computed by the kernel, against numpy
    k, rest = st.pull("spring_k"), st.pull("spring_rest")
    np.testing.assert_allclose(m.spring_tension.to_numpy(),
                               k * s[st.spring_tooth] * (length - rest), rtol=1e-12)
    # the brittle spring breaks at the same pull
    brittle = _pulled_cube("fixed", 2.3)
    brittle.step(0.0)
    assert brittle.state.spring_broken.sum() == 4


def test_a_spring_pulled_past_its_last_tooth_breaks_having_passed_them_all():
    # a pull of 3x the height passes the last tooth's stretch (2.963 for wet clay, 4 teeth)
    sim = _pulled_cube("cohesive", 3.0)
    rho = sim.model.tooth_strain
    rounds = []
    sim.observers.append(lambda event, **info: rounds.append(event))
    sim.step(0.0)
    st = sim.state
    assert st.spring_broken.sum() == 4
    # each of the four verticals went through the teeth one round at a time (sequential
    # policy: one spring per round): 4 springs x 4 teeth threshold passes, the last breaks
    assert np.all(st.spring_tooth[st.spring_broken] == len(rho) - 1)
    assert rounds.count("break") == 4
    assert sim._events_this_step == 4 * len(rho)


def test_cohesive_at_the_reference_cell_is_the_papers_brittle_model_bit_for_bit(tmp_path):
    """At h = 0.5 >= h_ref the cohesive spring has one tooth: the run is the fixed one."""
    rows = {}
    for scaling in ("fixed", "cohesive"):
        cfg = with_changes(local_cube("tiny"), **{"drying.threshold_scaling": scaling})
        out = tmp_path / scaling
        Simulation(cfg, out_dir=out).run()
        with open(out / "metrics.csv") as fh:
            rows[scaling] = [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(fh)]
    assert rows["fixed"] == rows["cohesive"]
    assert int(rows["fixed"][-1]["broken_springs"]) > 0  # it did crack


def test_clamping_the_tangent_in_place_keeps_the_teeth_stiffness():
    """``clamp_tangent`` against ``geometry(clamp=True)`` (the reference) on a cohesive
    cube whose springs sit on softened teeth: a compressed spring's hb is k times its
    tooth's stiffness in both, bit for bit. Compressed springs come from pushing the top
    face down to 0.8 of the height after softening the verticals by a pull to 2.3."""
    sim = _pulled_cube("cohesive", 2.3)
    sim.step(0.0)  # the verticals soften onto tooth 1 (the test above)
    m, st = sim.mech, sim.state
    assert (st.spring_tooth > 0).any()
    x = m.x.to_numpy()
    top = x[:, 2] > 0.3
    x[top, 2] = 0.25 * 0.8
    m.x.from_numpy(x)
    m.geometry()
    assert (m.spring_ha.to_numpy() < 0).any()
    m.clamp_tangent()
    ha, hb = m.spring_ha.to_numpy(), m.spring_hb.to_numpy()
    m.geometry(clamp=True)
    assert np.array_equal(ha, m.spring_ha.to_numpy())
    assert np.array_equal(hb, m.spring_hb.to_numpy())


def test_a_frame_stores_the_stretch_over_the_teeth_threshold_the_solver_breaks_by(tmp_path):
    """A cohesive spring on tooth t is compared with 1 + (C - 1) rho_t, not with C: the
    snapshot carries the teeth's strains, so its compact frame and an export read from it
    carry the solver's own criterion (``mech.ratio()``, to float16 rounding, relative 2^-11,
    in the compact frame; to round-off in the export). The negative control, the base
    threshold C, is farther off than that on the softened springs."""
    from tacrack import recorder
    from tacrack.export import load_snapshot
    sim = _pulled_cube("cohesive", 2.3)
    sim.step(0.0)
    st = sim.state
    assert (st.spring_tooth == 1).sum() == 4  # the four verticals softened, unbroken
    sim.mech.geometry()
    want = sim.mech.ratio()
    full = sim.snapshot()
    assert "tooth_strain" in full and np.array_equal(full["tooth_strain"], sim.model.tooth_strain)
    back = recorder.expand_snapshot(recorder.compact_snapshot(full))
    tol = 2.0 ** -11 * np.abs(want) + 1e-12
    assert np.all(np.abs(back["spring_ratio"] - want) <= tol)
    path = tmp_path / "frame_00000.npz"
    np.savez(path, **full)
    exported = load_snapshot(path, sim.lattice).spring_ratio
    assert np.abs(exported - want).max() < 1e-12
    base = own_stretch_criterion(full)
    softened = st.spring_tooth == 1
    assert np.all(np.abs(base[softened] - want[softened]) > 10 * tol[softened])
