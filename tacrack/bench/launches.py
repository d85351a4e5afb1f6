"""Kernel launches and the Python-side launch overhead of a cube run (issue 11, item 3).

Two measures of the time Taichi's Python wrapper spends around the native launch
(argument checks and packing, the compiled-kernel lookup; on the CPU backend the native
launch runs the kernel, so it holds the kernels' own time):

- ``timer`` (the default): ``Kernel.__call__`` and the native ``Program.launch_kernel`` each
  timed with ``time.perf_counter`` (the program object wrapped for the run), and for the
  compute graphs (``tacrack.solvers.graphs``) ``Graph.run`` against its native ``jit_run``.
  Overhead = wrapper time - native time; the two clock reads per launch (~1 us) are part of
  it, so it is a slight overestimate.
- ``cprofile``: the same split read from a cProfile of the run. cProfile slows every Python
  call inside the wrapper, so this share is an upper bound, several times the timer's.

    python -m tacrack.bench launches [--cells 24] [--hours 16] [--solver default|local]
                                     [--method timer|cprofile]
    python -m tacrack.bench launches --micro   # launch cost against argument count

``--solver default`` (the default): the cube scene as `python -m tacrack.demo cube` runs it
(sequential breaking, 0.1 h, multigrid); ``local``: the cube with the local policy, 0.25 h and
block-Jacobi (``scenes.local_cube``, the cube's default before the speed-accuracy chart, which
the first table of docs/benchmarks.md's "Fewer launches" measured). Kernels are compiled
before the measured run (a tiny cube to 12 h, then the same cube to 1 h), so compiles do not
count as launch overhead.
"""
from __future__ import annotations

import argparse
import cProfile
import contextlib
import json
import pstats
import time


class _Clock:
    def __init__(self):
        self.calls = 0
        self.seconds = 0.0


class _TimedProgram:
    """Forwards every attribute to Taichi's program object; times ``launch_kernel``."""

    def __init__(self, prog, clock: _Clock):
        object.__setattr__(self, "_prog", prog)
        object.__setattr__(self, "_clock", clock)

    def launch_kernel(self, *args):
        t0 = time.perf_counter()
        try:
            return self._prog.launch_kernel(*args)
        finally:
            self._clock.seconds += time.perf_counter() - t0
            self._clock.calls += 1

    def __getattr__(self, name):
        return getattr(self._prog, name)

    def __setattr__(self, name, value):
        setattr(self._prog, name, value)


