"""tacrack: 3D cracks of drying clay (Tanoue, Hirota, Kaneko) as a breaking spring lattice
in Taichi. Entry points: ``python -m tacrack.demo`` (run and render a scene) and
``python -m tacrack.bench`` (benchmarks). Library modules never call ``ti.init``.

Importing tacrack sets ``OPENBLAS_NUM_THREADS=1`` where it is not set already (a user's
own value is kept), so that a numpy imported after it runs OpenBLAS on one thread. With a
worker thread per core, the small linear algebra of the multigrid rebuilds (a 48 x 48 eigh,
batched 6 x 6 products) competed with Taichi's threads for the cores: a loose 32-cube's PCG
took 0.88x the time on one OpenBLAS thread, its rebuilds 0.71x, the whole run 0.90x, the
same bytes out (docs/benchmarks.md, "OpenBLAS threads"). A numpy imported before tacrack
keeps its threads; the rebuild runs on one BLAS thread anyway (``tacrack.solvers.blas``: the
same bits on any machine)."""

import os as _os

_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"
