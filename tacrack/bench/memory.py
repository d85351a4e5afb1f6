"""Memory per spring and the largest cube that fits (issue 11).

Each size runs in a fresh subprocess (the default cube's settings at n cells a side, the
settle plus ``--hours`` of drying, so every array a run allocates exists), which reports:
- device bytes: the Taichi ndarrays alive at the end (model, state, mechanics, solver
  scratch: what a GPU would hold), counted from their shapes and dtypes;
- host peak: the process's peak resident set (``ru_maxrss``: numpy copies, Python, and on
  the CPU backend the ndarrays themselves, plus Taichi's runtime).
A least-squares line over the sizes gives bytes per spring; the largest cube is where the
line meets the budget (24 GiB of host memory here; 80 GB of GPU memory, device bytes only).

    python -m tacrack.bench memory [--sizes 16 24 32 48] [--hours 0.5] [--set KEY=VALUE ...]

``--set`` changes the scene's settings (JSON values, e.g. ``--set solver.tangent_layout='"entry"'``
or ``--set solver.tangent_layout=entry``: a bare word is taken as a string).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys

import numpy as np

CHILD = r"""
import gc, json, resource, sys
import taichi as ti
ti.init(arch=ti.cpu, default_fp=ti.f64, log_level=ti.WARN, offline_cache=True)
from tacrack.scenes import CUBE_SIZE_CM, local_cube, with_changes
from tacrack.simulation import Simulation
n, hours, changes = int(sys.argv[1]), float(sys.argv[2]), json.loads(sys.argv[3])
cfg = with_changes(local_cube("default"), cell_size=CUBE_SIZE_CM / n, hours=hours,
                   frame_every_h=hours, **changes)
sim = Simulation(cfg)
sim.run()
total = 0
for o in gc.get_objects():
    if isinstance(o, ti.lang._ndarray.Ndarray):
        count = 1
        for d in tuple(o.shape) + tuple(getattr(o, "element_shape", ()) or ()):
            count *= int(d)
        total += count * (8 if o.dtype in (ti.f64, ti.i64) else 4)
print(json.dumps({"n": n, "springs": sim.lattice.spring_count, "nodes": sim.lattice.node_count,
                  "device_bytes": total,
                  "host_peak_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}))
"""


def springs_of(n: int) -> int:
    """Springs of the n^3 cube lattice: the 3 n (n + 1)^2 cube edges and one diagonal on each
    of the 3 n^2 (n + 1) cube faces (5 tets per cube have no body diagonal)."""
    return 3 * n * (n + 1) * (2 * n + 1)


def measure(sizes, hours: float, changes: dict | None = None) -> list[dict]:
    rows = []
    for n in sizes:
        out = subprocess.run([sys.executable, "-c", CHILD, str(n), str(hours),
                              json.dumps(changes or {})], capture_output=True,
                             text=True, check=True).stdout
        rows.append(json.loads(out.strip().splitlines()[-1]))
        print(json.dumps(rows[-1]), flush=True)
    return rows


def settings(items) -> dict:
    """``--set KEY=VALUE`` items as scene changes: a JSON value, or a bare word as a string."""
    changes = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set wants KEY=VALUE, got {item!r}")
        try:
            changes[key] = json.loads(value)
        except json.JSONDecodeError:
            changes[key] = value
    return changes


def largest_cube(per_spring: float, fixed: float, budget: float) -> int:
    n = 1
    while fixed + per_spring * springs_of(n + 1) <= budget:
        n += 1
    return n


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m tacrack.bench memory", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[16, 24, 32, 48])
    ap.add_argument("--hours", type=float, default=0.5)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a scene setting for every size (JSON value; a bare word is a string)")
    args = ap.parse_args(argv)
    try:
        changes = settings(args.set)
    except ValueError as e:
        ap.error(str(e))
    rows = measure(args.sizes, args.hours, changes)
    s = np.array([r["springs"] for r in rows], dtype=float)
    for key, budget, label in (("host_peak_bytes", 24 * 2 ** 30, "24 GiB host"),
                               ("device_bytes", 80e9, "80 GB GPU")):
        y = np.array([r[key] for r in rows], dtype=float)
        slope, icept = np.polyfit(s, y, 1)
        n = largest_cube(slope, icept, budget)
        print(f"{key}: {slope:.1f} bytes per spring + {icept / 2 ** 20:.0f} MiB; largest cube in "
              f"{label}: {n}^3 ({springs_of(n) / 1e6:.0f} M springs)")