@contextlib.contextmanager
def _timed_launches():
    """Clocks for (kernel calls, native launches, graph runs, native graph runs)."""
    from taichi.graph import _graph
    from taichi.lang import impl, kernel_impl
    call, native, graph, graph_native = _Clock(), _Clock(), _Clock(), _Clock()
    runtime = impl.get_runtime()
    prog = runtime.prog
    old_call, old_run = kernel_impl.Kernel.__call__, _graph.Graph.run

    def kernel_call(self, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return old_call(self, *args, **kwargs)
        finally:
            call.seconds += time.perf_counter() - t0
            call.calls += 1

    def graph_run(self, args):
        compiled = self._compiled_graph

        class _Timed:
            def jit_run(self_, config, flat):
                t1 = time.perf_counter()
                try:
                    return compiled.jit_run(config, flat)
                finally:
                    graph_native.seconds += time.perf_counter() - t1
                    graph_native.calls += 1
        t0 = time.perf_counter()
        self._compiled_graph = _Timed()
        try:
            return old_run(self, args)
        finally:
            self._compiled_graph = compiled
            graph.seconds += time.perf_counter() - t0
            graph.calls += 1

    runtime.prog = _TimedProgram(prog, native)
    kernel_impl.Kernel.__call__, _graph.Graph.run = kernel_call, graph_run
    try:
        yield call, native, graph, graph_native
    finally:
        runtime.prog = prog
        kernel_impl.Kernel.__call__, _graph.Graph.run = old_call, old_run


def _cprofile_split(prof) -> dict:
    stats = pstats.Stats(prof).stats
    native = [(v[0], v[2]) for k, v in stats.items() if k[0] == "~" and "launch_kernel" in k[2]]
    graph_native = sum(v[2] for k, v in stats.items() if k[0] == "~" and "jit_run" in k[2])
    graph = sum(v[3] for k, v in stats.items() if k[2] == "run" and k[0].endswith("_graph.py"))
    wrapped = sum(v[3] for k, v in stats.items() if k[2] == "wrapped" and "kernel_impl" in k[0])
    return {"launches": sum(n for n, _ in native), "wrapped_s": wrapped,
            "native_s": sum(t for _, t in native), "graph_s": graph,
            "graph_native_s": graph_native}


def measure(cells: int, hours: float, solver: str = "default", method: str = "timer") -> dict:
    from tacrack.scenes import get_scene, local_cube, with_changes
    from tacrack.simulation import Simulation
    scene = {"default": lambda preset: get_scene("cube", preset), "local": local_cube}[solver]
    # compile first: the break rounds' kernels on the tiny cube, the solver's (the multigrid
    # cycle's depend on the hierarchy's depth) on this cube
    Simulation(with_changes(scene("tiny"), hours=12.0, frame_every_h=12.0)).run()
    cfg = with_changes(scene("default"), cell_size=4.0 / cells, hours=hours,
                       frame_every_h=hours)
    Simulation(with_changes(cfg, hours=1.0, frame_every_h=1.0)).run()
    sim = Simulation(cfg)
    if method == "timer":
        with _timed_launches() as (call, native, graph, graph_native):
            t0 = time.perf_counter()
            res = sim.run()
            wall = time.perf_counter() - t0
        split = {"launches": native.calls, "wrapped_s": call.seconds, "native_s": native.seconds,
                 "graph_s": graph.seconds, "graph_native_s": graph_native.seconds,
                 "graph_runs": graph.calls}
    else:
        prof = cProfile.Profile()
        t0 = time.perf_counter()
        prof.enable()
        res = sim.run()
        prof.disable()
        wall = time.perf_counter() - t0
        split = _cprofile_split(prof)
    over = (split["wrapped_s"] - split["native_s"]) + (split["graph_s"] - split["graph_native_s"])
    out = {"solver": solver, "method": method, "cells": cells, "hours": hours,
           "wall_s": round(wall, 1), "launches": split["launches"],
           "graph_runs": split.get("graph_runs"),
           "kernel_calls_s": round(split["wrapped_s"], 1),
           "native_launch_s": round(split["native_s"], 1),
           "graph_s": round(split["graph_s"], 2), "graph_native_s": round(split["graph_native_s"], 2),
           "python_overhead_s": round(over, 2),
           "python_overhead_share": round(over / wall, 3),
           "cg_iterations": sum(f.cg_iterations for f in res.frames),
           "broken": len(res.broken_set())}
    return out


def micro(arg_counts=(1, 10, 38), launches: int = 2000) -> list[dict]:
    """Microseconds per launch of a kernel that does next to nothing (one loop over 64
    elements) with 1 / 10 / 38 ndarray arguments: called directly, and through compute
    graphs (``tacrack.solvers.graphs``) of 1 and 16 dispatches. The kernels are written to a
    temporary module (Taichi reads a kernel's source from its file)."""
    import importlib.util
    import tempfile
    from pathlib import Path

    import taichi as ti

    from tacrack.solvers import graphs
    lines = ["import taichi as ti", "nd = ti.types.ndarray()"]
    for k in arg_counts:
        lines += ["@ti.kernel",
                  f"def k{k}(" + ", ".join(f"a{i}: nd" for i in range(k)) + "):",
                  "    for i in a0:", "        a0[i] += 1.0"]
    folder = tempfile.mkdtemp(prefix="tacrack_launch_micro_")
    path = Path(folder) / "launch_micro_kernels.py"
    path.write_text("\n".join(lines) + "\n")
    spec = importlib.util.spec_from_file_location("launch_micro_kernels", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    arrays = [ti.ndarray(ti.f64, shape=64) for _ in range(max(arg_counts))]

    def per_launch(fn, calls, per_call=1):
        fn()
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        ti.sync()
        return (time.perf_counter() - t0) / (calls * per_call) * 1e6

    rows = []
    for k in arg_counts:
        kern, args = getattr(mod, f"k{k}"), arrays[:k]
        rep = graphs.Repeat(kern)
        rows.append({"ndarray_args": k,
                     "direct_us": round(per_launch(lambda: kern(*args), launches), 1),
                     "graph_1_us": round(per_launch(lambda: rep(1, *args), launches), 1),
                     "graph_16_us": round(per_launch(lambda: rep(16, *args), launches // 16,
                                                     16), 1)})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m tacrack.bench launches", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cells", type=int, default=24)
    ap.add_argument("--hours", type=float, default=16.0)
    ap.add_argument("--solver", choices=("default", "local"), default="default",
                    help="the cube scene's own solver settings, or the local policy's "
                         "(scenes.local_cube)")
    ap.add_argument("--method", choices=("timer", "cprofile"), default="timer",
                    help="clocks around the launches (default) or cProfile (an upper bound)")
    ap.add_argument("--micro", action="store_true",
                    help="only the launch cost of a near-empty kernel with 1 / 10 / 38 "
                         "ndarray arguments, direct and through compute graphs")
    args = ap.parse_args(argv)
    if args.micro:
        for row in micro():
            print(json.dumps(row))
        return
    if args.cells < 2 or args.hours <= 0:
        ap.error("--cells must be at least 2 and --hours positive")
    print(json.dumps(measure(args.cells, args.hours, args.solver, args.method)))
