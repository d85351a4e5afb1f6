"""The multigrid preconditioner (solver.preconditioner = 'multigrid', issue 11 item 2):
symmetric positive definite, the same solutions and equilibria as block-Jacobi, fewer
iterations, the same equilibria with the hierarchy lagged through breaks and freezes or
rebuilt, rebuilt when the rule says it is stale, the same iterates on both PCG paths."""
import math

import numpy as np
import pytest
import taichi as ti

from tacrack.config import DryingConfig, SceneConfig, SupportConfig
from tacrack.physics.lattice import build_box
from tacrack.scenes import CUBE_SIZE_CM, local_cube, with_changes
from tacrack.simulation import Simulation
from tacrack.solvers import multigrid as MG
from tacrack.solvers.newton import NewtonPCG, NewtonSettings
from tests._helpers import dry_all_uniformly, make_mech, table_push

EPS = np.finfo(np.float64).eps
TOL = 1e-6


def _resting_cube(cells: int):
    """A cube of ``cells`` a side resting on the table (contact and friction anchors on its
    base nodes), under gravity, dried uniformly for 5 h (springs in tension and compression),
    with partial masks (x held on one node, y on another, z on a third) and two frozen nodes:
    every kind of term the tangent has."""
    h = 0.5
    cfg = SceneConfig(name="mg", size=(cells * h,) * 3, cell_size=h, gravity=True,
                      support=SupportConfig(kind="resting"),
                      drying=DryingConfig(threshold_spread=0.0)).validate()
    lat = build_box(cfg.size, h, density=cfg.clay.density)
    mech = make_mech(lat, cfg)
    top = np.nonzero(lat.node_grid[:, 2] == lat.node_grid[:, 2].max())[0]
    held = np.zeros(lat.node_count, np.int32)
    held[top[:3]] = (1, 2, 4)
    mech.state.set("node_held", held)
    frozen = np.zeros(lat.node_count, bool)
    frozen[top[-2:]] = True
    mech.state.set("node_frozen", frozen)
    mech.state.sync()
    dry_all_uniformly(mech, 5.0)
    return mech, lat


def _newton(mech, preconditioner, every=16):
    return NewtonPCG(mech, NewtonSettings(tolerance=TOL, max_newton=60, cg_tolerance=0.1,
                                          cg_check_every=every, preconditioner=preconditioner))


def _free_dofs(mech):
    fixed = mech.node_fixed.to_numpy()
    return np.stack([((fixed >> c) & 1) == 0 for c in range(3)], axis=1).ravel()


def _apply(newton, vec, post=True):
    """B vec with the multigrid's current setup (vec (N, 3), masked)."""
    newton.cg_r.from_numpy(vec)
    newton.cg_scalars.from_numpy(np.zeros(8))
    newton.multigrid.apply(newton.cg_r, newton.cg_z, newton.precond, newton.cg_scalars,
                           post=post)
    return newton.cg_z.to_numpy()


def _setup(newton, damp=0.0):
    mech = newton.mech
    mech.geometry()
    mech.forces()
    mech.block_jacobi(newton.precond, damp)
    newton.multigrid.setup(damp)
    newton.multigrid.damp = damp


def _dense_tangent(mech, damp=0.0):
    """The exact tangent (K + damp M) on the free dofs, column by column from the kernel."""
    n = mech.node_count
    free = _free_dofs(mech)
    cols = []
    p, q = ti.Vector.ndarray(3, ti.f64, shape=n), ti.Vector.ndarray(3, ti.f64, shape=n)
    for k in np.nonzero(free)[0]:
        e = np.zeros(3 * n)
        e[k] = 1.0
        p.from_numpy(e.reshape(n, 3))
        mech.tangent_apply(p, q, damp)
        cols.append(q.to_numpy().ravel()[free])
    return np.array(cols).T


