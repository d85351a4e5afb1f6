"""Block-Jacobi against multigrid PCG (``solver.preconditioner``) on cubes of n cells a side.

The cube scene (as ``scaling``: 4 cm, glued base, tolerance 1e-6, 0.25 h steps) run to
``hours`` with each preconditioner in turn, side by side in one process (Taichi's CPU
backend on ``--threads`` threads, 1 by default: iteration counts do not depend on it, wall
times are then comparable). Reported per size and preconditioner: Newton iterations per
relaxation, CG iterations per Newton iteration, wall seconds, and for multigrid the setup
count and seconds per setup; the wall-time ratio multigrid / jacobi; power-law exponents
of CG per Newton against n (least squares in log-log); with ``--repeat``, Jacobi and the
multigrid variants alternated; Taichi kernel launches per CG iteration (the whole run's).
"""
import argparse
import csv
import time
from pathlib import Path

from tacrack.bench import add_size_options, sizes_and_hours
from tacrack.bench.scaling import fit


LAUNCHES = [0]
PROFILE = [False]
"""``--kernel-profile``: Taichi's kernel profiler on, the PCG kernels' time per CG iteration"""


def pcg_kernel_ms() -> float:
    """Milliseconds in the PCG's own kernels since the profiler was cleared: block-Jacobi's
    ``cg_start`` and ``cg_iterations*``, the multigrid cycle's (``mg_cycle``, its apply and
    iteration kernels), every task of each (Taichi's kernel profiler)."""
    from taichi.profiler.kernel_profiler import get_default_kernel_profiler
    prof = get_default_kernel_profiler()
    prof._update_records()  # noqa: SLF001 (no public per-kernel totals in Taichi 1.7)
    prof._count_statistics()  # noqa: SLF001
    return sum(st.total_time for name, st in prof._statistical_results.items()  # noqa: SLF001
               if name.startswith(("mg_cycle", "cg_iterations", "cg_start")))


def count_launches():
    """Count every direct Taichi kernel launch of the process (``LAUNCHES[0]``; those
    through graphs are ``graphs.DISPATCHES``): wraps ``Kernel.launch_kernel`` (a Python
    call; its cost is noise against a launch's)."""
    from taichi.lang import kernel_impl
    kern = kernel_impl.Kernel
    if getattr(kern, "_tacrack_counted", False):
        return
    orig = kern.launch_kernel

    def launch(self, *args):
        LAUNCHES[0] += 1
        return orig(self, *args)

    kern.launch_kernel = launch
    kern._tacrack_counted = True


def run_one(n: int, hours: float, preconditioner: str, **mg) -> dict:
    """The cube scene at n cells a side to ``hours`` (``mg``: ``Multigrid`` keyword
    arguments, e.g. growth, max_age, degree_fine)."""
    from tacrack.scenes import CUBE_SIZE_CM, local_cube, with_changes
    from tacrack.simulation import Simulation
    from tacrack.solvers import multigrid as MG
    cfg = with_changes(local_cube("tiny"), cell_size=CUBE_SIZE_CM / n, hours=hours,
                       frame_every_h=hours, **{"solver.preconditioner": preconditioner})
    relaxes = [0]

    def watch(event, **info):
        if event == "relax":
            relaxes[0] += 1

    saved = {k: getattr(MG.Multigrid.__init__, "__kwdefaults__")[k] for k in mg}
    MG.Multigrid.__init__.__kwdefaults__.update(mg)
    try:
        sim = Simulation(cfg, observers=[watch])
    finally:
        MG.Multigrid.__init__.__kwdefaults__.update(saved)
    from tacrack.solvers import graphs
    launches0 = LAUNCHES[0] + graphs.DISPATCHES[0]
    if PROFILE[0]:
        import taichi as ti
        ti.profiler.clear_kernel_profiler_info()
    t0, c0 = time.perf_counter(), time.process_time()
    res = sim.run()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    pcg_ms = pcg_kernel_ms() if PROFILE[0] else 0.0
    launches = LAUNCHES[0] + graphs.DISPATCHES[0] - launches0  # direct and through graphs
    newton = sum(f.relax_iterations for f in res.frames)
    cg = sum(f.cg_iterations for f in res.frames)
    mgo = sim.stepper.newton.multigrid
    return {"n": n, "preconditioner": preconditioner, "hours": hours,
            "options": " ".join(f"{k}={v}" for k, v in mg.items()),
            "nodes": sim.lattice.node_count, "springs": sim.lattice.spring_count,
            "relaxations": relaxes[0], "newton": newton, "cg": cg,
            "newton_per_relax": newton / max(1, relaxes[0]), "cg_per_newton": cg / max(1, newton),
            "breaks": len(res.broken_set()), "wall_s": wall, "cpu_s": cpu,
            "pcg_ms_per_cg": pcg_ms / max(1, cg),
            "launches_per_cg": launches / max(1, cg),
            "cycle_launches_per_cg": mgo.launches / max(1, cg) if mgo else 0.0,
            "levels": len(mgo.levels) + 1 if mgo else 1,
            "additive": mgo.additive if mgo else 0,
            "setups": mgo.setups if mgo else 0,
            "rebuilds_by_rule": mgo.rebuilds_stale if mgo else 0,
            "pcg_solves": mgo.solves if mgo else 0,
            "setup_s_each": mgo.setup_seconds / max(1, mgo.setups) if mgo else 0.0,
            "setup_share": mgo.setup_seconds / wall if mgo else 0.0}


