"""Resolution study of the cube: which of the paper's features appear at which
cube count n (MODEL.md section 9 predicts free faces crack only from n ~ 20-40).

    python demos/resolution_study.py                 # n = 8 12 16 20 24, 25 h
    python demos/resolution_study.py --cells 8 16 32 --hours 25 --out docs/resolution.csv

Prints one row per n and writes a CSV: broken springs at 13, 17, 25 h, top-face
breaks, side breaks above the foot, rising side cracks and how high the tallest
climbs, first break, wall time.
"""
from __future__ import annotations

import argparse
import csv
import time

import numpy as np
import taichi as ti

FIELDS = ["n", "h_cm", "springs", "first_break_h", "broken_13h", "broken_17h", "broken_25h",
          "top_face_breaks", "side_breaks_above_foot", "rising_cracks", "rise_fraction", "wall_s"]


def study(cells, hours, seed=0, changes=None):
    from tacrack.analysis import cube_cracks
    from tacrack.scenes import CUBE_SIZE_CM, local_cube, with_changes
    from tacrack.simulation import Simulation

    rows = []
    for n in cells:
        cfg = with_changes(local_cube("default"), cell_size=CUBE_SIZE_CM / n,
                           hours=hours, seed=seed, **(changes or {}))
        sim = Simulation(cfg)
        broken = {}
        t0 = time.perf_counter()
        sim.run(on_frame=lambda f: broken.__setitem__(f.time_h, sim.state.spring_broken.copy()))
        wall = time.perf_counter() - t0
        last = broken[max(broken)]
        c = cube_cracks(sim.model.x_rest, sim.lattice.spring_nodes, last, sim.lattice.cell_size)

        def at(hh):
            keys = [t for t in broken if t <= hh + 1e-9]
            return int(broken[max(keys)].sum()) if keys else 0

        row = dict(n=n, h_cm=round(cfg.cell_size, 4), springs=sim.lattice.spring_count,
                   first_break_h=sim.result.first_break_h, broken_13h=at(13), broken_17h=at(17),
                   broken_25h=at(25), top_face_breaks=c.top_face_breaks,
                   side_breaks_above_foot=c.side_breaks_above_foot, rising_cracks=c.rising_cracks,
                   rise_fraction=round(c.rise_fraction, 3), wall_s=round(wall, 1))
        print("  ".join(f"{k}={row[k]}" for k in FIELDS), flush=True)
        rows.append(row)
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cells", type=int, nargs="+", default=[8, 12, 16, 20, 24])
    p.add_argument("--hours", type=float, default=25.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--spread", type=float, help="threshold spread (scene default 0.1)")
    p.add_argument("--law", choices=("incremental", "total"), help="stiffness law (default incremental)")
    p.add_argument("--out", default="docs/resolution.csv")
    a = p.parse_args(argv)
    ti.init(arch=ti.cpu, default_fp=ti.f64, log_level=ti.WARN, offline_cache=True)
    changes = {}
    if a.spread is not None:
        changes["drying.threshold_spread"] = a.spread
    if a.law is not None:
        changes["drying.stiffness_law"] = a.law
    rows = study(a.cells, a.hours, a.seed, changes)
    with open(a.out, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
