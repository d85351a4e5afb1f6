"""The tangent per adjacency entry (``solver.tangent_layout = 'entry'``): the CG's tangent
products read each spring's direction and coefficients from a copy made per CSR entry, in
the order the product reads them, instead of through the adjacency's spring index.

References: the copy is made of the springs' own values (w = sqrt(hb) d and ha, to the
storage's rounding, in either storage), kept up to date through the passes that change them
(geometry, the in-place clamp, the dead springs' clear); the product from it is the
per-spring product up to the rounding of w and the order of the floating-point operations
(Taichi compiles with fast math, so LLVM may reassociate the sums differently in the two
kernels: a bound of a few units of round-off of the terms' magnitudes); the clamped
product (the multigrid smoother's operator) likewise; a whole run breaks the same
springs."""
import numpy as np
import pytest
import taichi as ti

from _helpers import dry_all_uniformly, free_config, hold
from tacrack.config import SceneConfig, SolverConfig
from tacrack.model import build_model
from tacrack.physics.lattice import build_box
from tacrack.scenes import get_scene, with_changes
from tacrack.simulation import Simulation
from tacrack.solvers import kernels as K
from tacrack.solvers.ops import Mechanics
from tacrack.solvers.static import relax
from tacrack.state import new_state

EPS = np.finfo(np.float64).eps


def _strained_box(precision: str, layout: str):
    """A 2 x 2 x 1 cm box at h = 0.25, glued base, every spring dried 15 h and relaxed:
    tensions of both signs (ha < 0 on compressed springs, so the clamp has work)."""
    cfg = free_config((2.0, 2.0, 1.0), 0.25, gravity=True)
    lat = build_box(cfg.size, cfg.cell_size, density=cfg.clay.density)
    model = build_model(lat, cfg)
    state = new_state(model)
    mech = Mechanics(model, state, precision=precision, layout=layout)
    hold(mech, (model.x_rest[:, 2] < 1e-9).astype(np.int32) * 7)
    dry_all_uniformly(mech, 15.0)
    relax(mech, tolerance=1e-6)
    mech.geometry()
    return model, mech, lat.spring_nodes


def _expected_entries(model, mech):
    """(sqrt(hb) d, ha) per CSR entry from the springs' stored values, in f64."""
    spr = model.dev.csr_spring.to_numpy()
    d = mech.spring_dir.to_numpy()[spr].astype(np.float64)
    hb = mech.spring_hb.to_numpy()[spr].astype(np.float64)
    assert (hb >= 0.0).all()  # hb = k L / l: the layout rests on it
    return np.concatenate([np.sqrt(hb)[:, None] * d,
                           mech.spring_ha.to_numpy()[spr, None].astype(np.float64)], axis=1)


def _same_entries(got, mech, model):
    """The copy equals the springs' values rounded once to the storage (a rounding of a
    correctly rounded f64 value: at most one unit of the storage's last place, plus the
    f64 product's own few ulps)."""
    want = _expected_entries(model, mech)
    eps = np.finfo(got.dtype).eps
    return np.all(np.abs(got.astype(np.float64) - want) <= 2 * eps * np.abs(want) + 1e-300)


@pytest.mark.parametrize("precision", ["f64", "f32"])
def test_the_entry_copy_is_the_springs_values_and_follows_every_pass_that_changes_them(precision):
    model, mech, _ = _strained_box(precision, "entry")
    entries, _, _ = mech.tangent_coefs()
    got = entries.to_numpy()
    assert got.dtype == (np.float32 if precision == "f32" else np.float64)
    assert got.shape == (2 * model.spring_count, 4)
    assert _same_entries(got, mech, model)
    # the clamp changes the compressed springs' ha and hb: the copy follows
    assert (got[:, 3] < 0).any()
    mech.clamp_tangent()
    clamped = mech.tangent_coefs()[0].to_numpy()
    assert _same_entries(clamped, mech, model) and not _same_entries(got, mech, model)
    assert (clamped[:, 3] >= 0).all()
    # dead springs' entries zeroed by the clear as the geometry pass would
    dead = np.arange(0, model.spring_count, 7)
    mech.clear_springs(dead)
    cleared = mech.tangent_coefs()[0].to_numpy()
    assert _same_entries(cleared, mech, model)
    on_dead = np.isin(model.dev.csr_spring.to_numpy(), dead)
    assert on_dead.sum() == 2 * len(dead) and not cleared[on_dead].any()
    # negative control: a geometry pass at other positions without asking for the
    # coefficients leaves the copy as it was, so the refresh above is what kept it current
    x = mech.x.to_numpy()
    moved = ti.Vector.ndarray(3, ti.f64, shape=len(x))
    moved.from_numpy(x * 1.01)
    mech.geometry(moved)
    assert not _same_entries(mech.entry_tangent.to_numpy(), mech, model)
    assert _same_entries(mech.tangent_coefs()[0].to_numpy(), mech, model)