@pytest.mark.parametrize("additive, first_dense, cases", [
    (0, MG.FIRST, ((8, 2), (12, MG.FIRST))),
    (1, 2, ((12, 3), (16, MG.FIRST_ADDITIVE))),
], ids=["v-cycle", "additive"])
def test_the_cycle_is_symmetric_positive_definite(additive, first_dense, cases):
    """The V-cycle, and the additive cycle (``solver.multigrid_cycle = 'additive'``: B =
    c D^-1 + F P0 B1 P0^T F, F the current masks, B1 the coarse levels' V-cycle). On a 4^3
    cube (fine level + dense coarsest) B is built column by column: symmetric to rounding and
    positive definite on the free dofs. Rounding: every entry of B is a sum of products along
    the cycle whose terms are at most max|B| in size, through some 10^2 operations, each good
    to eps; so |B - B^T| <= 10^3 eps max|B| (a factor 10 to spare). On larger cubes with
    block-CSR levels between (V-cycle: 8^3 with 2^3 first aggregates, 12^3 with the default
    3^3; additive: 12^3 with 3^3, 16^3 with its default 5^3) (Ba).b = a.(Bb) for random a, b
    to the same bound relative to |Ba| |b|; the same check fails for a cycle made unsymmetric
    (post-smoothing dropped: the additive cycle's is on the coarse levels only)."""
    mech, lat = _resting_cube(4)
    newton = _newton(mech, "multigrid")
    newton.multigrid = MG.Multigrid(mech, additive=additive, first=first_dense)
    _setup(newton)
    assert len(newton.multigrid.levels) == 1 and newton.multigrid.levels[0].dense
    free = _free_dofs(mech)
    n = mech.node_count
    cols = []
    for k in np.nonzero(free)[0]:
        e = np.zeros(3 * n)
        e[k] = 1.0
        cols.append(_apply(newton, e.reshape(n, 3)).ravel())
    b = np.array(cols).T  # (3n, free)
    assert np.abs(b[~free]).max() == 0.0  # held components stay held
    b = b[free]
    assert np.abs(b - b.T).max() <= 1e3 * EPS * np.abs(b).max()
    w = np.linalg.eigvalsh(0.5 * (b + b.T))
    assert w.min() > 0.0 and w.min() > 1e3 * EPS * w.max()  # definite beyond rounding

    for cells, first in cases:  # with block-CSR levels
        mech, lat = _resting_cube(cells)
        newton = _newton(mech, "multigrid")
        newton.multigrid = MG.Multigrid(mech, additive=additive, first=first)
        _setup(newton)
        assert len(newton.multigrid.levels) >= 2 and not newton.multigrid.levels[0].dense
        rng = np.random.default_rng(0)
        mask = _free_dofs(mech).reshape(-1, 3)

        def asym(apply):
            worst = 0.0
            for _ in range(3):
                a, c = rng.standard_normal((2, mech.node_count, 3)) * mask
                ba, bc = apply(a), apply(c)
                assert (ba * a).sum() > 0.0
                worst = max(worst, abs((ba * c).sum() - (a * bc).sum())
                            / (np.linalg.norm(ba) * np.linalg.norm(c)))
            return worst

        assert asym(lambda v: _apply(newton, v)) <= 1e3 * EPS
        # the same cycle without its post-smoothing (``post=False``): not symmetric
        assert asym(lambda v: _apply(newton, v, post=False)) > 1e-6  # 10^9 x the bound


