"""One BLAS thread for the solver's own numpy linear algebra (the multigrid rebuild's dense
pseudo-inverses and batched products).

Two reasons, both measured (docs/benchmarks.md, "The rebuilds, the compiles, the kept geometry
and OpenBLAS threads"):
- the same bits whatever the machine: OpenBLAS splits a dense ``eigh`` of the coarsest level
  (up to 192 x 192) differently on one thread and on several, and the last bits it returns
  differ, so a run's cracks would depend on the number of cores and on whether numpy was
  imported before tacrack (which decides OpenBLAS's threads, ``tacrack/__init__.py``);
- speed: with a worker thread per core, OpenBLAS competed with Taichi's threads for the cores.

``one_thread()`` is a context manager (threadpoolctl: it knows OpenBLAS, MKL, BLIS and
OpenMP by their loaded libraries, where our own code would know one library on one OS),
about 12 us a use; the controller is made once, on first use.
"""
from __future__ import annotations

_CONTROLLER = None


def one_thread():
    """A context in which numpy's BLAS runs on one thread (the previous limits restored on
    exit)."""
    global _CONTROLLER
    if _CONTROLLER is None:
        import numpy  # noqa: F401  (its BLAS must be loaded for the controller to see it)
        from threadpoolctl import ThreadpoolController
        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER.limit(limits=1, user_api="blas")
