"""Accuracy against speed: solver settings on the tiny cube and plate against a reference.

Reference: quasi-static, sequential breaking, tolerance 1e-8, drying step 0.05 h.
Each setting is one full run (same scene, same seed); its errors against the reference:

- onset_err_h: |first break time - reference's| [h] (inf if one of them never breaks);
- count_l1: integral over time of |broken(t) - broken_ref(t)| / integral of broken_ref(t)
  (broken counts are step functions of the drying hour, from the break events);
- jaccard: 1 - |B & B_ref| / |B | B_ref| on the final sets of broken springs;
- pos_rms: RMS over nodes of |x - x_ref| at the end, over the body's largest side;
- fragments (and the reference's).

Wall time is ``Simulation.run`` only (kernels compiled before by a warm-up run).
Outputs: accuracy.csv, accuracy.png (error against wall time, log axes, Pareto
front, chosen default marked), accuracy.md (tables).
"""
from __future__ import annotations

import argparse
import csv
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

STEP_MODES = ("static", "dynamic", "implicit")


@dataclass
class Setting:
    label: str
    method: str = "static"
    fracture: str = "batch"
    step_h: float = 0.25
    tolerance: float = 1e-6
    speedup: float = 2.0e4
    dt_factor: float = 0.5
    extra: dict = field(default_factory=dict)

    def changes(self) -> dict:
        ch = {"solver.method": "dynamic" if self.method != "static" else "static",
              "solver.fracture": self.fracture, "solver.drying_step_h": self.step_h,
              "solver.tolerance": self.tolerance}
        if self.method != "static":
            ch["solver.drying_speedup"] = self.speedup
            ch["solver.dt_factor"] = self.dt_factor
        ch.update(self.extra)
        return ch


REFERENCE = Setting("reference", fracture="sequential", step_h=0.05, tolerance=1e-8)


def sweep(quick: bool = False) -> list[Setting]:
    if quick:
        return [Setting("batch 0.25h 1e-6"), Setting("seq 0.25h 1e-6", fracture="sequential"),
                Setting("batch 1h 1e-4", step_h=1.0, tolerance=1e-4)]
    s = [Setting("local 0.25h 1e-4 (default)", fracture="local", tolerance=1e-4),
         Setting("local 0.25h 1e-6", fracture="local"),
         Setting("local 0.1h 1e-4", fracture="local", step_h=0.1, tolerance=1e-4),
         Setting("local 0.5h 1e-4", fracture="local", step_h=0.5, tolerance=1e-4),
         Setting("batch 0.25h 1e-6 (old default)")]
    for tol in (1e-4, 1e-5, 1e-7, 1e-8):
        s.append(Setting(f"batch 0.25h {tol:.0e}", tolerance=tol))
    for step in (0.05, 0.1, 0.5, 1.0):
        s.append(Setting(f"batch {step:g}h 1e-6", step_h=step))
    for step, tol in ((0.1, 1e-6), (0.25, 1e-6), (0.25, 1e-4), (0.5, 1e-5), (0.5, 1e-4), (1.0, 1e-4)):
        s.append(Setting(f"seq {step:g}h {tol:.0e}", fracture="sequential", step_h=step, tolerance=tol))
    s += [Setting("batch 0.5h 1e-4", step_h=0.5, tolerance=1e-4),
          Setting("batch 1h 1e-4", step_h=1.0, tolerance=1e-4)]
    for speedup, dtf in ((2e4, 0.5), (2e4, 0.9), (1e5, 0.5)):
        s.append(Setting(f"explicit x{speedup:.0e} dt{dtf:g}", method="dynamic", speedup=speedup,
                         dt_factor=dtf))
    for speedup, dtf in ((2e4, 20.0), (1e5, 100.0)):
        s.append(Setting(f"implicit x{speedup:.0e} dt{dtf:g}", method="implicit", speedup=speedup,
                         dt_factor=dtf))
    return s


