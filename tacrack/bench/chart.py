"""The speed-accuracy chart at the default resolution (issue 11, item 5).

Every point is one full run of the default cube (24^3, 25 h, the paper's surface model)
with its solver settings given in full (most points change one thing of the local policy at
0.25 h that was the cube's default until this chart chose sequential breaking at 0.1 h); its
accuracy is measured as crack statistics against a converged reference at the same
resolution: sequential breaking (one spring per relaxation), a drying step of 0.1 h and a
Newton tolerance of 1e-6. At each of the paper's stage hours (13, 17, 25 h):

- broken springs;
- top-face cracked fraction and crack spacing, and the same for the mean of the four
  sides (``tacrack.analysis.face_stats``);
- and once: the onset (first break hour).

A setting's error is the worst relative difference over those statistics at 17 and 25 h
(13 h is the top face's onset, a knife-edge: reported, not in the worst). Wall time is
``Simulation.run`` alone (kernels compiled by a warm-up). Each row is appended to
``chart.csv`` as it finishes, and a rerun skips the settings already there, so a long
sweep that stops loses nothing; ``--replot`` redraws chart.png and chart.md from it.

    python -m tacrack.bench chart [--cells 24] [--hours 25] [--only LABEL ... [--redo]] [--replot]
"""
from __future__ import annotations

import argparse
import csv
import math
import time
from pathlib import Path

STAGES = (13.0, 17.0, 25.0)
JUDGED = (17.0, 25.0)
STATS = ("broken", "top_frac", "top_spacing", "side_frac", "side_spacing")

LOCAL_025 = {"solver.fracture": "local", "solver.local_radius": 2, "solver.drying_step_h": 0.25,
             "solver.tolerance": 1e-4, "solver.preconditioner": "jacobi"}
"""the cube's solver before this chart chose sequential breaking (``scenes.SOLVER_DEFAULT``,
which the other scenes keep): most points change one thing of it"""
SEQ_MG = {"solver.fracture": "sequential", "solver.drying_step_h": 0.1, "solver.tolerance": 1e-4,
          "solver.preconditioner": "multigrid"}
"""the cube's default now (``scenes.SEQUENTIAL_SOLVER``)"""

R1_ADDITIVE = {**LOCAL_025, "solver.local_radius": 1, "solver.preconditioner": "multigrid",
               "solver.multigrid_cycle": "additive"}
"""39e3899's default policy (local, radius 1, 0.25 h) with the additive multigrid cycle: the
setting of issue 11's timings against that commit (``demos/against_baseline.sh``)"""

REFERENCE = ("reference: sequential 0.1 h 1e-6",
             {"solver.fracture": "sequential", "solver.drying_step_h": 0.1, "solver.tolerance": 1e-6,
              "solver.preconditioner": "jacobi"})

SETTINGS = [
    ("default: sequential 0.1 h multigrid", SEQ_MG),
    ("local r2 0.25 h 1e-4 (old default)", LOCAL_025),
    ("local r1", {**LOCAL_025, "solver.local_radius": 1}),
    ("local r3", {**LOCAL_025, "solver.local_radius": 3}),
    ("batch", {**LOCAL_025, "solver.fracture": "batch"}),
    ("sequential 0.25 h", {**LOCAL_025, "solver.fracture": "sequential"}),
    ("local r2 0.5 h", {**LOCAL_025, "solver.drying_step_h": 0.5}),
    ("local r2 0.1 h", {**LOCAL_025, "solver.drying_step_h": 0.1}),
    ("local r2 tol 1e-6", {**LOCAL_025, "solver.tolerance": 1e-6}),
    ("local relaxation", {**LOCAL_025, "solver.local_relax": True}),
    ("multigrid", {**LOCAL_025, "solver.preconditioner": "multigrid"}),
    ("f32 storage", {**LOCAL_025, "solver.tangent_precision": "f32"}),
    ("multigrid f32", {**LOCAL_025, "solver.preconditioner": "multigrid",
                       "solver.tangent_precision": "f32"}),
    ("reference with multigrid", {**REFERENCE[1], "solver.preconditioner": "multigrid"}),
    ("sequential 0.1 h multigrid 1e-5", {**SEQ_MG, "solver.tolerance": 1e-5}),
    ("sequential 0.25 h multigrid 1e-6", {**SEQ_MG, "solver.drying_step_h": 0.25,
                                          "solver.tolerance": 1e-6}),
    ("local r2 0.1 h multigrid 1e-5", {**LOCAL_025, "solver.drying_step_h": 0.1,
                                       "solver.tolerance": 1e-5, "solver.preconditioner": "multigrid"}),
    ("sequential 0.1 h multigrid, local relaxation", {**SEQ_MG, "solver.local_relax": True}),
    ("sequential 0.1 h additive multigrid", {**SEQ_MG, "solver.multigrid_cycle": "additive"}),
    ("default, break rounds relaxed by 0.1", {**SEQ_MG, "solver.break_reduction": 0.1}),
    ("default, break rounds relaxed by 0.03", {**SEQ_MG, "solver.break_reduction": 0.03}),
    ("default, break rounds relaxed by 0.05", {**SEQ_MG, "solver.break_reduction": 0.05}),
    ("local r1 additive multigrid (issue 11's runs)", R1_ADDITIVE),
    ("local r1 additive multigrid, break rounds relaxed by 0.1",
     {**R1_ADDITIVE, "solver.break_reduction": 0.1}),
]

