"""``python -m tacrack.bench gpu``: the GPU benchmark, prepared to run in one command.

    python -m tacrack.bench gpu                        # cubes 64^3 and 128^3, 25 h, --arch cuda
    python -m tacrack.bench gpu --arch cpu --cells 12 --hours 13   # a dry run here

For each cube: simulation wall time, seconds per drying hour, springs, relaxations,
Newton and CG iterations, and the PCG's host round trips per CG solve (the device-scalar
PCG looks at its scalars every ``solver.cg_check_every`` iterations, 16 by default).
Prints one JSON line per cube and a table; writes OUT/gpu.csv. Nothing here has run on a
GPU yet (none was lent to the sessions that wrote it): docs/benchmarks.md says so.
"""
from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path


def run_cube(n: int, hours: float, check_every: int) -> dict:
    from tacrack.scenes import local_cube, with_changes
    from tacrack.simulation import Simulation
    cfg = with_changes(local_cube("default"), cell_size=4.0 / n, hours=hours,
                       **{"solver.cg_check_every": check_every})
    counts = {"relaxations": 0, "newton": 0, "cg": 0}

    def watch(event, **info):
        if event == "relax":
            r = info["result"]
            counts["relaxations"] += 1
            counts["newton"] += r.newton_iterations
            counts["cg"] += r.cg_iterations
    t0 = time.perf_counter()
    sim = Simulation(cfg, observers=[watch])
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    sim.run()
    wall = time.perf_counter() - t0
    newton = sim.stepper.newton if hasattr(sim.stepper, "newton") else None
    solves = max(counts["newton"], 1)  # one PCG solve per Newton step (and per retry)
    return dict(n=n, hours=hours, springs=sim.lattice.spring_count, build_s=round(t_build, 2),
                wall_s=round(wall, 2), s_per_hour=round(wall / hours, 3),
                broken=sim.result.frames[-1].broken_springs, **counts,
                check_every=newton.check_every if newton else None,
                host_syncs_per_cg_solve=round(newton.host_syncs / solves, 2) if newton else None)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m tacrack.bench gpu", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--arch", default="cuda", help="taichi arch (default cuda)")
    p.add_argument("--cells", type=int, nargs="+", default=[64, 128], help="cube resolutions")
    p.add_argument("--hours", type=float, default=25.0)
    p.add_argument("--check-every", type=int, default=16,
                   help="solver.cg_check_every (0: the host loop, two round trips per iteration)")
    p.add_argument("--quick", action="store_true", help="--cells 12 --hours 13")
    p.add_argument("--out", default="docs/bench", help="folder for gpu.csv")
    args = p.parse_args(argv)
    import taichi as ti

    from tacrack.solvers import graphs
    graphs.forget()  # before the reset: a graph must not outlive its program
    ti.reset()
    ti.init(arch=getattr(ti, args.arch), default_fp=ti.f64, log_level=ti.WARN,
            offline_cache=True, device_memory_fraction=0.9)
    cells, hours = ([12], 13.0) if args.quick else (args.cells, args.hours)
    rows = []
    for n in cells:
        row = dict(arch=args.arch, **run_cube(n, hours, args.check_every))
        print(json.dumps(row), flush=True)
        rows.append(row)
    print(f"\n{'n':>5} {'springs':>10} {'wall s':>9} {'s/h':>8} {'CG':>9} {'syncs/solve':>12}")
    for r in rows:
        print(f"{r['n']:>5} {r['springs']:>10} {r['wall_s']:>9} {r['s_per_hour']:>8} {r['cg']:>9} "
              f"{r['host_syncs_per_cg_solve']:>12}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "gpu.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return 0
