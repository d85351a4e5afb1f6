"""tacrack: 3D cracks of drying clay (Tanoue, Hirota, Kaneko) as a breaking spring lattice
in Taichi. Entry points: ``python -m tacrack.demo`` (run and render a scene) and
``python -m tacrack.bench`` (benchmarks). Library modules never call ``ti.init``.

Importing tacrack sets ``OPENBLAS_NUM_THREADS=1`` where it is not set already (a user's
own value is kept), so that a numpy imported after it runs OpenBLAS on one thread: after
each call OpenBLAS's worker threads spin on the cores Taichi's threads run on, and the small
linear algebra the multigrid rebuilds do (a 48 x 48 eigh) then slowed the PCG kernels that
followed by up to 2x (docs/benchmarks.md, "OpenBLAS threads"). A numpy imported before
tacrack keeps its threads."""

import os as _os

_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"
