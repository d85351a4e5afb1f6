"""Kernel launches and the Python-side launch overhead of a cube run (issue 11, item 3).

Runs the cube under cProfile and splits the time spent in Taichi kernel calls into the
native launch (``taichi_python.launch_kernel``: on the CPU backend it runs the kernel, so
it holds the kernels' own time) and what Taichi's Python wrapper spends around it (argument
checks and packing, per launch). cProfile slows Python code down, so the share it reports
is an upper bound of the share in a run without it.

    python -m tacrack.bench launches [--cells 24] [--hours 16] [--solver default|local]

``--solver default`` (the default): the cube scene as `python -m tacrack.demo cube` runs it
(sequential breaking, 0.1 h, multigrid); ``local``: the cube with the local policy, 0.25 h and
block-Jacobi (``scenes.local_cube``, the cube's default before the speed-accuracy chart, which
the first table of docs/benchmarks.md's "Fewer launches" measured). Kernels are compiled
before the profiled run (a tiny cube to 12 h, then the same cube to 1 h), so compiles do not
count as launch overhead.
"""
from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import time


def measure(cells: int, hours: float, solver: str = "default") -> dict:
    from tacrack.scenes import get_scene, local_cube, with_changes
    from tacrack.simulation import Simulation
    scene = {"default": lambda preset: get_scene("cube", preset), "local": local_cube}[solver]
    # compile first: the break rounds' kernels on the tiny cube, the solver's (the multigrid
    # cycle's depend on the hierarchy's depth) on this cube
    Simulation(with_changes(scene("tiny"), hours=12.0, frame_every_h=12.0)).run()
    cfg = with_changes(scene("default"), cell_size=4.0 / cells, hours=hours,
                       frame_every_h=hours)
    Simulation(with_changes(cfg, hours=1.0, frame_every_h=1.0)).run()
    sim = Simulation(cfg)
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    res = sim.run()
    prof.disable()
    wall = time.perf_counter() - t0
    stats = pstats.Stats(prof).stats
    native = [(v[0], v[2]) for k, v in stats.items() if k[0] == "~" and "launch_kernel" in k[2]]
    calls = sum(n for n, _ in native)
    native_s = sum(t for _, t in native)
    wrapped_s = sum(v[3] for k, v in stats.items() if k[2] == "wrapped" and "kernel_impl" in k[0])
    return {"solver": solver, "cells": cells, "hours": hours, "wall_s": round(wall, 1),
            "launches": calls,
            "kernel_calls_s": round(wrapped_s, 1), "native_launch_s": round(native_s, 1),
            "python_overhead_share": round((wrapped_s - native_s) / wall, 3),
            "cg_iterations": sum(f.cg_iterations for f in res.frames),
            "broken": len(res.broken_set())}


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m tacrack.bench launches", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cells", type=int, default=24)
    ap.add_argument("--hours", type=float, default=16.0)
    ap.add_argument("--solver", choices=("default", "local"), default="default",
                    help="the cube scene's own solver settings, or the local policy's "
                         "(scenes.local_cube)")
    args = ap.parse_args(argv)
    if args.cells < 2 or args.hours <= 0:
        ap.error("--cells must be at least 2 and --hours positive")
    print(json.dumps(measure(args.cells, args.hours, args.solver)))