def _level_one_reference(mech, mg, damp, leave_out=None):
    """P^T A P in numpy, with A = K_psd + the node terms + damp M written out densely from
    the springs' stored geometry (``_dense_tangent``'s operator, ha clamped at 0) and P the
    rigid motions of level 1's aggregates (centre the mean of the members, arm over the
    aggregate's side, held rows zero), computed here from positions and masks; and the same
    with every term taken by its absolute value (the rounding bound's sum; an arm as its
    size plus its own rounding's). ``leave_out``:
    a spring left out (the negative control)."""
    lv = mg.levels[0]
    n = mech.node_count
    x = mech.x.to_numpy()
    fixed = mech.node_fixed.to_numpy()
    free = np.stack([((fixed >> c) & 1) == 0 for c in range(3)], axis=1).astype(float)
    d = mech.spring_dir.to_numpy()
    ha0, hb0 = mech.spring_ha.to_numpy(), mech.spring_hb.to_numpy()
    ha = np.maximum(ha0, 0.0)
    hb = ha0 + hb0 - ha
    ks = ha[:, None, None] * np.eye(3) + hb[:, None, None] * d[:, :, None] * d[:, None, :]
    ks_abs = np.abs(ha)[:, None, None] * np.eye(3) + (np.abs(hb)[:, None, None]
                                                       * np.abs(d[:, :, None] * d[:, None, :]))
    if leave_out is not None:
        ks[leave_out] = 0.0
    a, b = mech.model.lattice.spring_nodes.T
    dense, dense_abs = np.zeros((n, 3, n, 3)), np.zeros((n, 3, n, 3))
    for out, k in ((dense, ks), (dense_abs, ks_abs)):
        np.add.at(out, (a, slice(None), a), k)
        np.add.at(out, (b, slice(None), b), k)
        np.add.at(out, (a, slice(None), b), -k if out is dense else k)
        np.add.at(out, (b, slice(None), a), -k if out is dense else k)
    table_z, table_x_max, contact_k = mech.table_args()
    anchor = mech.anchor_k_eff.to_numpy()
    push = table_push(x, table_z, table_x_max)
    contact = np.where(push > 0.0, contact_k, 0.0)
    diag = (np.stack([anchor + contact[:, 0], anchor, contact[:, 1]], axis=1)
            + damp * mech.model.dev.node_mass.to_numpy()[:, None])
    idx = np.arange(n)
    for c in range(3):
        dense[idx, c, idx, c] += diag[:, c]
        dense_abs[idx, c, idx, c] += np.abs(diag[:, c])
    centre = np.zeros((lv.count, 3))
    np.add.at(centre, lv.agg, x)
    centre /= np.bincount(lv.agg, minlength=lv.count)[:, None]
    arm = (x - centre[lv.agg]) / lv.size
    prol = np.zeros((n, 3, lv.count, 6))
    for c in range(3):
        prol[idx, c, lv.agg, c] = free[:, c]
    cross = np.zeros((n, 3, 3))
    cross[:, 0, 1], cross[:, 0, 2] = -arm[:, 2], arm[:, 1]
    cross[:, 1, 0], cross[:, 1, 2] = arm[:, 2], -arm[:, 0]
    cross[:, 2, 0], cross[:, 2, 1] = -arm[:, 1], arm[:, 0]
    for c in range(3):
        prol[idx, c, lv.agg, 3:] = -free[:, c, None] * cross[:, c, :]
    p = prol.reshape(3 * n, 6 * lv.count)
    ref = (p.T @ dense.reshape(3 * n, 3 * n) @ p).reshape(lv.count, 6, lv.count, 6)
    # an arm is a difference of positions over the side: rounded to eps |x| / size, not to
    # eps |arm|, so the rounding budget takes each arm as |arm| + 2 max|x| / size
    big = np.abs(arm) + 2.0 * np.abs(x).max() / lv.size
    prol_abs = np.abs(prol)
    for c in range(3):
        for k in range(3):
            if k != c:
                prol_abs[idx, c, lv.agg, 3 + k] = free[:, c] * big[:, 3 - c - k]
    p_abs = prol_abs.reshape(3 * n, 6 * lv.count)
    ref_abs = (p_abs.T @ dense_abs.reshape(3 * n, 3 * n) @ p_abs).reshape(
        lv.count, 6, lv.count, 6)
    return ref, ref_abs