FIELDS = ["setting", "changes", "cells", "hours", "wall_s", "first_break_h", "newton", "cg"] + [
    f"{s}_{int(t)}" for t in STAGES for s in STATS]


def statistics(lattice, breaks, hours_at) -> dict:
    """Face statistics of the broken set at each hour (from the run's break events)."""
    from tacrack.analysis import box_face_stats, broken_by
    xr, sn, h = lattice.node_position, lattice.spring_nodes, lattice.cell_size
    out = {}
    for t in hours_at:
        broken = broken_by(breaks, len(sn), t)
        out[f"broken_{int(t)}"] = int(broken.sum())
        out.update({f"{k}_{int(t)}": v for k, v in box_face_stats(xr, sn, broken, h).items()})
    return out


def run_setting(label, changes, cells, hours) -> dict:
    from tacrack.scenes import get_scene, with_changes
    from tacrack.simulation import Simulation
    cfg = with_changes(get_scene("cube", "default"), cell_size=4.0 / cells, hours=hours,
                       frame_every_h=hours, **changes)
    sim = Simulation(cfg)
    t0 = time.perf_counter()
    res = sim.run()
    wall = time.perf_counter() - t0
    row = {"setting": label, "changes": " ".join(f"{k}={v}" for k, v in changes.items()),
           "cells": cells, "hours": hours, "wall_s": round(wall, 2),
           "first_break_h": res.first_break_h,
           "newton": sum(f.relax_iterations for f in res.frames),
           "cg": sum(f.cg_iterations for f in res.frames)}
    row.update(statistics(sim.lattice, res.breaks, [t for t in STAGES if t <= hours + 1e-9]))
    return row


def relative_errors(row: dict, ref: dict, stages=JUDGED) -> dict:
    """{statistic_hour: relative difference} for the statistics at ``stages``."""
    out = {}
    for t in stages:
        for s in STATS:
            k = f"{s}_{int(t)}"
            if k not in row or k not in ref:
                continue
            a, b = float(row[k]), float(ref[k])
            if not (math.isfinite(a) and math.isfinite(b)):
                out[k] = 0.0 if a == b else math.inf
            else:
                out[k] = abs(a - b) / abs(b) if b else (0.0 if a == 0 else math.inf)
    return out