def run_setting(cfg, setting: Setting, hours: float) -> dict:
    from tacrack.scenes import with_changes
    from tacrack.simulation import Simulation
    c = with_changes(cfg, hours=hours, frame_every_h=hours, **setting.changes())
    sim = Simulation(c)
    if setting.method == "implicit":
        from tacrack.solvers.implicit import ImplicitIntegrator
        sim.stepper = ImplicitIntegrator(sim.mech, dt_factor=setting.dt_factor,
                                         damping=c.solver.damping, tolerance=setting.tolerance,
                                         solver=c.solver)
    t0 = time.perf_counter()
    error = ""
    try:
        res = sim.run()
    except Exception as exc:  # a setting that fails is a data point, not a crash
        res = sim.result
        error = f"{type(exc).__name__}: {str(exc)[:120]}"
    wall = time.perf_counter() - t0
    frames = res.frames
    return {"setting": setting, "wall_s": wall, "breaks": res.breaks,
            "first_break_h": res.first_break_h, "broken": res.broken_set(),
            "x": sim.mech.x.to_numpy(), "fragments": frames[-1].fragments if frames else -1,
            "newton": sum(f.relax_iterations for f in frames),
            "cg": sum(f.cg_iterations for f in frames), "error": error,
            "size": max(c.size), "hours": hours}


def broken_curve(breaks, grid):
    times = np.array([ev.time_h for ev in breaks])
    counts = np.cumsum([len(ev.springs) for ev in breaks]) if breaks else np.zeros(0)
    idx = np.searchsorted(times, grid, side="right")
    return np.where(idx > 0, counts[np.maximum(idx - 1, 0)] if len(counts) else 0, 0)


def _integral(y, grid):
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(grid)))


def errors(run: dict, ref: dict) -> dict:
    hours = ref["hours"]
    grid = np.linspace(0.0, hours, int(round(hours / 0.01)) + 1)
    b, bref = broken_curve(run["breaks"], grid), broken_curve(ref["breaks"], grid)
    area = _integral(bref, grid)
    l1 = float(_integral(np.abs(b - bref), grid) / area) if area > 0 else math.nan
    a, r = run["broken"], ref["broken"]
    union = len(a | r)
    jac = 1.0 - len(a & r) / union if union else 0.0
    onset = abs(run["first_break_h"] - ref["first_break_h"])
    if math.isnan(onset):
        onset = math.inf
    pos = float(np.sqrt(np.mean(np.sum((run["x"] - ref["x"]) ** 2, axis=1))) / ref["size"])
    return {"onset_err_h": onset, "count_l1": l1, "jaccard": jac, "pos_rms": pos}