@pytest.mark.parametrize("first", [2, 3])
def test_the_first_coarse_operator_is_the_galerkin_product_of_the_tangent(first):
    """Level 1's blocks (``assemble_springs``: a spring inside an aggregate as one term,
    across two as four; ``assemble_nodes``) against P^T A P written out densely in numpy
    (``_level_one_reference``) on the 6^3 resting cube (partial masks, frozen nodes, anchors),
    its positions disturbed by 3 % of h (springs in tension and in compression, base nodes
    in contact with the table), 10 springs broken and damp > 0. Reference: each entry is a
    sum of at most a few thousand products (the springs and nodes of two aggregates, each
    spring's 3 x 3 block times two prolongator rows), each summed term good to a few eps of
    its size, so |error| <= n eps sum |terms| (the classic bound on a recursive sum; n < 10^3
    terms in one block here); the bound 10^3 eps times the entry's sum of absolute terms,
    in which each arm counts as |arm| + 2 max|x| / side (an arm is a difference of positions
    over the side, so it is rounded to eps |x| / side: two computations of it differ by that).
    Negative control: the same reference with one spring left out misses the assembly by
    more than that bound."""
    mech, lat = _resting_cube(6)
    rng = np.random.default_rng(3)
    x = mech.state.pull("x") + 0.03 * 0.5 * rng.standard_normal((lat.node_count, 3))
    mech.state.set("x", x)
    alive = mech.state.spring_alive.copy()
    alive[rng.choice(len(alive), 10, replace=False)] = False
    mech.state.set("spring_alive", alive)
    mech.state.sync()
    newton = _newton(mech, "multigrid")
    newton.multigrid = mg = MG.Multigrid(mech, first=first)
    mech.geometry()
    assert mech.spring_ha.to_numpy().min() < 0.0 < mech.spring_ha.to_numpy().max()
    table_z = mech.table_args()[0]
    assert (mech.x.to_numpy()[:, 2] < table_z).any()  # some nodes in contact
    damp = 0.3 * mech.model.damp_unit
    mg.setup(damp)
    lv = mg.levels[0]
    assert (lv.term_code < 0).any() and (lv.term_code >= 0).any()
    got = np.zeros((lv.count, 6, lv.count, 6))
    got[lv.rows, :, lv.cols, :] = lv.dev["val"].to_numpy()
    ref, ref_abs = _level_one_reference(mech, mg, damp)
    bound = 1e3 * EPS * ref_abs
    assert np.all(np.abs(got - ref) <= bound)
    assert np.abs(ref).max() > 1e6 * bound.max()  # the bound is far below the entries
    inside = np.nonzero(alive & (lv.agg[lat.spring_nodes[:, 0]] == lv.agg[lat.spring_nodes[:, 1]]))[0]
    across = np.nonzero(alive & (lv.agg[lat.spring_nodes[:, 0]] != lv.agg[lat.spring_nodes[:, 1]]))[0]
    for s in (inside[0], across[0]):  # one spring of each kind of term left out: seen
        miss, _ = _level_one_reference(mech, mg, damp, leave_out=s)
        assert np.any(np.abs(got - miss) > bound)


def _equilibrium_bound(mech, kmat, tol_scale):
    """Largest position error of a relaxation that met RMS(f) <= TOL x RMS(scale): the
    residual's 2-norm is at most sqrt(N_free) TOL RMS(scale), and |dx| <= |f| / lambda_min of
    the tangent (near the equilibrium, to first order); two such solutions differ by twice it."""
    lam = np.linalg.eigvalsh(kmat).min()
    assert lam > 0.0
    return 2.0 * np.sqrt(mech.free_count) * TOL * tol_scale / lam


