"""A kernel launched many times in a row, as Taichi compute graphs (``ti.graph``).

Taichi 1.7's Python launch path costs about 65 us plus 5.5 us per ndarray argument on this
project's CPU (``python -m tacrack.bench launches --micro``), before the kernel runs;
the multigrid PCG iteration has 38 arguments, so its launch costs more than the kernel
itself on a small lattice. A compiled graph that dispatches the same kernel G times takes
its arguments once, as a dict, and launches from C++: about 25 us plus 1 us per argument per
dispatch. The kernel is the one a direct call compiles (``Kernel.ensure_compiled`` with
arguments of the same types), so the results are the same bit for bit; the launches run in
the same order.

``Repeat(kernel)(count, *args)`` launches ``kernel(*args)`` ``count`` times: as graphs of
1, 2, 4, ... dispatches (the binary digits of ``count``), built on first use for the
arguments' types and kept; ``repeat(kernel)`` is the process's one ``Repeat`` of a kernel,
``launch(kernel, *args)`` one launch through it. Kernels that return a value cannot run in
a graph (the solver's reductions stay direct calls).
"""
from __future__ import annotations

import taichi as ti
from taichi.lang import impl
from taichi.lang._ndarray import Ndarray
from taichi.lang.matrix import MatrixNdarray, VectorNdarray

MAX_POWER = 5
"""the largest graph dispatches 2**MAX_POWER launches"""

DISPATCHES = [0]
"""kernel launches made through graphs in this process (benchmarks count them with the
direct ones)"""


def _ndarray_dtype(value):
    if isinstance(value, MatrixNdarray):
        return ti.types.matrix(value.n, value.m, value.dtype)
    if isinstance(value, VectorNdarray):
        return ti.types.vector(value.n, value.dtype)
    return value.dtype


class Repeat:
    """``kernel`` (a ``@ti.kernel`` taking ndarrays and scalars, no templates) launched
    ``count`` times in a row through compute graphs."""

    def __init__(self, kernel):
        self.kernel = kernel
        primal = kernel._primal
        if primal.return_type is not None:
            raise ValueError(f"{primal.func.__name__} returns a value: a graph cannot")
        if any(not isinstance(a.annotation, ti.types.ndarray_type.NdarrayType)
               and a.annotation not in (ti.f64, ti.f32, ti.i32, ti.i64)
               for a in primal.arguments):
            raise ValueError(f"{primal.func.__name__}: only ndarray and scalar arguments")
        self.names = [a.name for a in primal.arguments]
        self.annotations = [a.annotation for a in primal.arguments]
        self._convert = [None if isinstance(anno, ti.types.ndarray_type.NdarrayType)
                         else (float if anno in (ti.f64, ti.f32) else int)
                         for anno in self.annotations]
        """per argument: how a scalar is passed (as its annotation says: a Python int given
        for an f64 must reach the graph as a float)"""
        self._graphs = {}
        self.graph_runs = 0
        """graph runs so far (each one Python call, however many launches it holds)"""

    @staticmethod
    def _signature(args):
        return tuple((type(a), a.dtype, getattr(a, "n", 0), getattr(a, "m", 0), len(a.shape))
                     if isinstance(a, Ndarray) else None for a in args)

    def _symbols(self, args):
        out = []
        for name, anno, a in zip(self.names, self.annotations, args):
            if isinstance(a, Ndarray):
                out.append(ti.graph.Arg(ti.graph.ArgKind.NDARRAY, name, dtype=_ndarray_dtype(a),
                                        ndim=len(a.shape)))
            else:
                out.append(ti.graph.Arg(ti.graph.ArgKind.SCALAR, name, dtype=anno))
        return out

    def _graph(self, sig, power, args):
        key = (sig, power)
        g = self._graphs.get(key)
        if g is None:
            symbols = self._symbols(args)
            builder = ti.graph.GraphBuilder()
            for _ in range(1 << power):
                builder.dispatch(self.kernel, *symbols)
            g = self._graphs[key] = builder.compile()
        return g

    def __call__(self, count: int, *args):
        if len(args) != len(self.names):
            raise TypeError(f"{len(self.names)} arguments expected, {len(args)} given")
        if count <= 0:
            return
        sig = self._signature(args)
        named = {n: (a if conv is None else conv(a))
                 for n, conv, a in zip(self.names, self._convert, args)}
        power = MAX_POWER
        while count:
            while (1 << power) > count:
                power -= 1
            self._graph(sig, power, args).run(named)
            self.graph_runs += 1
            DISPATCHES[0] += 1 << power
            count -= 1 << power


class _Direct:
    """``Repeat``'s stand-in once graphs are unsafe (``repeat``): direct launches."""

    def __init__(self, kernel):
        self.kernel = kernel
        self.graph_runs = 0

    def __call__(self, count: int, *args):
        for _ in range(count):
            self.kernel(*args)


_REPEATS: dict = {}
_RUNTIME = [None]
"""the Taichi runtime the cached graphs were built in (``ti.reset`` and ``ti.init`` make a
new one)"""
_RETIRED: list = []
"""graphs built in a runtime that has since been replaced, kept (never freed: see
``repeat``)"""
_UNSAFE = [False]


def repeat(kernel) -> Repeat:
    """The process's one ``Repeat`` of ``kernel`` (its graphs built once). In Taichi 1.7 a
    graph that outlives its program (``ti.reset`` or a new ``ti.init`` while graphs are
    cached) crashes the process once a new program runs graphs, and freeing it afterwards
    crashes too (tests/test_graphs.py). So ``forget()`` before a reset keeps graphs usable;
    without it the old graphs are kept alive and every launch from then on is direct (the
    same kernels and results, the Python-side cost of before)."""
    runtime = impl.get_runtime()
    if _RUNTIME[0] is None:
        _RUNTIME[0] = runtime
    elif runtime is not _RUNTIME[0]:
        _RETIRED.append(dict(_REPEATS))
        _REPEATS.clear()
        _RUNTIME[0] = runtime
        _UNSAFE[0] = True
    rep = _REPEATS.get(kernel)
    if rep is None:
        rep = _REPEATS[kernel] = _Direct(kernel) if _UNSAFE[0] else Repeat(kernel)
    return rep


def forget():
    """Drop every cached graph: call it before ``ti.reset()`` to keep graphs usable in the
    next Taichi program (``repeat``)."""
    _REPEATS.clear()
    _RUNTIME[0] = None


def launch(kernel, *args):
    """``kernel(*args)`` once, through a one-dispatch graph: about a third of a direct
    launch's Python-side cost at 20-40 arguments. Only for kernels that return nothing."""
    repeat(kernel)(1, *args)
