"""Importing tacrack puts OpenBLAS on one thread (tacrack/__init__.py): with a worker thread per
core it competed with Taichi's threads, and a loose 32-cube ran 0.90x as long on one thread
(docs/benchmarks.md, "OpenBLAS threads"). Reference: OpenBLAS's
own thread count, read from the loaded library where it is OpenBLAS (numpy's wheels), else the
environment variable OpenBLAS reads at load time."""
import os
import subprocess
import sys

import pytest

_PROBE = r"""
import os, sys, ctypes
if sys.argv[1] == "tacrack first":
    import tacrack
import numpy
count = -1
for line in open("/proc/self/maps"):
    path = line.split()[-1]
    if "openblas" in path.lower() and ".so" in path:
        lib = ctypes.CDLL(path)
        for name in ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads",
                     "openblas_get_num_threads64_", "openblas_get_num_threads"):
            if hasattr(lib, name):
                count = getattr(lib, name)()
                break
        break
print(os.environ.get("OPENBLAS_NUM_THREADS", "unset"), count)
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
