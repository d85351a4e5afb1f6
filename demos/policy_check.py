"""A scene's default solver against a converged reference, at the scene's default preset.

Issue 8 asks that the default fracture policy give the same cracks as sequential breaking
(spacing, broken count and per-face cracked fraction within 10 %) at the resolution a user
runs. The cube's, plate's and cup's defaults were checked with ``tacrack.bench.chart``
(docs/benchmarks.md, section 8); this script does the same for any scene, with the top-face
statistics of docs/fracture.md (grid-line and merged spacing, cracked fraction) and the
deepest crack below the top face:

    python demos/policy_check.py run SCENE SETTING [--preset P] [--hours H] [--threads N]
                                     [--set FIELD=JSON ...] [--tag TAG]
    python demos/policy_check.py compare SCENE [--preset P] [--tag TAG] [--against SETTING]

``run`` simulates the scene with one named setting (``default``: the scene as it is;
``reference``: sequential breaking, 0.1 h drying step, tolerance 1e-6, multigrid: the
chart's reference with multigrid; ``sequential``: ``scenes.SEQUENTIAL_SOLVER``;
``sequential-jacobi``: the same with block-Jacobi; ``sequential-jacobi-loose``: that with break
rounds relaxed by 0.05 (``solver.break_reduction``); ``sequential-local``: with ``solver.local_relax``; ``local-0.1h`` and
``local-r4``: the local policy with a 0.1 h step or radius 4) and appends a row of statistics
at 13, 17 and 25 h (those up to the run's end) to ``out/policy/SCENE_PRESET[_TAG].jsonl``;
``compare`` prints each setting's relative differences from the reference (or from
``--against SETTING``) and its worst one over 17 and 25 h. ``--set`` changes a field for every
setting of a comparison (give the same ``--set`` and ``--tag`` to each run),
e.g. ``--set size=[4,4,0.5] --tag 4cm``: a smaller layer at the default cell size, where a
sequential reference of the whole default layer (15,000 breaks, each relaxing
the whole lattice) does not fit a session.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from tacrack.bench.chart import LOCAL_025, SEQ_MG


HERE = Path(__file__).resolve().parent
STAGES = (13.0, 17.0, 25.0)
JUDGED = (17.0, 25.0)
MERGE_CM = 0.25
"""cuts closer than this on a grid line are one crack (docs/fracture.md, "merged spacing")"""

SETTINGS = {
    "default": {},
    "reference": {**SEQ_MG, "solver.tolerance": 1e-6},
    "sequential": SEQ_MG,
    "sequential-jacobi": {**SEQ_MG, "solver.preconditioner": "jacobi"},
    "sequential-local": {**SEQ_MG, "solver.local_relax": True},
    "sequential-jacobi-loose": {**SEQ_MG, "solver.preconditioner": "jacobi",
                                "solver.break_reduction": 0.05},
    "local-0.1h": {**LOCAL_025, "solver.drying_step_h": 0.1},
    "local-r4": {**LOCAL_025, "solver.local_radius": 4},
}
"""each setting in full (from the chart's points, so a label keeps its meaning if a scene's
default changes): the reference is the chart's with multigrid instead of block-Jacobi, which
on the 24^3 cube gives the Jacobi reference's statistics exactly"""
STATS = ("broken", "top_frac", "top_spacing", "top_spacing_merged", "deepest")


def statistics(lattice, breaks, hours_at) -> dict:
    """The top face's statistics of the broken set at each hour, from the break events."""
    from tacrack.analysis import broken_by, deepest_crack, face_stats
    xr, sn, h = lattice.node_position, lattice.spring_nodes, lattice.cell_size
    top = float(xr[:, 2].max())
    out = {}
    for t in hours_at:
        broken = broken_by(breaks, len(sn), t)
        k = int(t)
        grid = face_stats(xr, sn, broken, h, 2, top)
        merged = face_stats(xr, sn, broken, h, 2, top, merge_cm=MERGE_CM)
        out.update({f"broken_{k}": int(broken.sum()), f"top_frac_{k}": grid.cracked_fraction,
                    f"top_spacing_{k}": grid.spacing_cm,
                    f"top_spacing_merged_{k}": merged.spacing_cm,
                    f"deepest_{k}": deepest_crack(xr, sn, broken, [(2, top)])})
    return out


def out_path(scene: str, preset: str, tag: str = "") -> Path:
    return HERE.parent / "out" / "policy" / f"{scene}_{preset}{'_' + tag if tag else ''}.jsonl"