def run(*, sizes, hours, out: Path, repeat: int = 1, variants=({},)):
    count_launches()
    rows = []
    for n, h in zip(sizes, hours):
        # warm-up: compile or load every kernel (the cycle's depends on the level count)
        run_one(n, 0.25, "jacobi")
        for v in variants:
            run_one(n, 0.25, "multigrid", **v)
        for rep in range(repeat):  # A B A B: jacobi, then each multigrid variant, repeated
            j = run_one(n, h, "jacobi")
            j["wall_ratio"], j["rep"], j["cpu_ratio"] = 1.0, rep, 1.0
            rows.append(j)
            pairs = [j]
            for v in variants:
                r = run_one(n, h, "multigrid", **v)
                r["wall_ratio"], r["rep"] = r["wall_s"] / j["wall_s"], rep
                r["cpu_ratio"] = r["cpu_s"] / j["cpu_s"]
                rows.append(r)
                pairs.append(r)
            for r in pairs:
                pc = r["preconditioner"]
                print(f"n={n:3d} {pc:9s} {r['options']:24s} {h:5.2f} h  relax {r['relaxations']:3d}  "
                      f"Newton/relax {r['newton_per_relax']:5.2f}  CG/Newton {r['cg_per_newton']:7.2f}  "
                      f"breaks {r['breaks']:4d}  wall {r['wall_s']:7.2f} s  ratio {r['wall_ratio']:5.2f}  "
                      f"cpu {r['cpu_s']:7.2f} s  ratio {r['cpu_ratio']:5.2f}  "
                      f"launches/CG {r['launches_per_cg']:5.2f} (PCG's {r['cycle_launches_per_cg']:4.2f})"
                      + (f"  PCG kernels {r['pcg_ms_per_cg']:6.2f} ms/CG" if PROFILE[0] else "")
                      + (f"  levels {r['levels']}  setups {r['setups']} (for {r['pcg_solves']} PCG solves) "
                         f"x {r['setup_s_each']:.3f} s ({100 * r['setup_share']:.1f}% of wall)"
                         if pc == "multigrid" else ""),
                      flush=True)
    fits = {}
    if len(sizes) >= 2:
        print("\nexponents of CG per Newton ~ n^p:")
        for pc in ("jacobi", "multigrid"):
            # jacobi has no options; multigrid: the first variant's rows
            sel = [r for r in rows if r["preconditioner"] == pc and r["rep"] == 0
                   and (pc == "jacobi" or r["options"] == rows[1]["options"])]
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
    ap.add_argument("--repeat", type=int, default=1,
                    help="runs of each preconditioner per size, alternated (A B A B)")
    ap.add_argument("--variant", action="append", default=None, metavar="K=V[,K=V]",
                    help="a multigrid variant (Multigrid keyword arguments, e.g. "
                         "growth=1e9,max_age=1 rebuilds every solve); repeatable")
    ap.add_argument("--kernel-profile", action="store_true",
                    help="Taichi's kernel profiler on: milliseconds of the PCG's kernels per CG "
                         "iteration (profiling adds a little to every launch)")
    ap.add_argument("--out", type=Path, default=Path("docs/bench"))
    args = ap.parse_args(argv)
    PROFILE[0] = args.kernel_profile
    variants = [dict((k, float(v) if "." in v or "e" in v else int(v))
                     for k, v in (kv.split("=") for kv in spec.split(",")))
                for spec in args.variant] if args.variant else [{}]
    import taichi as ti
    ti.init(arch=ti.cpu, default_fp=ti.f64, log_level=ti.WARN, offline_cache=True,
            cpu_max_num_threads=args.threads, kernel_profiler=args.kernel_profile)
    sizes, hours = sizes_and_hours(args, quick=([8, 12, 16], [1.0]),
                                   full=([16, 24, 32, 48], [2.0]))
    run(sizes=sizes, hours=hours, out=args.out, repeat=args.repeat, variants=variants)
    return 0
