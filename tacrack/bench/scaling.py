"""Cost of cube runs against resolution: seconds per drying hour, iterations per solve.

The cube scene (4 cm, glued base, current scene defaults: quasi-static, batch breaking,
0.25 h drying step, tolerance 1e-6) at n cubes a side, run to ``hours`` (the onset is
near 11.6 h, so a run to 13 h includes the first break rounds). Reported per run:
seconds per drying hour, Newton iterations per relaxation, CG iterations per Newton
iteration, breaks per drying step; power-law fits against n and against the spring
count (least squares in log-log).
"""
from __future__ import annotations

import argparse
import csv
import math
import time
from pathlib import Path

import numpy as np

from tacrack.bench import add_size_options, sizes_and_hours


def run_one(n: int, hours: float, *, overrides: dict | None = None) -> dict:
    from tacrack.scenes import CUBE_SIZE_CM, local_cube, with_changes
    from tacrack.simulation import Simulation
    cfg = with_changes(local_cube("tiny"), cell_size=CUBE_SIZE_CM / n, hours=hours,
                       frame_every_h=hours, **(overrides or {}))
    relaxes = [0]

    def watch(event, **info):
        if event == "relax":
            relaxes[0] += 1

    sim = Simulation(cfg, observers=[watch])
    t0 = time.perf_counter()
    res = sim.run()
    wall = time.perf_counter() - t0
    newton = sum(f.relax_iterations for f in res.frames)
    cg = sum(f.cg_iterations for f in res.frames)
    steps = int(round(hours / cfg.solver.drying_step_h))
    broken = len(res.broken_set())
    return {"n": n, "hours": hours, "nodes": sim.lattice.node_count,
            "springs": sim.lattice.spring_count, "wall_s": wall, "s_per_hour": wall / hours,
            "relaxations": relaxes[0], "newton_per_solve": newton / max(1, relaxes[0]),
            "cg_per_newton": cg / max(1, newton), "breaks": broken,
            "breaks_per_step": broken / steps, "first_break_h": res.first_break_h,
            "s_per_cg_iteration": wall / max(1, cg)}


def fit(x, y):
    """Exponent and prefactor of y = c x^p (least squares on logs)."""
    lx, ly = np.log(np.asarray(x, float)), np.log(np.asarray(y, float))
    p, lc = np.polyfit(lx, ly, 1)
    return float(p), float(math.exp(lc))


def run(*, sizes, hours, out: Path, quick: bool = False):
    run_one(6, 1.0)  # warm-up: compile or load every kernel
    rows = []
    for n, h in zip(sizes, hours):
        r = run_one(n, h)
        rows.append(r)
        print(f"n={n:3d} springs {r['springs']:8d}  {r['hours']:5.1f} h  {r['wall_s']:7.1f} s  "
              f"{r['s_per_hour']:6.2f} s/h  Newton/solve {r['newton_per_solve']:5.2f}  CG/Newton "
              f"{r['cg_per_newton']:7.1f}  breaks {r['breaks']:4d} ({r['breaks_per_step']:.2f}/step)  "
              f"onset {r['first_break_h']:.2f} h", flush=True)
    fits = {}
    if len(rows) >= 2:
        ns = [r["n"] for r in rows]
        ss = [r["springs"] for r in rows]
        for key in ("s_per_hour", "cg_per_newton", "newton_per_solve", "s_per_cg_iteration"):
            ys = [max(r[key], 1e-12) for r in rows]
            fits[key] = {"vs_n": fit(ns, ys)[0], "vs_springs": fit(ss, ys)[0]}
        br = [(r["n"], r["breaks_per_step"]) for r in rows if r["breaks_per_step"] > 0]
        if len(br) >= 2:
            fits["breaks_per_step"] = {"vs_n": fit(*zip(*br))[0],
                                       "vs_springs": fit([rows[[q['n'] for q in rows].index(n)]["springs"]
                                                          for n, _ in br], [b for _, b in br])[0]}
        print("\nexponents (y ~ n^p and y ~ springs^q):")
        for key, f in fits.items():
            print(f"  {key:20s} p = {f['vs_n']:5.2f}   q = {f['vs_springs']:5.2f}")
        print("  (note: the runs' hours differ where stated; s/h mixes the cheap pre-onset hours "
              "and the break rounds)")
    out.mkdir(parents=True, exist_ok=True)
    stem = "scaling_quick" if quick else "scaling"
    with open(out / f"{stem}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    with open(out / f"{stem}_fits.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["quantity", "exponent_vs_n", "exponent_vs_springs"])
        for key, f in fits.items():
            w.writerow([key, f["vs_n"], f["vs_springs"]])
    _plot(rows, fits, out / f"{stem}.png")
    print(f"wrote {out / (stem + '.csv')}, {stem}_fits.csv, {stem}.png")
    return rows, fits


def _plot(rows, fits, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    ns = [r["n"] for r in rows]
    for ax, key, label in zip(axes, ("s_per_hour", "cg_per_newton", "newton_per_solve"),
                              ("wall seconds per drying hour", "CG iterations per Newton iteration",
                               "Newton iterations per relaxation")):
        ax.loglog(ns, [r[key] for r in rows], "o-")
        if key in fits:
            ax.set_title(f"{label}\n~ n^{fits[key]['vs_n']:.2f} = springs^{fits[key]['vs_springs']:.2f}",
                         fontsize=9)
        ax.set_xlabel("cubes per side n")
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m tacrack.bench scaling", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_size_options(ap, "n = 6, 8, 10 to 12.5 h")
    ap.add_argument("--out", type=Path, default=Path("docs/bench"))
    args = ap.parse_args(argv)
    sizes, hours = sizes_and_hours(args, quick=([6, 8, 10], [12.5]),
                                   full=([8, 12, 16, 24, 32], [13.0]))
    return run(sizes=sizes, hours=hours, out=args.out, quick=args.quick)