def run(scene: str, setting: str, preset: str, hours: float | None, extra: dict,
        tag: str = "") -> dict:
    from tacrack.scenes import get_scene, with_changes
    from tacrack.simulation import Simulation
    base = get_scene(scene, preset)
    hours = base.hours if hours is None else hours
    cfg = with_changes(base, hours=hours, frame_every_h=hours, **extra, **SETTINGS[setting])
    sim = Simulation(cfg)
    t0 = time.perf_counter()
    res = sim.run()
    wall = time.perf_counter() - t0
    row = {"scene": scene, "preset": preset, "setting": setting, "changes": SETTINGS[setting],
           "set": extra, "size": list(cfg.size), "cell_size": cfg.cell_size,
           "solver": {k: getattr(cfg.solver, k) for k in
                      ("fracture", "local_radius", "drying_step_h", "tolerance",
                       "preconditioner")},
           "hours": hours, "wall_s": round(wall, 1), "first_break_h": res.first_break_h,
           "newton": sum(f.relax_iterations for f in res.frames),
           "cg": sum(f.cg_iterations for f in res.frames),
           "springs": int(len(sim.lattice.spring_nodes))}
    row.update(statistics(sim.lattice, res.breaks, [t for t in STAGES if t <= hours + 1e-9]))
    path = out_path(scene, preset, tag)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as fh:
        fh.write(json.dumps(row) + "\n")
    return row


def relative(a: float, b: float) -> float:
    if not (math.isfinite(a) and math.isfinite(b)):
        return 0.0 if a == b else math.inf
    return abs(a - b) / abs(b) if b else (0.0 if a == 0 else math.inf)


def compare(scene: str, preset: str, tag: str = "", against: str = "reference") -> int:
    path = out_path(scene, preset, tag)
    rows = [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []
    latest = {r["setting"]: r for r in rows}
    if against not in latest:
        print(f"error: no {against} run in {path} (run: python demos/policy_check.py run "
              f"{scene} {against} --preset {preset})", file=sys.stderr)
        return 2
    ref = latest[against]
    label = f"{preset}, {tag}" if tag else preset
    size, h = ref.get("size", "?"), ref.get("cell_size", "?")
    print(f"{scene} ({label}; size {size}, h {h}), against the {against} run "
          f"(wall {ref['wall_s']} s, first break {ref['first_break_h']} h)")
    for name, row in latest.items():
        errs = {f"{s}_{int(t)}": relative(float(row[f"{s}_{int(t)}"]), float(ref[f"{s}_{int(t)}"]))
                for t in JUDGED for s in STATS if f"{s}_{int(t)}" in row and f"{s}_{int(t)}" in ref}
        worst = max(errs, key=errs.get) if errs else None
        print(f"  {name:10s} wall {row['wall_s']:8.1f} s  first break {row['first_break_h']} h  "
              f"worst {100 * errs[worst]:.1f} % ({worst})" if worst else f"  {name}: no stages")
        for t in STAGES:
            k = int(t)
            if f"broken_{k}" in row:
                print("      " + f"{k:2d} h: " + "  ".join(
                    f"{s} {row[f'{s}_{k}']:.4g}" for s in STATS))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="simulate a scene with one setting, append its statistics")
    r.add_argument("scene")
    r.add_argument("setting", choices=list(SETTINGS))
    r.add_argument("--preset", default="default")
    r.add_argument("--hours", type=float, default=None, help="default: the scene's own")
    r.add_argument("--threads", type=int, default=None, help="CPU threads (default: all)")
    r.add_argument("--set", action="append", default=[], metavar="FIELD=JSON",
                   help="change a scene field for this comparison (repeatable)")
    r.add_argument("--tag", default="", help="names the comparison's file (with --set)")
    c = sub.add_parser("compare", help="relative differences of each setting from the reference")
    c.add_argument("scene")
    c.add_argument("--preset", default="default")
    c.add_argument("--tag", default="")
    c.add_argument("--against", default="reference", choices=list(SETTINGS),
                   help="the run the others are measured from (default: reference)")
    args = ap.parse_args(argv)
    if args.cmd == "compare":
        return compare(args.scene, args.preset, args.tag, args.against)
    extra = {}
    for item in args.set:
        key, sep, text = item.partition("=")
        try:
            if not sep:
                raise ValueError
            value = json.loads(text)
        except ValueError:
            ap.error(f"--set {item!r}: expected FIELD=JSON, e.g. size=[4,4,0.5]")
        extra[key] = tuple(value) if isinstance(value, list) else value
    import taichi as ti
    threads = {"cpu_max_num_threads": args.threads} if args.threads else {}
    ti.init(arch=ti.cpu, default_fp=ti.f64, log_level=ti.WARN, offline_cache=True, **threads)
    from tacrack.config import ConfigError
    try:
        row = run(args.scene, args.setting, args.preset, args.hours, extra, args.tag)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(row))
    return 0


if __name__ == "__main__":
    sys.exit(main())
