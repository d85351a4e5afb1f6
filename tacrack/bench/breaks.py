"""Relaxation work per break round, global against local (``solver.local_relax``).

Cube scene (scene defaults: static, local breaking radius 2, 0.25 h, tolerance 1e-4) at n
cubes a side, run to ``hours`` twice, with ``solver.local_relax`` off and on. The work a
break round costs is counted from the solver's own iteration counts, not wall time:
every relaxation that follows a break round (the global ones with it off; the local
ones, any global fallback and the global checks with it on) adds

  CG iterations x springs the solve touches (the springs at a free node of its region:
  every spring for a global solve) = spring updates of the tangent product,

and, beside it, Newton iterations x all springs (each Newton iteration's geometry and line
search sweep the whole lattice in either mode). Per run: break rounds, broken springs,
onset, and the Jaccard distance of its broken set from the global run's.
``--wall``: the default cube (24 a side, 25 h or ``--wall-hours``) global then local in
one process, wall clock of each (kernels compiled by a warm-up first) and the crack
statistics at 17 h and at the end (broken count, Jaccard distance of the broken sets).
"""
from __future__ import annotations

import argparse
import csv
import math
import time
from pathlib import Path

from tacrack.bench import add_size_options, sizes_and_hours

ROLES_AFTER_BREAK = ("break", "local", "check")


def run_one(n: int, hours: float, local: bool, *, seed: int = 0, overrides: dict | None = None,
            stepper=None) -> dict:
    """One cube run; the work its break rounds cost. ``stepper``: a function given the
    simulation's stepper before the run (to set its region constants)."""
    from tacrack.scenes import CUBE_SIZE_CM, local_cube, with_changes
    from tacrack.simulation import Simulation
    cfg = with_changes(local_cube("tiny"), cell_size=CUBE_SIZE_CM / n, hours=hours,
                       frame_every_h=hours, seed=seed,
                       **{"solver.local_relax": local, **(overrides or {})})
    work = {role: {"solves": 0, "newton": 0, "cg": 0, "updates": 0} for role in
            ("settle", "step") + ROLES_AFTER_BREAK}
    regions = []

    def watch(event, **info):
        if event != "relax":
            return
        r, w = info["result"], work[info["role"]]
        w["solves"] += 1
        w["newton"] += r.newton_iterations
        w["cg"] += r.cg_iterations
        w["updates"] += r.cg_iterations * info["springs"]
        if info["role"] == "local":
            regions.append(info["nodes"])

    sim = Simulation(cfg, observers=[watch])
    if stepper is not None:
        stepper(sim.stepper)
    t0 = time.perf_counter()
    res = sim.run()
    wall = time.perf_counter() - t0
    springs = sim.lattice.spring_count
    after = {k: sum(work[r][k] for r in ROLES_AFTER_BREAK) for k in ("solves", "newton", "cg",
                                                                      "updates")}
    rounds = len(res.breaks)
    per = max(1, rounds)
    return {"n": n, "hours": hours, "local": local, "nodes": sim.lattice.node_count,
            "springs": springs, "wall_s": wall, "rounds": rounds,
            "broken": len(res.broken_set()), "first_break_h": res.first_break_h,
            "solves_after_break": after["solves"], "local_solves": work["local"]["solves"],
            "checks": work["check"]["solves"], "fallbacks": work["break"]["solves"] if local else 0,
            "cg_per_round": after["cg"] / per, "updates_per_round": after["updates"] / per,
            "newton_sweeps_per_round": after["newton"] * springs / per,
            "mean_region_nodes": sum(regions) / len(regions) if regions else 0.0,
            "cg_all": sum(w["cg"] for w in work.values()),
            "broken_set": res.broken_set(), "breaks": res.breaks}


def jaccard(a: set, b: set) -> float:
    union = len(a | b)
    return 1.0 - len(a & b) / union if union else 0.0


