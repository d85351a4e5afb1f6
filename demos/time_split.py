"""Where a run's wall time goes, by stage: clocks (time.perf_counter) on the functions each
stage runs, around a whole ``python -m tacrack.demo`` run with the same arguments.

    python demos/time_split.py SCENE.json --cells 32 --no-render --out /tmp/split --overwrite

Prints, after the run, each clocked function's total seconds, its share of the whole run and
its calls. The stages nest (``static.step`` holds ``newton.solve``, which holds
``newton.pcg`` and the multigrid rebuilds; ``break_round`` holds ``break_springs``), so the
shares do not add up to 100 %. ``record`` is the main thread's part of writing frames (the
snapshot copied out, then handed to the recorder's writer thread, ``recorder.BACKGROUND``);
``recorder.write`` the part of it spent in ``Recorder.write``, waiting for the previous frame
included. Unlike cProfile, the clocks cost ~1 us per call, so Python-heavy stages are not
inflated. docs/benchmarks.md, "The run's own bookkeeping".
"""
from __future__ import annotations

import atexit
import collections
import sys
import time

_SECONDS = collections.defaultdict(float)
_CALLS = collections.Counter()


def _clock(owner, name: str, label: str):
    inner = getattr(owner, name)

    def clocked(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            _SECONDS[label] += time.perf_counter() - t0
            _CALLS[label] += 1

    setattr(owner, name, clocked)


def main(argv: list[str]) -> int:
    import tacrack.drying as drying
    import tacrack.recorder as recorder
    import tacrack.simulation as simulation
    import tacrack.solvers.multigrid as multigrid
    import tacrack.solvers.newton as newton
    import tacrack.solvers.static as static
    from tacrack import demo

    for name in ("record", "break_round", "break_springs", "_drop"):
        _clock(simulation.Simulation, name, name)
    _clock(drying.SkinDrying, "expose", "skin.expose")
    _clock(recorder.Recorder, "write", "recorder.write")
    _clock(newton.NewtonPCG, "solve", "newton.solve")
    _clock(newton.NewtonPCG, "pcg", "newton.pcg")
    _clock(multigrid.Multigrid, "setup", "multigrid.setup")
    _clock(static.QuasiStatic, "settle", "settle (compiles)")
    _clock(static.QuasiStatic, "step", "static.step")
    t0 = time.perf_counter()

    def report():
        total = time.perf_counter() - t0
        print(f"whole run {total:.1f} s", file=sys.stderr)
        for label, s in sorted(_SECONDS.items(), key=lambda kv: -kv[1]):
            print(f"  {label:20s} {s:8.2f} s {100 * s / total:5.1f} %  calls {_CALLS[label]}",
                  file=sys.stderr)

    atexit.register(report)
    return demo.main(argv)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