def _term_scale(mech, p_np, sn):
    """Per node, the sum of its springs' terms' magnitudes (|ha| + |hb|) |dp|: what a
    rounding bound of its row is relative to."""
    ha, hb = mech.spring_ha.to_numpy(), mech.spring_hb.to_numpy()
    mag = (np.abs(ha) + np.abs(hb)) * np.linalg.norm(p_np[sn[:, 0]] - p_np[sn[:, 1]], axis=1)
    scale = np.zeros(len(p_np))
    np.add.at(scale, sn[:, 0], mag)
    np.add.at(scale, sn[:, 1], mag)
    return scale


@pytest.mark.parametrize("precision", ["f64", "f32"])
def test_the_product_from_entries_is_the_per_spring_product_to_roundoff(precision):
    model, by_entry, sn = _strained_box(precision, "entry")
    by_spring = Mechanics(model, by_entry.state, precision=precision)
    by_spring.geometry()
    rng = np.random.default_rng(5)
    p_np = rng.standard_normal((model.node_count, 3))
    p = ti.Vector.ndarray(3, ti.f64, shape=model.node_count)
    p.from_numpy(p_np)
    q = [ti.Vector.ndarray(3, ti.f64, shape=model.node_count) for _ in range(2)]
    pq_e = by_entry.tangent_apply(p, q[0], 0.0)
    pq_s = by_spring.tangent_apply(p, q[1], 0.0)
    qe, qs = q[0].to_numpy(), q[1].to_numpy()
    # each node's row is a sum of its springs' terms ha dp + hb d (d . dp) (at most 14 a
    # node here); any order of those sums and products differs by at most (terms + 3) eps
    # times the sum of the terms' magnitudes (the standard bound for recursive summation)
    scale = _term_scale(by_spring, p_np, sn)
    # times the sum of the terms' magnitudes (the standard bound for recursive summation);
    # the entry's w = sqrt(hb) d is rounded once to the storage (half a unit of its last
    # place per component, on top of the f64 square root's and product's own), and the term
    # (w . dp) w carries it twice: at most 3 of the storage's eps more
    bound = 17 * EPS + 3 * np.finfo(_STORAGE[precision]).eps
    diff = np.linalg.norm(qe - qs, axis=1)
    assert np.all(diff <= bound * scale + 1e-300)
    assert abs(pq_e - pq_s) <= bound * float(np.abs(p_np).sum(axis=1) @ scale)
    assert np.abs(qs).max() > 0.0


_STORAGE = {"f64": np.float64, "f32": np.float32}


@ti.kernel
def _psd_apply(p: ti.types.ndarray(), q: ti.types.ndarray(), x: ti.types.ndarray(),
               node_mass: ti.types.ndarray(), node_fixed: ti.types.ndarray(),
               anchor_k: ti.types.ndarray(), csr_offset: ti.types.ndarray(),
               csr_neighbour: ti.types.ndarray(), csr_spring: ti.types.ndarray(),
               spring_dir: ti.types.ndarray(), spring_ha: ti.types.ndarray(),
               spring_hb: ti.types.ndarray(), table_z: ti.f64, table_x_max: ti.f64,
               contact_k: ti.f64):
    """q = K_psd p through ``kernels._row`` with the clamp (the multigrid smoother's
    operator, which the solver applies to the per-entry tangent when it has one)."""
    for i in x:
        q[i] = K._row(i, p, False, 0, True, x, node_mass, node_fixed, anchor_k, csr_offset,
                      csr_neighbour, csr_spring, spring_dir, spring_ha, spring_hb, table_z,
                      table_x_max, contact_k, 0.0)


