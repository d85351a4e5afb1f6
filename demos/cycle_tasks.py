"""What the additive multigrid PCG iteration's tasks cost right after a hierarchy rebuild and
again a moment later, by Taichi's kernel profiler (per parallel loop of ``mg_cycle``):

    python demos/cycle_tasks.py [CELLS] [ITERATIONS]
    OPENBLAS_NUM_THREADS=2 python demos/cycle_tasks.py 32

The cube at CELLS a side (32 by default) with the additive cycle is dried 1 h; then the
hierarchy is rebuilt (its numpy part included: the coarsest level's eigh) and ITERATIONS (20)
PCG iterations are timed, then a pass of the tangent product alone ITERATIONS times, then the
iterations again. Importing tacrack puts OpenBLAS on one thread unless OPENBLAS_NUM_THREADS is
set (tacrack/__init__.py); setting it in front compares. On this project's 2-core machine the
per-task times vary from run to run by up to 2x (docs/benchmarks.md, "OpenBLAS threads"):
compare runs repeated and alternated, not single ones. Prints the largest tasks' microseconds per launch.
"""
from __future__ import annotations

import collections
import os
import sys


def main(argv: list[str]) -> int:
    try:
        cells = int(argv[0]) if argv else 32
        iterations = int(argv[1]) if len(argv) > 1 else 20
    except ValueError:
        cells = iterations = 0
    if len(argv) > 2 or cells < 4 or iterations < 1:
        print("usage: cycle_tasks.py [CELLS >= 4] [ITERATIONS >= 1]", file=sys.stderr)
        return 2
    import taichi as ti

    from tacrack.solvers.taichi_compile import quicker_compiles
    quicker_compiles()
    ti.init(arch=ti.cpu, default_fp=ti.f64, cpu_max_num_threads=2, kernel_profiler=True)
    from taichi.profiler.kernel_profiler import get_default_kernel_profiler

    from tacrack.scenes import CUBE_SIZE_CM, local_cube, with_changes
    from tacrack.simulation import Simulation
    from tacrack.solvers import graphs
    from tacrack.solvers import kernels as K

    cfg = with_changes(local_cube("tiny"), cell_size=CUBE_SIZE_CM / cells, hours=1.0,
                       frame_every_h=1.0, **{"solver.preconditioner": "multigrid",
                                             "solver.multigrid_cycle": "additive"})
    sim = Simulation(cfg)
    sim.run()
    newton = sim.stepper.newton
    mech, mg, scal = newton.mech, newton.multigrid, newton.cg_scalars
    r, z, p, q, u = newton.cg_r, newton.cg_z, newton.cg_p, newton.cg_q, newton.cg_u
    prof = get_default_kernel_profiler()

    def start():
        # a solve that does not stop (a relative tolerance of 1e-15)
        graphs.launch(K.pcg_reset, mech.force, r, u, scal)
        mg.apply(r, z, newton.precond, scal)
        K.pcg_begin(r, z, p, mech.partial, scal, 1e-30)
        ti.sync()
        ti.profiler.clear_kernel_profiler_info()

    def show(prefix: str, label: str):
        ti.sync()
        prof._update_records()  # noqa: SLF001 (no public per-task records in Taichi 1.7)
        total, count = collections.defaultdict(float), collections.Counter()
        for rec in prof._traced_records:  # noqa: SLF001
            if rec.name.startswith(prefix):
                total[rec.name] += rec.kernel_time
                count[rec.name] += 1
        print(f"{label}: {sum(total.values()) / iterations:.2f} ms per launch")
        for name in sorted(total, key=lambda k: -total[k])[:5]:
            print(f"  {name:48s} {1000 * total[name] / count[name]:8.1f} us")

    print(f"n = {cells}, OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}, "
          f"{iterations} launches each")
    mech.geometry()
    mech.forces()
    mech.block_jacobi(newton.precond, 0.0)
    mg.setup(0.0)  # a rebuild, as prepare makes one
    start()
    mg.iterate(p, q, u, r, z, newton.precond, scal, 0.0, count=iterations)
    show("mg_cycle", "PCG iterations right after a rebuild")
    start()
    for _ in range(iterations):
        mech.tangent_apply_dev(p, q, 0.0, scal)
    show("tangent_apply_dev", "the tangent product alone")
    start()
    mg.iterate(p, q, u, r, z, newton.precond, scal, 0.0, count=iterations)
    show("mg_cycle", "PCG iterations again")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
