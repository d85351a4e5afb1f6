"""``solvers.graphs.Repeat``: a kernel launched many times through compute graphs gives what
as many direct launches give, bit for bit (the reference: the direct launches themselves)."""

import numpy as np
import pytest
import taichi as ti

from tacrack.solvers import graphs

nd = ti.types.ndarray()


@ti.kernel
def _step(x: nd, m: nd, hits: nd, a: ti.f64, k: ti.i32):
    """x <- M x * a + sin(x) per node, and a serial counter: each launch depends on the
    last, in floating point that does not commute, so order and count both show."""
    for i in x:
        x[i] = m[i] @ x[i] * a + ti.sin(x[i])
    for _ in range(1):
        hits[0] += k


def _arrays(seed=0, n=37):
    rng = np.random.default_rng(seed)
    x = ti.Vector.ndarray(3, ti.f64, shape=n)
    m = ti.Matrix.ndarray(3, 3, ti.f32, shape=n)
    hits = ti.ndarray(ti.i32, shape=1)
    x.from_numpy(rng.normal(size=(n, 3)))
    m.from_numpy((rng.normal(size=(n, 3, 3)) * 0.3).astype(np.float32))
    hits.from_numpy(np.zeros(1, np.int32))
    return x, m, hits


@pytest.mark.parametrize("count", [0, 1, 2, 5, 16, 37, 100])
def test_repeat_is_count_direct_launches_bit_for_bit(count):
    x1, m1, h1 = _arrays()
    x2, m2, h2 = _arrays()
    for _ in range(count):
        _step(x1, m1, h1, 0.7, 3)
    rep = graphs.Repeat(_step)
    rep(count, x2, m2, h2, 0.7, 3)
    assert np.array_equal(x1.to_numpy(), x2.to_numpy())
    assert h2.to_numpy()[0] == 3 * count == h1.to_numpy()[0]
    # one graph run per binary digit of count, graphs of at most 2**MAX_POWER launches
    big, rest = divmod(count, 1 << graphs.MAX_POWER)
    assert rep.graph_runs == big + bin(rest).count("1")


def test_repeat_takes_new_arrays_and_scalars_each_call():
    """The graphs hold types, not arrays: a second call on other arrays and another scalar
    acts on those."""
    rep = graphs.Repeat(_step)
    xa, ma, ha = _arrays(1)
    xb, mb, hb = _arrays(2)
    ref_x, ref_m, ref_h = _arrays(2)
    rep(3, xa, ma, ha, 0.5, 1)
    rep(3, xb, mb, hb, -0.25, 2)
    for _ in range(3):
        _step(ref_x, ref_m, ref_h, -0.25, 2)
    assert np.array_equal(xb.to_numpy(), ref_x.to_numpy())
    assert hb.to_numpy()[0] == 6 and ha.to_numpy()[0] == 3


def test_repeat_refuses_a_wrong_argument_count():
    x, m, h = _arrays()
    with pytest.raises(TypeError, match="5 arguments expected, 3 given"):
        graphs.Repeat(_step)(2, x, m, h)


def test_graphs_survive_a_new_taichi_program():
    """``graphs.forget()`` before ``ti.reset`` and a new ``ti.init`` (``bench gpu`` does
    this): the next launch builds new graphs and gives the right numbers; a reset without it
    falls back to direct launches, with the right numbers and no crash (a graph outliving
    its program crashes Taichi 1.7). In a subprocess, so this session's Taichi is left
    alone."""
    import subprocess
    import sys
    code = (
        "import numpy as np, taichi as ti\n"
        "from tacrack.solvers import graphs, kernels as K\n"
        "for _ in range(2):\n"
        "    graphs.forget(); ti.reset()\n"
        "    ti.init(arch=ti.cpu, default_fp=ti.f64, log_level=ti.ERROR)\n"
        "    a = ti.Vector.ndarray(3, ti.f64, shape=4); b = ti.Vector.ndarray(3, ti.f64, shape=4)\n"
        "    o = ti.Vector.ndarray(3, ti.f64, shape=4)\n"
        "    a.from_numpy(np.ones((4, 3))); b.from_numpy(np.full((4, 3), 2.0))\n"
        "    graphs.launch(K.axpy_to, o, a, 0.5, b)\n"
        "    assert np.array_equal(o.to_numpy(), np.full((4, 3), 2.0)), o.to_numpy()\n"
        "assert isinstance(graphs.repeat(K.axpy_to), graphs.Repeat)\n"
        "for _ in range(2):\n"
        "    ti.reset(); ti.init(arch=ti.cpu, default_fp=ti.f64, log_level=ti.ERROR)\n"
        "    a = ti.Vector.ndarray(3, ti.f64, shape=4); b = ti.Vector.ndarray(3, ti.f64, shape=4)\n"
        "    o = ti.Vector.ndarray(3, ti.f64, shape=4)\n"
        "    a.from_numpy(np.ones((4, 3))); b.from_numpy(np.full((4, 3), 2.0))\n"
        "    graphs.repeat(K.axpy_to)(3, o, a, 0.5, b)\n"
        "    assert np.array_equal(o.to_numpy(), np.full((4, 3), 2.0)), o.to_numpy()\n"
        "    assert not isinstance(graphs.repeat(K.axpy_to), graphs.Repeat)\n"
        "print('ok')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().endswith("ok")