@pytest.mark.parametrize("precision", ["f64", "f32"])
def test_the_clamped_product_from_entries_is_the_per_spring_one_to_roundoff(precision):
    """Reference: K_psd p from the springs' arrays (ha < 0 set to 0, hb to hb + ha, the
    block-Jacobi blocks' operator) against the entries' (1 + ha / |w|^2) (w . dp) w. The
    box has compressed springs (ha < 0), so the clamp's branch runs; the exact product
    from the same entries, which does not clamp, is the negative control."""
    model, by_entry, sn = _strained_box(precision, "entry")
    by_spring = Mechanics(model, by_entry.state, precision=precision)
    by_spring.geometry()
    assert (by_spring.spring_ha.to_numpy() < 0).sum() > 10
    rng = np.random.default_rng(6)
    p_np = rng.standard_normal((model.node_count, 3))
    p = ti.Vector.ndarray(3, ti.f64, shape=model.node_count)
    p.from_numpy(p_np)
    q = [ti.Vector.ndarray(3, ti.f64, shape=model.node_count) for _ in range(2)]
    m = model.dev
    for mech, out in ((by_entry, q[0]), (by_spring, q[1])):
        _psd_apply(p, out, mech.x, m.node_mass, mech.node_fixed, mech.anchor_k_eff,
                   m.csr_offset, m.csr_neighbour, m.csr_spring, *mech.tangent_coefs(),
                   *mech.table_args())
    qe, qs = q[0].to_numpy(), q[1].to_numpy()
    # as the exact product's bound, plus the clamp's factor: ha / |w|^2 with |w|^2 = hb |d|^2
    # rounded (|d| = 1 to the storage's rounding): a few more of the storage's eps
    scale = _term_scale(by_spring, p_np, sn)
    bound = 17 * EPS + 6 * np.finfo(_STORAGE[precision]).eps
    assert np.all(np.linalg.norm(qe - qs, axis=1) <= bound * scale + 1e-300)
    exact = ti.Vector.ndarray(3, ti.f64, shape=model.node_count)
    by_entry.tangent_apply(p, exact, 0.0)
    assert np.linalg.norm(exact.to_numpy() - qs, axis=1).max() > 1e3 * bound * scale.max()


def test_a_run_with_entries_breaks_the_same_springs():
    """The 12-cube to 16 h with the loose local setting and the additive multigrid (the
    tangent in every CG iteration, and in the V-cycle's coarse levels' setup only through
    the per-spring arrays): the same springs break at the same times, and the positions
    agree to far below the Newton tolerance's displacement."""
    base = get_scene("cube", "default")
    runs = {}
    for layout in ("spring", "entry"):
        cfg = with_changes(base, cell_size=base.size[0] / 12, hours=16.0,
                           **{"solver.fracture": "local", "solver.local_radius": 1,
                              "solver.drying_step_h": 0.25, "solver.preconditioner": "multigrid",
                              "solver.multigrid_cycle": "additive", "solver.break_reduction": 0.1,
                              "solver.tangent_layout": layout})
        sim = Simulation(cfg)
        sim.run()
        runs[layout] = sim
    s, e = runs["spring"], runs["entry"]
    assert len(s.result.breaks) > 20
    assert [(b.time_h, sorted(b.springs.tolist())) for b in s.result.breaks] == [
        (b.time_h, sorted(b.springs.tolist())) for b in e.result.breaks]
    dx = np.abs(s.state.pull("x") - e.state.pull("x")).max()
    assert dx < 1e-6 * base.size[0] / 12


def test_an_unknown_layout_is_refused():
    with pytest.raises(ValueError, match="tangent_layout"):
        SceneConfig(name="t", size=(1.0, 1.0, 1.0), cell_size=0.5,
                    solver=SolverConfig(tangent_layout="csr")).validate()
