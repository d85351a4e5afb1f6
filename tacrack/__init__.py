"""tacrack: 3D cracks of drying clay (Tanoue, Hirota, Kaneko) as a breaking spring lattice
in Taichi. Entry points: ``python -m tacrack.demo`` (run and render a scene) and
``python -m tacrack.bench`` (benchmarks). Library modules never call ``ti.init``."""

__version__ = "0.1.0"