def compare(sizes, hours, *, seed: int = 0, overrides: dict | None = None) -> list[dict]:
    rows = []
    for n, h in zip(sizes, hours):
        g = run_one(n, h, False, seed=seed, overrides=overrides)
        loc = run_one(n, h, True, seed=seed, overrides=overrides)
        for r in (g, loc):
            r["jaccard_vs_global"] = jaccard(r["broken_set"], g["broken_set"])
            r["broken_vs_global"] = r["broken"] / g["broken"] - 1.0 if g["broken"] else math.nan
            r["updates_vs_global"] = (r["updates_per_round"] / g["updates_per_round"]
                                      if g["updates_per_round"] else math.nan)
            rows.append(r)
            print(f"n={n:3d} {'local ' if r['local'] else 'global'} springs {r['springs']:7d} "
                  f"{h:5.1f} h rounds {r['rounds']:4d} broken {r['broken']:5d} "
                  f"onset {r['first_break_h']:6.2f} h  CG/round {r['cg_per_round']:7.1f}  "
                  f"updates/round {r['updates_per_round']:10.3e} "
                  f"(x{r['updates_vs_global']:.2f})  Newton sweeps/round "
                  f"{r['newton_sweeps_per_round']:9.3e}  region {r['mean_region_nodes']:7.0f} of "
                  f"{r['nodes']} nodes  Jaccard {r['jaccard_vs_global']:.3f}  "
                  f"wall {r['wall_s']:6.1f} s", flush=True)
    return rows


def broken_by(breaks, hour: float) -> set:
    return {int(s) for ev in breaks if ev.time_h <= hour + 1e-9 for s in ev.springs}


def wall_side_by_side(hours: float, *, at: tuple = (17.0,)) -> dict:
    """The default cube, global then local, in this process (shared machine: noisy); the
    crack statistics at the hours ``at`` and at the end."""
    from tacrack.scenes import CUBE_CELLS
    n = CUBE_CELLS["default"]
    g = run_one(n, hours, False)
    loc = run_one(n, hours, True)
    out = {"n": n, "hours": hours, "global_wall_s": g["wall_s"], "local_wall_s": loc["wall_s"],
           "ratio_local_over_global": loc["wall_s"] / g["wall_s"],
           "global_onset_h": g["first_break_h"], "local_onset_h": loc["first_break_h"],
           "global_cg": g["cg_all"], "local_cg": loc["cg_all"]}
    print(f"default cube (n = {n}), {hours:g} h: global {g['wall_s']:.1f} s, local "
          f"{loc['wall_s']:.1f} s (local/global {out['ratio_local_over_global']:.2f}); onset "
          f"{g['first_break_h']:.2f} / {loc['first_break_h']:.2f} h; CG iterations "
          f"{g['cg_all']} / {loc['cg_all']}", flush=True)
    for hour in tuple(h for h in at if h < hours) + (hours,):
        bg, bl = broken_by(g["breaks"], hour), broken_by(loc["breaks"], hour)
        out[f"broken_{hour:g}h"] = (len(bg), len(bl))
        out[f"jaccard_{hour:g}h"] = jaccard(bg, bl)
        print(f"  at {hour:g} h: broken {len(bg)} global / {len(bl)} local "
              f"({(len(bl) / len(bg) - 1) * 100 if bg else 0.0:+.1f} %), Jaccard "
              f"{jaccard(bg, bl):.3f}", flush=True)
    return out


FIELDS = ["n", "hours", "local", "nodes", "springs", "wall_s", "rounds", "broken", "first_break_h",
          "solves_after_break", "local_solves", "checks", "fallbacks", "cg_per_round",
          "updates_per_round", "updates_vs_global", "newton_sweeps_per_round",
          "mean_region_nodes", "broken_vs_global", "jaccard_vs_global"]


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m tacrack.bench breaks", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_size_options(ap, "n = 8, 12 to 13 h")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tolerance", type=float, default=None,
                    help="solver.tolerance of the size runs (default: the scene's)")
    ap.add_argument("--wall", action="store_true",
                    help="also the default cube's wall clock and crack statistics (at 17 h and "
                         "the end), global then local")
    ap.add_argument("--no-sizes", action="store_true", help="with --wall: only that")
    ap.add_argument("--wall-hours", type=float, default=25.0)
    ap.add_argument("--out", type=Path, default=Path("docs/bench"))
    args = ap.parse_args(argv)
    sizes, hours = sizes_and_hours(args, quick=([8, 12], [13.0]), full=([12, 16, 24, 32], [14.0]))
    run_one(6, 12.5, True)  # warm-up: compile or load every kernel
    if args.no_sizes:
        return wall_side_by_side(args.wall_hours) if args.wall else None
    over = {} if args.tolerance is None else {"solver.tolerance": args.tolerance}
    rows = compare(sizes, hours, seed=args.seed, overrides=over)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = "breaks_quick" if args.quick else "breaks"
    if args.tolerance is not None:
        stem += f"_tol{args.tolerance:g}"
    with open(args.out / f"{stem}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    print(f"wrote {args.out / (stem + '.csv')}")
    if args.wall:
        wall_side_by_side(args.wall_hours)
    return rows
