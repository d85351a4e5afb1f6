"""The device-scalar PCG (issue 11's GPU path): the host looks at its scalars only every
k iterations, and gets the iterates of the host loop bit for bit."""
from __future__ import annotations

import numpy as np

from tacrack.scenes import local_cube, with_changes
from tacrack.simulation import Simulation


def _run(every: int):
    cfg = with_changes(local_cube("tiny"), hours=15.0,
                       **{"solver.cg_check_every": every})
    sim = Simulation(cfg)
    res = sim.run()
    return sim, res


def test_device_scalars_give_the_host_loops_iterates_and_few_round_trips():
    """Reference: the host PCG (a round trip per iteration, 2 per iteration counted). Any
    check interval gives the same positions, breaks and iteration counts exactly (launches
    past the stop do nothing); with k = 16 a solve of i iterations makes at most
    1 (r.z at the start) + ceil(i / 16) round trips."""
    host, rh = _run(0)
    assert local_cube("tiny").solver.cg_check_every == 16  # the default
    for every in (1, 8, 16):  # 1: one fused iteration per launch; 8, 16: four per launch
        dev, rd = _run(every)
        assert np.array_equal(dev.state.pull("x"), host.state.pull("x"))
        assert np.array_equal(dev.state.spring_alive, host.state.spring_alive)
        assert [f.cg_iterations for f in rd.frames] == [f.cg_iterations for f in rh.frames]
        assert [f.relax_iterations for f in rd.frames] == [f.relax_iterations for f in rh.frames]
    cg = sum(f.cg_iterations for f in rd.frames)
    solves = sum(f.relax_iterations for f in rd.frames)
    syncs = dev.stepper.newton.host_syncs
    # every solve: 1 + ceil(i_s / 16) <= 2 + i_s / 16; summed over the solves
    assert syncs <= 2 * solves + cg / 16
    assert host.stepper.newton.host_syncs >= 2 * cg  # the host loop: two per iteration
    print(f"\nCG {cg} in {solves} solves; round trips: host {host.stepper.newton.host_syncs}, "
          f"device (k = 16) {syncs}")


def test_the_look_at_the_scalars_reads_the_same_on_every_backend():
    """``NewtonPCG._look`` reads two elements on the CPU and copies the whole scalar array
    elsewhere (one synchronisation on a GPU): forced onto the copy here, the run is the same
    bit for bit with the same round trips (reference: the CPU's element reads)."""
    runs = []
    for cpu in (True, False):
        cfg = with_changes(local_cube("tiny"), hours=13.0)
        sim = Simulation(cfg)
        sim.stepper.newton._cpu = cpu
        runs.append((sim, sim.run()))
    (a, ra), (b, rb) = runs
    assert np.array_equal(a.state.pull("x"), b.state.pull("x"))
    assert [f.cg_iterations for f in ra.frames] == [f.cg_iterations for f in rb.frames]
    assert a.stepper.newton.host_syncs == b.stepper.newton.host_syncs > 0
    assert len(ra.broken_set()) > 0


def test_the_first_look_follows_how_the_count_grows_with_the_tolerance():
    """``newton.first_look``: CG's count grows about linearly with ln(1 / eta), so two solves
    at different tolerances give the line (reference: the line through them); one solve a
    proportion; none one launch; a count that fell as the tolerance tightened (no line to
    trust) the last count."""
    from tacrack.solvers.newton import first_look, remember_solve
    assert first_look([], 3.0) == 1
    assert first_look([(4.0, 16)], 2.0) == 8
    # 17 iterations at ln(1/eta) = 4.78, 4 at 0.8: the line gives 4 at 0.8, 17 at 4.78,
    # and 10.5 half way
    hist = remember_solve(remember_solve([], 4.78, 17), 0.8, 4)
    assert hist == [(0.8, 4), (4.78, 17)]
    assert first_look(hist, 0.8) == 4
    assert first_look(hist, 4.78) == 17
    assert first_look(hist, 2.79) == 10
    # a solve at (nearly) the same tolerance replaces the newest, keeps the other one
    assert remember_solve(hist, 0.82, 5) == [(0.82, 5), (4.78, 17)]
    assert first_look([(4.0, 6), (1.0, 9)], 4.0) == 6


def test_few_launches_past_the_stop(monkeypatch):
    """A launch after a solve has stopped does nothing but still costs its loops (~0.4 ms at
    n = 32 on the CPU backend), as a look does. The loose 12-cube with the additive cycle
    (break relaxations at a loose tolerance between drying steps' tight ones: 4 against 17
    iterations at n = 24) to 13 h: the first look at the count predicted for the solve's
    tolerance makes fewer than half the launches past the stop of the last-count schedule
    (every solve first looking after the last one's count: the negative control), in no
    more looks, with the same iterates."""
    import tacrack.solvers.newton as N
    from tacrack.scenes import get_scene

    def run():
        base = get_scene("cube", "default")
        cfg = with_changes(base, cell_size=base.size[0] / 12, hours=13.0,
                           **{"solver.fracture": "local", "solver.local_radius": 1,
                              "solver.drying_step_h": 0.25, "solver.preconditioner": "multigrid",
                              "solver.multigrid_cycle": "additive", "solver.break_reduction": 0.1})
        sim = Simulation(cfg)
        res = sim.run()
        mg = sim.stepper.newton.multigrid
        cg = sum(f.cg_iterations for f in res.frames)
        # one launch per solve is its start (mg.apply); each solve's first sync is its r.z
        return sim, cg, mg.launches - mg.solves - cg, sim.stepper.newton.host_syncs - mg.solves

    sim, cg, past, looks = run()
    assert cg > 500
    monkeypatch.setattr(N, "first_look", lambda history, scale: history[0][1] if history else 1)
    last, cg_last, past_last, looks_last = run()
    assert cg_last == cg and np.array_equal(last.state.pull("x"), sim.state.pull("x"))
    assert past < 0.5 * past_last and looks <= looks_last
    print(f"\nCG {cg}; launches past the stop {past} against {past_last} (last count); "
          f"looks {looks} against {looks_last}")
