"""Importing tacrack puts OpenBLAS on one thread (tacrack/__init__.py): with a worker thread per
core it competed with Taichi's threads, and a loose 32-cube ran 0.90x as long on one thread
(docs/benchmarks.md, "OpenBLAS threads"). Reference: OpenBLAS's own thread count, asked of the
loaded library (threadpoolctl) where numpy's BLAS is OpenBLAS, else the environment variable
OpenBLAS reads at load time."""
import os
import subprocess
import sys

import pytest

_PROBE = r"""
import os, sys
if sys.argv[1] == "tacrack first":
    import tacrack
import numpy
import threadpoolctl
found = [i["num_threads"] for i in threadpoolctl.threadpool_info()
         if i["internal_api"] == "openblas"]
print(os.environ.get("OPENBLAS_NUM_THREADS", "unset"), found[0] if found else -1)
"""


def _probe(order: str, env_value: str | None):
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if env_value is not None:
        env["OPENBLAS_NUM_THREADS"] = env_value
    out = subprocess.run([sys.executable, "-c", _PROBE, order], env=env, capture_output=True,
                         text=True, check=True, timeout=120).stdout.split()
    return out[0], int(out[1])


def test_importing_tacrack_first_runs_openblas_on_one_thread():
    var, count = _probe("tacrack first", None)
    assert var == "1"
    if count != -1:  # numpy's OpenBLAS found and asked
        assert count == 1


def test_a_users_own_setting_is_kept():
    var, count = _probe("tacrack first", "2")
    assert var == "2"
    if count != -1:  # OpenBLAS caps a request at the machine's cores
        assert count == min(2, os.cpu_count() or 1)


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="one core: OpenBLAS runs one thread anyway")
def test_numpy_on_its_own_keeps_its_threads():
    # the negative control: the one thread comes from tacrack's import, not from the machine
    var, count = _probe("numpy alone", None)
    assert var == "unset"
    if count != -1:
        assert count > 1


def _rebuild_bits(mg, controller, threads: int) -> bytes:
    with controller.limit(limits=threads, user_api="blas"):
        mg.setup(0.0)
    return mg.dev["ainv"].to_numpy().tobytes() + mg.dev["dinv"].to_numpy().tobytes()


@pytest.fixture(scope="module")
def tiny_multigrid():
    from tacrack.scenes import local_cube, with_changes
    from tacrack.simulation import Simulation
    cfg = with_changes(local_cube("tiny"), hours=2.0, frame_every_h=2.0,
                       **{"solver.preconditioner": "multigrid"})
    sim = Simulation(cfg)
    sim.run()
    mg = sim.stepper.newton.multigrid
    assert mg.levels[-1].dense and mg.levels[-1].count * 6 >= 100  # a coarsest OpenBLAS splits
    return mg


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="one core: OpenBLAS runs one thread anyway")
def test_a_rebuild_gives_the_same_bits_whatever_blas_threads_the_process_has(tiny_multigrid,
                                                                             monkeypatch):
    # Reference: the rebuild itself on one BLAS thread. The tiny cube's coarsest level (27
    # nodes, a 162 x 162 eigh) comes out with other last bits when OpenBLAS runs on two
    # threads, so the rebuild runs its numpy linear algebra on one (tacrack.solvers.blas)
    # whatever the process has: a run's cracks do not depend on the machine's cores.
    from threadpoolctl import ThreadpoolController
    from tacrack.solvers import blas
    controller = ThreadpoolController()
    assert _rebuild_bits(tiny_multigrid, controller, 2) == _rebuild_bits(tiny_multigrid,
                                                                         controller, 1)
    # the negative control: without the scoped limit the two differ
    import contextlib
    monkeypatch.setattr(blas, "one_thread", contextlib.nullcontext)
    assert _rebuild_bits(tiny_multigrid, controller, 2) != _rebuild_bits(tiny_multigrid,
                                                                         controller, 1)
