"""Kernel launches and the Python-side launch overhead of a cube run (issue 11, item 3).

Runs the cube under cProfile and splits the time spent in Taichi kernel calls into the
native launch (``taichi_python.launch_kernel``: on the CPU backend it runs the kernel, so
it holds the kernels' own time) and what Taichi's Python wrapper spends around it (argument
checks and packing, per launch). cProfile slows Python code down, so the share it reports
is an upper bound of the share in a run without it.

    python -m tacrack.bench launches [--cells 24] [--hours 16]
"""
from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import time


def measure(cells: int, hours: float) -> dict:
    from tacrack.scenes import local_cube, with_changes
    from tacrack.simulation import Simulation
    Simulation(with_changes(local_cube("tiny"), hours=12.0, frame_every_h=12.0)).run()  # compile
    cfg = with_changes(local_cube("default"), cell_size=4.0 / cells, hours=hours,
                       frame_every_h=hours)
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
    return {"cells": cells, "hours": hours, "wall_s": round(wall, 1), "launches": calls,
            "kernel_calls_s": round(wrapped_s, 1), "native_launch_s": round(native_s, 1),
            "python_overhead_share": round((wrapped_s - native_s) / wall, 3),
            "cg_iterations": sum(f.cg_iterations for f in res.frames),
            "broken": len(res.broken_set())}


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m tacrack.bench launches", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cells", type=int, default=24)
    ap.add_argument("--hours", type=float, default=16.0)
    args = ap.parse_args(argv)
    print(json.dumps(measure(args.cells, args.hours)))