def test_pcg_and_relaxation_match_block_jacobi_after_breaks_and_freezes():
    """On the 4^3 resting cube with 12 springs broken and two more nodes frozen after a first
    relaxation, a relaxation with multigrid ends within the bound of ``_equilibrium_bound``
    of the block-Jacobi one, both with the hierarchy rebuilt before every PCG solve
    (``max_age = 1``) and with it lagged (never rebuilt: the coarse levels still hold the
    broken springs and the frozen nodes' old rows; the prolongation masks the new ones);
    and one PCG solve from the same state gives the block-Jacobi solution to within kappa(A)
    times the two solutions' relative residuals (|du| / |u| <= kappa (|r1| + |r2|) / |f|,
    A du = r1 - r2)."""
    results = {}
    for pc in ("jacobi", "lagged", "rebuilt", "additive"):
        mech, lat = _resting_cube(4)
        newton = _newton(mech, "jacobi" if pc == "jacobi" else "multigrid")
        if pc == "additive":  # the additive cycle, its hierarchy rebuilt by the default rule
            newton.multigrid = MG.Multigrid(mech, additive=1, first=2)
        elif pc != "jacobi":
            newton.multigrid.growth, newton.multigrid.max_age = (
                (1e300, 0) if pc == "lagged" else (1.5, 1))
        newton.solve()
        first = newton.multigrid.setups if pc != "jacobi" else 0
        alive = mech.state.spring_alive.copy()
        alive[np.arange(5, len(alive), len(alive) // 12)[:12]] = False
        mech.state.set("spring_alive", alive)
        frozen = mech.state.node_frozen.copy()
        frozen[[10, 20]] = True
        mech.state.set("node_frozen", frozen)
        mech.state.sync()
        xf_before = mech.state.pull("x")[[10, 20]]
        r = newton.solve()
        assert r.residual <= TOL
        if pc == "lagged":
            assert newton.multigrid.setups == 1  # built once, before the breaks
            # the frozen nodes do not move although the hierarchy's prolongation predates them
            assert np.array_equal(mech.state.pull("x")[[10, 20]], xf_before)
        if pc == "rebuilt":
            assert newton.multigrid.setups > first  # rebuilt after the breaks
        results[pc] = (mech, newton, mech.state.pull("x"))
    mech, _, xj = results["jacobi"]
    mech.geometry()
    _, scale = mech.forces()
    kmat = _dense_tangent(mech)
    bound = _equilibrium_bound(mech, kmat, scale)
    for pc in ("lagged", "rebuilt", "additive"):
        xm = results[pc][2]
        assert np.abs(xm - xj).max() <= bound
        assert np.abs(xm - xj).max() > 0.0  # two different paths, not one solver twice
    del results["lagged"], results["additive"]
    results["multigrid"] = results.pop("rebuilt")

    # one linear solve from a disturbed state, both preconditioners, the same rhs
    sols = {}
    for pc, (m2, newton, _) in results.items():
        m2.state.set("x", xj + 1e-3 * np.sin(np.arange(xj.size)).reshape(xj.shape))
        m2.geometry(clamp=True)
        m2.forces()
        m2.block_jacobi(newton.precond, 0.0)
        if pc == "multigrid":
            newton.multigrid.setup(0.0)
            newton.multigrid.damp = 0.0
        u, iters, _ = newton.pcg(m2.force, 1e-10, 0.0)
        f = m2.force.to_numpy()
        q = ti.Vector.ndarray(3, ti.f64, shape=m2.node_count)
        m2.tangent_apply(u, q, 0.0)
        sols[pc] = (u.to_numpy(), np.linalg.norm(f - q.to_numpy()), np.linalg.norm(f), iters)
    kmat = _dense_tangent(results["jacobi"][0])
    w = np.linalg.eigvalsh(kmat)
    kappa = w.max() / w.min()
    (uj, rj, fn, ij), (um, rm, _, im) = sols["jacobi"], sols["multigrid"]
    assert np.linalg.norm(um - uj) <= kappa * (rj + rm) / fn * np.linalg.norm(uj)
    assert im < ij


def test_fewer_iterations_than_block_jacobi_on_a_16_cube():
    """The settle of the 16^3 cube (glued base): the V-cycle needs under a third of
    block-Jacobi's CG iterations per Newton iteration (measured 4.4 against 35 over 2 h,
    docs/benchmarks.md 'Multigrid'), the additive cycle under half (measured 12.2 against
    34.8 over 2 h)."""
    per = {}
    for pc, cycle in (("jacobi", "v"), ("multigrid", "v"), ("multigrid", "additive")):
        cfg = with_changes(local_cube("tiny"), cell_size=CUBE_SIZE_CM / 16, hours=0.25,
                           frame_every_h=0.25, **{"solver.preconditioner": pc,
                                                  "solver.multigrid_cycle": cycle})
        res = Simulation(cfg).run()
        newton = sum(f.relax_iterations for f in res.frames)
        per[pc, cycle] = sum(f.cg_iterations for f in res.frames) / newton
    assert per["multigrid", "v"] < per["jacobi", "v"] / 3.0
    assert per["multigrid", "additive"] < per["jacobi", "v"] / 2.0


@pytest.mark.parametrize("cycle", ["v", "additive"])
def test_both_pcg_paths_give_the_same_iterates_through_breaks(monkeypatch, cycle):
    """The tiny cube to 13 h (past the onset: break rounds, the hierarchy reused across them)
    with multigrid: the host loop (cg_check_every = 0) and the device-scalar loop (16) give the
    same positions, breaks and iteration counts bit for bit, the device one with few round
    trips (at most 3 per Newton step plus one per 16 CG iterations); the run breaks springs
    like block-Jacobi's (the count within a quarter: different iterates pick different first
    breaks); and the hierarchy served many solves (under a tenth as many setups). 2^3 first
    aggregates, so that the tiny cube's cycle has a block-CSR level above the dense one."""
    monkeypatch.setattr(MG, "FIRST", 2)
    runs = {}
    for pc, every in (("multigrid", 0), ("multigrid", 16), ("jacobi", 16)):
        cfg = with_changes(local_cube("tiny"), hours=13.0,
                           **{"solver.cg_check_every": every, "solver.preconditioner": pc,
                              "solver.multigrid_cycle": cycle})
        sim = Simulation(cfg)
        runs[pc, every] = (sim, sim.run())
    (h, rh), (d, rd) = runs["multigrid", 0], runs["multigrid", 16]
    assert np.array_equal(h.state.pull("x"), d.state.pull("x"))
    assert np.array_equal(h.state.spring_alive, d.state.spring_alive)
    assert [f.cg_iterations for f in rh.frames] == [f.cg_iterations for f in rd.frames]
    broken = len(rd.broken_set())
    assert broken > 0
    bj = len(runs["jacobi", 16][1].broken_set())
    assert abs(broken - bj) <= 0.25 * bj
    cg = sum(f.cg_iterations for f in rd.frames)
    newton = sum(f.relax_iterations for f in rd.frames)
    assert d.stepper.newton.host_syncs <= 3 * newton + cg / 16
    # the hierarchy was reused across the solves (drying, break rounds), not rebuilt per solve
    mg = d.stepper.newton.multigrid
    if cycle == "v":
        assert len(mg.levels) == 2 and not mg.levels[0].dense
    assert mg.solves >= newton and mg.setups < mg.solves / 10


def test_the_hierarchy_is_rebuilt_when_the_rule_says_it_is_stale():
    """``Multigrid.prepare`` rebuilds exactly when its rule says: on the first solve; when the
    last solve's iterations exceed ``growth`` x the first solve's rate after the rebuild
    (iterations per ln(1 / eta)) plus 2; after ``max_age`` solves; never otherwise."""
    mech, lat = _resting_cube(8)
    newton = _newton(mech, "multigrid")
    mg = newton.multigrid
    mg.growth, mg.max_age = 1.5, 0
    _setup(newton)
    assert mg.setups == 1
    assert not mg.prepare(0.0) and mg.setups == 1  # fresh: kept
    eta = math.exp(-2.0)  # ln(1 / eta) = 2
    mg.record(6, eta)  # the base rate: 3 per unit of ln(1 / eta)
    for iters in (6, 3, 11):  # <= 1.5 x 3 x 2 + 2 = 11: kept
        assert not mg.prepare(0.0)
        mg.record(iters, eta)
    assert mg.setups == 1 and mg.rebuilds_stale == 0
    assert not mg.prepare(0.0)
    mg.record(12, eta)  # 12 > 11: stale
    assert mg.prepare(0.0) and mg.setups == 2 and mg.rebuilds_stale == 1
    mg.record(12, eta)  # the new base: 6 per unit
    assert not mg.prepare(0.0)
    mg.record(20, eta)  # <= 1.5 x 6 x 2 + 2 = 20
    assert not mg.prepare(0.0) and mg.setups == 2
    mg.max_age = 4  # a hierarchy serves at most 4 solves
    mg.record(1, eta)
    assert not mg.prepare(0.0)  # the fourth on this one
    assert mg.prepare(0.0) and mg.setups == 3