def _read(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    for r in rows:
        for k in FIELDS[2:]:
            if k in r and r[k] != "":
                r[k] = float(r[k])
    return rows


def _append(path: Path, row: dict):
    new = not path.exists()
    with open(path, "a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS, extrasaction="ignore")
        if new:
            w.writeheader()
        w.writerow(row)


def report(rows: list[dict], out: Path, stem: str):
    """chart.md (table) and chart.png (worst error against wall time)."""
    ref = next((r for r in rows if r["setting"] == REFERENCE[0]), None)
    if ref is None:
        print("no reference row yet: nothing to chart")
        return
    lines = [f"# Speed against accuracy at the default resolution (generated by "
             f"`python -m tacrack.bench chart`)", "",
             f"Cube {int(ref['cells'])}^3, {ref['hours']:g} h, surface model. Reference: "
             f"{REFERENCE[0]} ({ref['wall_s']:.0f} s). Relative differences from it; 'worst' is "
             f"the largest over the five statistics at {', '.join(f'{t:g}' for t in JUDGED)} h.", "",
             "| setting | wall [s] | speed-up | onset [h] | broken 17 / 25 h | top frac 17 / 25 h | "
             "top spacing 17 / 25 h | side frac 17 / 25 h | side spacing 17 / 25 h | worst | broken 13 h |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    pts = []
    for r in rows:
        e = relative_errors(r, ref)
        worst = max(e.values()) if e else math.nan

        def pair(s):
            if r is ref:
                return " / ".join(f"{float(r[f'{s}_{int(t)}']):.4g}" for t in JUDGED)
            return " / ".join(f"{100 * e[f'{s}_{int(t)}']:+.1f} %".replace("+", "")
                              if math.isfinite(e[f'{s}_{int(t)}']) else "inf" for t in JUDGED)
        lines.append(f"| {r['setting']} | {r['wall_s']:.1f} | {ref['wall_s'] / r['wall_s']:.2f}x | "
                     f"{r['first_break_h']:.2f} | {pair('broken')} | {pair('top_frac')} | "
                     f"{pair('top_spacing')} | {pair('side_frac')} | {pair('side_spacing')} | "
                     f"{'-' if r is ref else f'{100 * worst:.1f} %'} | {int(r['broken_13'])} |")
        if r is not ref:
            pts.append((r["setting"], r["wall_s"], worst))
    lines += ["", "(Reference row: its values; other rows: |difference| / reference.)"]
    (out / f"{stem}.md").write_text("\n".join(lines) + "\n")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 5.5))
    for label, w, e in pts:
        star = label.startswith("default")
        ax.scatter(w, max(e, 1e-3), s=120 if star else 40, marker="*" if star else "o",
                   color="tab:orange" if star else "tab:blue", zorder=3)
        ax.annotate(label, (w, max(e, 1e-3)), fontsize=7, xytext=(4, 3), textcoords="offset points")
    ax.axhline(0.10, color="grey", ls="--", lw=1, label="10 % band")
    ax.axvline(ref["wall_s"], color="k", ls=":", lw=1, label=f"reference {ref['wall_s']:.0f} s")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time [s] (Simulation.run)")
    ax.set_ylabel("worst relative error of the crack statistics at 17 and 25 h")
    ax.set_title(f"cube {int(ref['cells'])}^3, {ref['hours']:g} h: speed against accuracy")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / f"{stem}.png", dpi=110)
    plt.close(fig)
    print(f"wrote {out / (stem + '.md')}, {out / (stem + '.png')}")


def _drop(path: Path, labels):
    """Remove these settings' rows from the CSV (so they run again)."""
    rows = [r for r in _read(path) if r["setting"] not in labels]
    path.unlink(missing_ok=True)
    for r in rows:
        _append(path, r)


def run(*, out: Path, cells: int = 24, hours: float = 25.0, only=None, quick: bool = False,
        redo: bool = False):
    from tacrack.scenes import get_scene, with_changes
    from tacrack.simulation import Simulation
    if quick:
        cells = 8
    stem = "chart_quick" if quick else "chart"
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{stem}.csv"
    if redo and only:
        _drop(path, set(only))
    done = {r["setting"] for r in _read(path) if int(float(r["cells"])) == cells
            and float(r["hours"]) == hours}
    Simulation(with_changes(get_scene("cube", "tiny"), hours=12.0, frame_every_h=12.0)).run()  # warm-up
    todo = [REFERENCE] + (SETTINGS[:2] if quick else SETTINGS)
    for label, changes in todo:
        if label in done or (only and label not in only and label != REFERENCE[0]):
            continue
        row = run_setting(label, changes, cells, hours)
        _append(path, row)
        print(f"{label:36s} {row['wall_s']:8.1f} s  onset {row['first_break_h']:.2f} h  broken 25 h "
              f"{row.get(f'broken_{int(hours)}', row.get('broken_13', ''))}", flush=True)
    rows = [r for r in _read(path) if int(float(r["cells"])) == cells and float(r["hours"]) == hours]
    report(rows, out, stem)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m tacrack.bench chart", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cells", type=int, default=24, help="cube cells per side (default 24: the default cube)")
    ap.add_argument("--hours", type=float, default=25.0)
    ap.add_argument("--only", nargs="+", default=None, help="run only these settings (and the reference)")
    ap.add_argument("--redo", action="store_true",
                    help="with --only: run those settings again, replacing their rows")
    ap.add_argument("--quick", action="store_true", help="an 8^3 cube, two settings")
    ap.add_argument("--replot", action="store_true", help="redraw chart.md / chart.png from chart.csv")
    ap.add_argument("--out", type=Path, default=Path("docs/bench"))
    args = ap.parse_args(argv)
    if args.replot:
        stem = "chart_quick" if args.quick else "chart"
        return report(_read(args.out / f"{stem}.csv"), args.out, stem)
    return run(out=args.out, cells=args.cells, hours=args.hours, only=args.only, quick=args.quick,
               redo=args.redo)
