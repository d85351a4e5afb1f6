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
