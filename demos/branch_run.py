"""Continue a stopped run from its last snapshot with other solver settings, into a copy of
its folder, and print the work of every break round and relaxation: docs/benchmarks.md,
"The 2 cm layer's long drying step".

    python demos/branch_run.py SRC DST HOURS [KEY=VALUE ...]

SRC is a run folder (``python -m tacrack.demo ... --out SRC`` or a crack_study run); DST, a
new folder, gets a copy of it and the continued run (SRC is left as it is). HOURS is where
the continued run stops; KEY=VALUE changes the saved scene (as crack_study reads them, e.g.
solver.preconditioner=multigrid solver.local_relax=true). ``python -m tacrack.demo
--resume`` refuses such changes, since it continues a run as it would have gone on; this is
a study tool: a run continued with other settings is a branch of it, not the same run.

Prints, one line each: every break round (seconds since the start, its number, springs
broken, loose strands released) and every relaxation (its role, Newton iterations, CG
iterations, and for a local one its region's nodes and rings), then the totals.
"""
from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

from crack_study import _value  # demos/: a KEY=VALUE argument's value, as crack_study reads it


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) < 3 or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    src, dst = Path(argv[0]), Path(argv[1])
    try:
        hours = float(argv[2])
    except ValueError:
        print(f"branch_run: HOURS must be a number, not {argv[2]!r}", file=sys.stderr)
        return 2
    bad = [a for a in argv[3:] if "=" not in a]
    if bad:
        print(f"branch_run: {bad[0]!r} is not KEY=VALUE", file=sys.stderr)
        return 2
    changes = {k: _value(v) for k, v in (a.split("=", 1) for a in argv[3:])}
    if dst.exists():
        print(f"branch_run: {dst} exists; give a new folder", file=sys.stderr)
        return 2

    from tacrack.config import ConfigError
    from tacrack.recorder import ResumeError
    try:
        cfg = check(src, hours, changes)
    except (ConfigError, ResumeError, ValueError) as exc:
        print(f"branch_run: {exc}", file=sys.stderr)
        return 2
    from tacrack.demo import init_taichi
    init_taichi("cpu")
    t0 = time.perf_counter()
    tot = {"rounds": 0, "breaks": 0, "released": 0, "relaxations": 0, "newton": 0, "cg": 0}

    def observe(event, **info):
        now = time.perf_counter() - t0
        if event == "break":
            n, r = len(info.get("springs", ())), len(info.get("released", ()))
            tot["rounds"] += 1
            tot["breaks"] += n
            tot["released"] += r
            print(f"{now:9.1f} s  round {tot['rounds']}: {n} broken, {r} released", flush=True)
        elif event == "relax" and info.get("result") is not None:
            res = info["result"]
            tot["relaxations"] += 1
            tot["newton"] += res.newton_iterations
            tot["cg"] += res.cg_iterations
            region = (f", region {info['nodes']} nodes, {info['rings']} rings"
                      if info.get("role") == "local" else "")
            print(f"{now:9.1f} s  relax ({info.get('role')}): {res.newton_iterations} Newton, "
                  f"{res.cg_iterations} CG{region}", flush=True)

    print(f"{dst}: to {hours:g} h, changes {json.dumps(changes)}", flush=True)
    branch(src, dst, cfg, log=lambda m: print(m, flush=True), observers=[observe])
    print(f"{time.perf_counter() - t0:.1f} s; totals {json.dumps(tot)}", flush=True)
    return 0


def check(src, hours: float, changes: dict):
    """The scene ``src``'s last snapshot would run to ``hours`` with ``changes``; raises
    ConfigError or ResumeError (one line) if it cannot, ValueError if it is at ``hours``
    already."""
    from tacrack.config import SceneConfig, apply_changes
    from tacrack.recorder import find_checkpoint
    cp = find_checkpoint(src)
    cfg = apply_changes(SceneConfig.from_dict(json.loads(cp.scene)), dict(changes, hours=hours))
    if cp.time_h >= hours - 1e-9:
        raise ValueError(f"{src} is at {cp.time_h:g} h already")
    return cfg


def branch(src, dst, cfg, *, log=None, observers=()):
    """Copy the run folder ``src`` to ``dst`` (which must not exist) and continue its last
    snapshot there with the scene ``cfg`` (``check``'s; Taichi initialised by the caller).
    Returns the continued Simulation."""
    from tacrack.recorder import Recorder, find_checkpoint
    from tacrack.resume import restore
    from tacrack.simulation import Simulation
    shutil.copytree(src, dst)
    cp = find_checkpoint(dst)
    sim = Simulation(cfg, log=log, observers=observers)
    restore(sim, cp)
    sim.recorder = Recorder.continuing(dst, sim.model, cp)
    sim.run()
    return sim


if __name__ == "__main__":
    sys.exit(main())
