"""Block-Jacobi against multigrid PCG (``solver.preconditioner``) on cubes of n cells a side.

The cube scene (as ``scaling``: 4 cm, glued base, tolerance 1e-6, 0.25 h steps) run to
``hours`` with each preconditioner in turn, side by side in one process (Taichi's CPU
backend on ``--threads`` threads, 1 by default: iteration counts do not depend on it, wall
times are then comparable). Reported per size and preconditioner: Newton iterations per
relaxation, CG iterations per Newton iteration, wall seconds, and for multigrid the setup
count and seconds per setup; the wall-time ratio multigrid / jacobi; power-law exponents
of CG per Newton against n (least squares in log-log).
"""
import argparse
import csv
import time
from pathlib import Path

from tacrack.bench import add_size_options, sizes_and_hours
from tacrack.bench.scaling import fit


def run_one(n: int, hours: float, preconditioner: str) -> dict:
    from tacrack.scenes import CUBE_SIZE_CM, get_scene, with_changes
    from tacrack.simulation import Simulation
    cfg = with_changes(get_scene("cube", "tiny"), cell_size=CUBE_SIZE_CM / n, hours=hours,
                       frame_every_h=hours, **{"solver.preconditioner": preconditioner})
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
    mg = sim.stepper.newton.multigrid
    return {"n": n, "preconditioner": preconditioner, "hours": hours,
            "nodes": sim.lattice.node_count, "springs": sim.lattice.spring_count,
            "relaxations": relaxes[0], "newton": newton, "cg": cg,
            "newton_per_relax": newton / max(1, relaxes[0]), "cg_per_newton": cg / max(1, newton),
            "breaks": len(res.broken_set()), "wall_s": wall,
            "levels": len(mg.levels) + 1 if mg else 1,
            "setups": mg.setups if mg else 0,
            "setup_s_each": mg.setup_seconds / max(1, mg.setups) if mg else 0.0,
            "setup_share": mg.setup_seconds / wall if mg else 0.0}


def run(*, sizes, hours, out: Path):
    run_one(6, 0.5, "jacobi")  # warm-up: compile or load every kernel
    run_one(6, 0.5, "multigrid")
    rows = []
    for n, h in zip(sizes, hours):
        pair = {}
        for pc in ("jacobi", "multigrid"):
            r = pair[pc] = run_one(n, h, pc)
            rows.append(r)
        pair["multigrid"]["wall_ratio"] = pair["multigrid"]["wall_s"] / pair["jacobi"]["wall_s"]
        pair["jacobi"]["wall_ratio"] = 1.0
        for pc, r in pair.items():
            print(f"n={n:3d} {pc:9s} springs {r['springs']:7d} {h:5.2f} h  relax {r['relaxations']:3d}  "
                  f"Newton/relax {r['newton_per_relax']:5.2f}  CG/Newton {r['cg_per_newton']:7.2f}  "
                  f"breaks {r['breaks']:4d}  wall {r['wall_s']:7.2f} s  ratio {r['wall_ratio']:5.2f}"
                  + (f"  levels {r['levels']}  setups {r['setups']} x {r['setup_s_each']:.3f} s "
                     f"({100 * r['setup_share']:.0f}% of wall)" if pc == "multigrid" else ""),
                  flush=True)
    fits = {}
    if len(sizes) >= 2:
        print("\nexponents of CG per Newton ~ n^p:")
        for pc in ("jacobi", "multigrid"):
            sel = [r for r in rows if r["preconditioner"] == pc]
            fits[pc] = fit([r["n"] for r in sel], [r["cg_per_newton"] for r in sel])[0]
            nr = fit([r["n"] for r in sel], [r["newton_per_relax"] for r in sel])[0]
            print(f"  {pc:9s} CG/Newton p = {fits[pc]:5.2f}   Newton/relax p = {nr:5.2f}")
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "multigrid.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[-1]))
        w.writeheader()
        w.writerows(rows)
    print(f"wrote {out / 'multigrid.csv'}")
    return rows, fits


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m tacrack.bench multigrid", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    add_size_options(ap, "n = 8, 12, 16 to 1 h")
    ap.add_argument("--threads", type=int, default=1,
                    help="Taichi CPU threads (default 1: comparable wall times)")
    ap.add_argument("--out", type=Path, default=Path("docs/bench"))
    args = ap.parse_args(argv)
    import taichi as ti
    ti.init(arch=ti.cpu, default_fp=ti.f64, log_level=ti.WARN, offline_cache=True,
            cpu_max_num_threads=args.threads)
    sizes, hours = sizes_and_hours(args, quick=([8, 12, 16], [1.0]),
                                   full=([16, 24, 32, 48], [2.0]))
    run(sizes=sizes, hours=hours, out=args.out)
    return 0