def pareto(points):
    """Indices of the points not dominated in (wall, error), both minimised."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], math.inf
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


FIELDS = ["scene", "hours", "setting", "method", "fracture", "step_h", "tolerance", "speedup", "dt_factor",
          "wall_s", "speedup_vs_ref", "first_break_h", "onset_err_h", "count_l1", "jaccard",
          "pos_rms", "broken", "fragments", "newton", "cg", "error"]


def choose_default(rows):
    """Fastest static setting on the cube with >= 10x speed-up, onset error below its
    drying step and Jaccard < 0.1; on ties of the cube criteria the plate breaks them
    by requiring the same there when possible."""
    cube = [r for r in rows if r["scene"] == "cube" and r["setting"] != "reference" and not r["error"]]
    plate = {r["setting"]: r for r in rows if r["scene"] == "plate"}

    def ok(r):
        # sequential breaking is excluded from the default: one solve per break, and the
        # breaks grow as n^4 (docs/benchmarks.md, scaling), so the tiny scene's speed-up
        # does not carry over (the default cube breaks ~2400 springs)
        return (r["speedup_vs_ref"] >= 10 and r["onset_err_h"] < r["step_h"] and r["jaccard"] < 0.1
                and r["fracture"] != "sequential")

    good = [r for r in cube if ok(r)]
    both = [r for r in good if r["setting"] in plate and plate[r["setting"]]["jaccard"] < 0.1
            and plate[r["setting"]]["onset_err_h"] < plate[r["setting"]]["step_h"]]
    pool = both or good
    if pool:
        return min(pool, key=lambda r: r["wall_s"])["setting"], bool(both)
    fast = [r for r in cube if r["speedup_vs_ref"] >= 10] or cube
    return min(fast, key=lambda r: r["jaccard"] + r["count_l1"])["setting"], False


def plot(rows, chosen, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    scenes = [s for s in ("cube", "plate") if any(r["scene"] == s for r in rows)]
    metrics = [("jaccard", "final broken-set Jaccard distance"),
               ("count_l1", "broken-count-over-time L1 (normalised)")]
    fig, axes = plt.subplots(len(scenes), 2, figsize=(13, 5.2 * len(scenes)), squeeze=False)
    colours = {"static-local": "tab:orange", "static-batch": "tab:blue",
               "static-sequential": "tab:green", "dynamic": "tab:red", "implicit": "tab:purple"}
    for si, scene in enumerate(scenes):
        rs = [r for r in rows if r["scene"] == scene and r["setting"] != "reference"]
        ref = [r for r in rows if r["scene"] == scene and r["setting"] == "reference"][0]
        for mi, (key, title) in enumerate(metrics):
            ax = axes[si][mi]
            floor = 1e-4
            pts = [(r["wall_s"], max(r[key], floor) if math.isfinite(r[key]) else 1.0) for r in rs]
            for r, (w, e) in zip(rs, pts):
                kind = r["method"] if r["method"] != "static" else f"static-{r['fracture']}"
                ax.scatter(w, e, color=colours[kind], s=36, zorder=3,
                           marker="*" if r["setting"] == chosen else "o",
                           edgecolors="k" if r["setting"] == chosen else "none")
                ax.annotate(r["setting"].replace(" (default)", "*"), (w, e), fontsize=6.5,
                            xytext=(3, 3), textcoords="offset points")
            front = pareto(pts)
            ax.plot([pts[i][0] for i in front], [pts[i][1] for i in front], "k--", lw=1,
                    label="Pareto front", zorder=2)
            ax.axvline(ref["wall_s"], color="grey", lw=1, ls=":", label=f"reference {ref['wall_s']:.0f} s")
            ax.axvline(ref["wall_s"] / 10, color="orange", lw=1, ls=":", label="10x faster")
            for r in rs:
                if r["setting"] == chosen:
                    ax.scatter(r["wall_s"], max(r[key], floor), s=260, facecolors="none",
                               edgecolors="gold", linewidths=2.5, zorder=4, label=f"chosen: {chosen}")
            for kind, col in colours.items():
                ax.scatter([], [], color=col, label=kind)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel("wall time [s]")
            ax.set_ylabel(title + f" (floored at {floor:g})")
            ax.set_title(f"{scene} (tiny, {ref['hours']:g} h)")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_markdown(rows, chosen, satisfied_both, path):
    lines = ["# Accuracy against speed (generated by `python -m tacrack.bench accuracy`)", ""]
    for scene in ("cube", "plate"):
        rs = [r for r in rows if r["scene"] == scene]
        if not rs:
            continue
        lines += [f"## {scene}", "",
                  "| setting | wall [s] | speed-up | onset [h] | onset err [h] | count L1 | Jaccard | pos RMS | broken | fragments | Newton | CG | note |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in rs:
            mark = " **(chosen)**" if r["setting"] == chosen else ""
            lines.append(
                f"| {r['setting']}{mark} | {r['wall_s']:.1f} | {r['speedup_vs_ref']:.1f} | "
                f"{r['first_break_h']:.2f} | {r['onset_err_h']:.2f} | {r['count_l1']:.3f} | "
                f"{r['jaccard']:.3f} | {r['pos_rms']:.2e} | {r['broken']} | {r['fragments']} | "
                f"{r['newton']} | {r['cg']} | {r['error'][:60]} |")
        lines.append("")
    lines.append(f"Chosen default: **{chosen}** "
                 f"({'meets the targets on both scenes' if satisfied_both else 'see the notes on the targets'}).")
    path.write_text("\n".join(lines) + "\n")


def run(*, out: Path, quick: bool = False, scenes=("cube", "plate"), plate_hours: float = 60.0,
        cube_hours: float = 25.0):
    from tacrack.scenes import get_scene, local_cube, with_changes
    from tacrack.simulation import Simulation
    # warm-up: compile (or load from the offline cache) every kernel the runs use
    warm = with_changes(local_cube("tiny"), hours=12.0, frame_every_h=12.0)
    Simulation(warm).run()
    Simulation(with_changes(warm, **{"solver.method": "dynamic", "hours": 0.5})).run()
    rows = []
    settings = sweep(quick)
    ref_setting = REFERENCE if not quick else Setting("reference", fracture="sequential",
                                                      step_h=0.1, tolerance=1e-8)
    for scene in scenes:
        cfg = local_cube("tiny") if scene == "cube" else get_scene(scene, "tiny")
        hours = (cube_hours if scene == "cube" else plate_hours) if not quick else 14.0
        ref = run_setting(cfg, ref_setting, hours)
        print(f"{scene}: reference ({ref_setting.fracture}, {ref_setting.step_h} h, tol "
              f"{ref_setting.tolerance:g}) {ref['wall_s']:.1f} s, onset {ref['first_break_h']:.2f} h, "
              f"{len(ref['broken'])} broken, {ref['fragments']} fragment(s)", flush=True)
        for st in [ref_setting] + settings:
            r = ref if st is ref_setting else run_setting(cfg, st, hours)
            e = errors(r, ref)
            row = {"scene": scene, "hours": hours, "setting": st.label, "method": st.method, "fracture": st.fracture,
                   "step_h": st.step_h, "tolerance": st.tolerance,
                   "speedup": st.speedup if st.method != "static" else "",
                   "dt_factor": st.dt_factor if st.method != "static" else "",
                   "wall_s": r["wall_s"], "speedup_vs_ref": ref["wall_s"] / r["wall_s"],
                   "first_break_h": r["first_break_h"], **e, "broken": len(r["broken"]),
                   "fragments": r["fragments"], "newton": r["newton"], "cg": r["cg"],
                   "error": r["error"]}
            rows.append(row)
            if st is not ref_setting:
                print(f"  {st.label:28s} {r['wall_s']:7.2f} s  x{row['speedup_vs_ref']:5.1f}  onset "
                      f"{r['first_break_h']:6.2f} h (err {e['onset_err_h']:.2f})  L1 {e['count_l1']:.3f}  "
                      f"Jaccard {e['jaccard']:.3f}  pos {e['pos_rms']:.1e}  broken {len(r['broken'])}  "
                      f"frag {r['fragments']}  {r['error']}", flush=True)
    chosen, both = choose_default(rows)
    out.mkdir(parents=True, exist_ok=True)
    stem = "accuracy_quick" if quick else "accuracy"
    with open(out / f"{stem}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow(r)
    plot(rows, chosen, out / f"{stem}.png")
    write_markdown(rows, chosen, both, out / f"{stem}.md")
    print(f"chosen default: {chosen} ({'meets' if both else 'check'} the targets on both scenes)")
    print(f"wrote {out / (stem + '.csv')}, {out / (stem + '.png')}, {out / (stem + '.md')}")
    return rows, chosen


def _read_rows(path: Path) -> list[dict]:
    rows = []
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            for k, v in r.items():
                if k in ("scene", "setting", "method", "fracture", "error"):
                    continue
                try:
                    r[k] = float(v) if v not in ("",) else ""
                except ValueError:
                    pass
            for k in ("broken", "fragments", "newton", "cg"):
                r[k] = int(r[k])
            rows.append(r)
    return rows


def replot(out: Path, quick: bool = False):
    """Chart and table again from the CSV of an earlier run (no simulation)."""
    stem = "accuracy_quick" if quick else "accuracy"
    rows = _read_rows(out / f"{stem}.csv")
    chosen, both = choose_default(rows)
    plot(rows, chosen, out / f"{stem}.png")
    write_markdown(rows, chosen, both, out / f"{stem}.md")
    print(f"chosen default: {chosen}; wrote {out / (stem + '.png')}, {out / (stem + '.md')}")
    return rows, chosen


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m tacrack.bench accuracy", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true",
                    help="cube only, 14 h, reference at 0.1 h, three settings")
    ap.add_argument("--scenes", nargs="+", default=None, choices=("cube", "plate"))
    ap.add_argument("--replot", action="store_true",
                    help="redraw the chart and table from the CSV of an earlier run")
    ap.add_argument("--plate-hours", type=float, default=40.0,
                    help="hours of the plate runs (the scene's 60 h takes ~2.5x longer)")
    ap.add_argument("--out", type=Path, default=Path("docs/bench"))
    args = ap.parse_args(argv)
    if args.replot:
        return replot(args.out, args.quick)
    scenes = args.scenes or (("cube",) if args.quick else ("cube", "plate"))
    return run(out=args.out, quick=args.quick, scenes=scenes, plate_hours=args.plate_hours)
