"""``python -m tacrack.bench``: benchmarks of the solvers (and, via ``render``, the renderer).

Subcommands (``spring`` when none is given); ``--help`` after one lists its options (most
have ``--quick`` and ``--out``, default ``docs/bench/``):

  spring     throughput of the relaxation's inner PCG iteration vs numpy and memory bandwidth
  accuracy   accuracy-speed sweep of solver settings on the tiny cube and plate
  stability  explicit step stability map, Gershgorin vs true limit, adaptive and implicit runs
  scaling    cost of cube runs against resolution n
  breaks     relaxation work per break round, global against local (solver.local_relax)
  memory     bytes per spring (device arrays, host peak) and the largest cube in 24 GiB / 80 GB
  launches   kernel launches and the Python-side launch overhead of a cube run (clocked)
  chart      speed against accuracy at the default resolution: crack statistics against a
             converged reference (tacrack.bench.chart)
  render     renderer frames/s (tacrack.bench.render)
  gpu        cubes 64^3 and 128^3, 25 h, on --arch cuda (prepared; tacrack.bench.gpu)
  multigrid  block-Jacobi against multigrid PCG against n (single-threaded; tacrack.bench.multigrid)
  all        spring, stability, accuracy, scaling and breaks
"""
from __future__ import annotations

import sys

COMMANDS = ("spring", "accuracy", "stability", "scaling", "breaks", "chart", "launches", "memory", "render", "gpu",
            "multigrid", "all")


def _init_taichi():
    import taichi as ti
    ti.init(arch=ti.cpu, default_fp=ti.f64, log_level=ti.WARN, offline_cache=True)


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-h", "--help"):
        print("usage: python -m tacrack.bench [{" + ",".join(COMMANDS) + "}] [options]")
        print(__doc__)
        print("Run 'python -m tacrack.bench SUBCOMMAND --help' for a subcommand's options.")
        return 0
    cmd = "spring"
    if argv and argv[0] in COMMANDS:
        cmd = argv.pop(0)
    elif argv and not argv[0].startswith("-"):
        print(f"unknown benchmark {argv[0]!r}; choose one of: {', '.join(COMMANDS)}",
              file=sys.stderr)
        return 2
    if cmd == "render":
        from tacrack.bench import render  # lazily: it initialises Taichi itself
        render.main(argv)
        return 0
    if cmd == "gpu":
        from tacrack.bench import gpu  # it initialises Taichi on its --arch itself
        return gpu.main(argv)
    if cmd == "multigrid":
        from tacrack.bench import multigrid  # it initialises Taichi on its --threads itself
        return multigrid.main(argv)
    if any(a in ("-h", "--help") for a in argv):
        _dispatch(cmd, argv)  # argparse prints help and exits
        return 0
    _init_taichi()
    _dispatch(cmd, argv)
    return 0


def _dispatch(cmd, argv):
    if cmd == "all":
        for sub in ("spring", "stability", "accuracy", "scaling", "breaks"):
            print(f"\n===== {sub} =====")
            _dispatch(sub, argv)
        return
    if cmd == "spring":
        from tacrack.bench import spring as mod
    elif cmd == "accuracy":
        from tacrack.bench import accuracy as mod
    elif cmd == "stability":
        from tacrack.bench import stability as mod
    elif cmd == "scaling":
        from tacrack.bench import scaling as mod
    elif cmd == "breaks":
        from tacrack.bench import breaks as mod
    elif cmd == "chart":
        from tacrack.bench import chart as mod
    elif cmd == "launches":
        from tacrack.bench import launches as mod
    elif cmd == "memory":
        from tacrack.bench import memory as mod
    mod.main(argv)


if __name__ == "__main__":
    sys.exit(main())
