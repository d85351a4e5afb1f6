"""Local relaxation after a break round (``solver.local_relax``, tacrack.solvers.static).

References: the relaxation's own convergence test, RMS(net force over free nodes) <=
tolerance x RMS(force scale) with the scale the larger of its values at the start and
the end of the solve (tacrack.solvers.newton), recomputed here in numpy from the state;
a held node's displacement is exactly zero (its correction is masked to 0.0); the
region's growth rule as ``QuasiStatic.relax_local`` states it."""
import numpy as np
import pytest

from tacrack.scenes import CUBE_SIZE_CM, local_cube, with_changes
from tacrack.simulation import Simulation
from _helpers import numpy_balance


def _cube(n, hours, local, **changes):
    return with_changes(local_cube("tiny"), cell_size=CUBE_SIZE_CM / n, hours=hours,
                        frame_every_h=hours, **{"solver.local_relax": local, **changes})


@pytest.fixture(scope="module")
def hand_break():
    """A 12-cube cube dried to 11 h (no break yet), its two most stretched springs far
    apart broken by hand, then relaxed locally from one ring out (regions may grow to the
    whole lattice: no global fallback) and checked globally. Tolerance 1e-3: a break's
    motion then fades below it within the lattice (at 1e-4 it takes most of a 12-cube)."""
    sim = Simulation(_cube(12, 11.0, True, **{"solver.tolerance": 1e-3}))
    sim.run()
    assert not sim.result.breaks
    stepper = sim.stepper
    stepper.local_rings, stepper.local_max_fraction = 1, 1.0
    stepper._start_rings = 1
    ratio = sim.mech.ratio()
    order = np.argsort(-ratio)
    mid = sim.model.x_rest[sim.lattice.spring_nodes].mean(axis=1)
    first = order[0]
    far = next(s for s in order if np.linalg.norm(mid[s] - mid[first]) > 2.5)
    solves, x_prev = [], [sim.state.pull("x")]

    def watch(event, **info):
        x = sim.state.pull("x")
        if event == "relax" and info["role"] == "local":
            solves.append(dict(info, moved=np.abs(x - x_prev[0]).max(axis=1) > 0.0))
        x_prev[0] = x

    sim.observers.append(watch)
    sim.break_springs(np.array([first, far]))
    x_broken = sim.state.pull("x")
    assert sim.disturbed.sum() == 4
    local = stepper.relax_local(sim)
    after_local = numpy_balance(sim)
    x_local = sim.state.pull("x")
    start = numpy_balance(sim)
    stepper.relax(sim, role="check")
    end = numpy_balance(sim)
    return dict(sim=sim, local=local, solves=solves, x_broken=x_broken, x_local=x_local,
                after_local=after_local, start=start, end=end, records=list(stepper.last_local))


def test_local_relaxation_then_the_global_check_balances_the_forces(hand_break):
    h = hand_break
    assert h["local"] is True  # relaxed locally, not by a fallback
    assert not h["sim"].disturbed.any()  # taken into account, cleared
    tol = h["sim"].config.solver.tolerance
    # the relaxation's own guarantee, recomputed in numpy
    (res, scale), (_, scale0) = h["end"], h["start"]
    assert res <= tol * max(scale, scale0) * (1 + 1e-9)
    # the local relaxation did the work: its lattice is already near balance, and it moved
    assert h["after_local"][0] <= 10 * tol * h["after_local"][1]
    assert np.abs(h["x_local"] - h["x_broken"]).max() > 0


def test_nodes_outside_the_region_do_not_move_in_a_local_solve(hand_break):
    solves = hand_break["solves"]
    assert solves
    for s in solves:
        assert not (s["moved"] & ~s["region"]).any()  # bit for bit where it was
        assert (s["moved"] & s["region"]).any()
    held = [int((~s["region"]).sum()) for s in solves]
    assert min(held) > 0 and max(held) > len(solves[0]["region"]) // 2  # truly local solves


def test_the_region_grows_while_its_edge_moves(hand_break):
    recs = hand_break["records"]
    # started one ring out: a region one ring wide cannot hold a break's motion, so it
    # grew (over the other break, which it took in), and stopped once its edge was still
    grew = [r for r in recs if r["grown"] > 0]
    assert len(grew) >= 2
    for r, nxt in zip(recs, recs[1:]):
        if not r["ok"]:  # edge motion or outside residual over the limit: more rings
            assert nxt["rings"] > r["rings"] and nxt["grown"] == r["grown"] + 1
            assert r["motion"] > r["limit"] or r["outside"] > r["limit"]
        else:
            assert r["motion"] <= r["limit"] and r["outside"] <= r["limit"]
            assert nxt["grown"] == 0  # the next cluster starts afresh
    assert recs[-1]["ok"] and not recs[0]["ok"]


def test_same_seed_same_cracks_with_local_relaxation():
    runs = []
    for _ in range(2):  # tolerance 1e-3: local relaxations that hold (see hand_break)
        sim = Simulation(_cube(12, 13.0, True, **{"solver.tolerance": 1e-3}))
        roles = []
        sim.observers.append(
            lambda ev, **info: roles.append(info["role"]) if ev == "relax" else None)
        res = sim.run()
        runs.append((res, sim.state.pull("x"), roles))
    (r1, x1, roles1), (r2, x2, roles2) = runs
    assert "local" in roles1 and "check" in roles1  # the local path ran
    assert roles1 == roles2
    assert len(r1.breaks) == len(r2.breaks) > 0
    for e1, e2 in zip(r1.breaks, r2.breaks):
        assert e1.time_h == e2.time_h and np.array_equal(e1.springs, e2.springs)
    assert np.array_equal(x1, x2)


def test_tiny_cube_breaks_as_many_springs_with_local_relaxation():
    """Band: 5 % of the global run's count (the issue's acceptance for the setting),
    rounded up to whole springs."""
    out = {}
    for local in (False, True):
        roles = set()
        sim = Simulation(with_changes(local_cube("tiny"), **{"solver.local_relax": local}))
        sim.observers.append(lambda ev, **info: roles.add(info["role"]) if ev == "relax" else None)
        res = sim.run()
        out[local] = (len(res.broken_set()), res.first_break_h, roles)
    (n_g, onset_g, roles_g), (n_l, onset_l, roles_l) = out[False], out[True]
    assert roles_g == {"settle", "step", "break"}  # off: no local solve, no check
    assert "local" in roles_l
    assert n_g > 0 and abs(n_l - n_g) <= int(np.ceil(0.05 * n_g))
    assert onset_l == onset_g


def test_breaks_benchmark_counts_what_the_solvers_did():
    """``python -m tacrack.bench breaks``'s counts: a global solve visits every spring in
    each CG iteration, a local one at most every spring."""
    from tacrack.bench import breaks
    g, loc = breaks.compare([8], [13.0])
    assert g["rounds"] > 0 and g["local_solves"] == 0 and loc["local_solves"] > 0
    assert g["updates_per_round"] == pytest.approx(g["cg_per_round"] * g["springs"], rel=1e-12)
    assert 0 < loc["updates_per_round"] <= loc["cg_per_round"] * loc["springs"]
    assert g["jaccard_vs_global"] == 0.0
