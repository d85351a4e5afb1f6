"""Throughput of the relaxation's inner iteration (one block-Jacobi PCG iteration).

One iteration = ``tangent_apply`` (q = K p, gathered per node through the CSR
adjacency) + ``cg_step`` (u, r, z = P r, two dot products) + ``cg_direction``
(p = z + beta p), exactly as ``tacrack.solvers.static._pcg`` runs them. It is
timed on the Model of an n^3-cube lattice (the cube scene, glued base) whose
springs carry realistic tangent data (positions perturbed by 2 % of h, the
outer layer dried to 15 h, so ha != 0 and k varies), beside:

- a vectorised numpy implementation of the same iteration (same start vector;
  agreement after a few iterations is printed, target ~1e-10 relative);
- a STREAM-like triad (numpy and a Taichi kernel, the better is the machine's
  bandwidth B); the iteration's compulsory traffic (every array it touches
  read once, every array it writes written once) over B is the floor;
- the same floor again with B measured just before and just after each timing of the
  solver's PCG (``BandwidthProbe``), so time and bandwidth come from one machine state;
- beside the same timings, the cores' speed (``ComputeProbe``: register-only multiply-add
  chains) and the share of the machine's CPU ticks a hypervisor stole (``steal_ticks``);
- the PCG the solver runs (``kernels.cg_iterations_dev``) in f64 and f32 storage, each with
  the tangent read per spring and per adjacency entry (``solver.tangent_layout``);
- a variant tangent kernel (``--variant``): per-CSR-entry coefficients in f32
  (neighbour, direction, ha, hb stored in CSR order, no indirection through
  the spring index), f64 accumulation, and the preconditioner in f32.

Spring updates per second = spring_count * iterations / seconds.
"""


import argparse
import csv
import math
import time
from pathlib import Path

import numpy as np
import taichi as ti
from tacrack.solvers import kernels as K

nd = ti.types.ndarray()
BLOCK = K.BLOCK  # the production kernels' block size, so the variant is compared like for like


# --- bandwidth ---------------------------------------------------------------------
@ti.kernel
def _triad(a: nd, b: nd, c: nd, s: ti.f64):
    for i in a:
        a[i] = b[i] + s * c[i]


def _threaded_add(a, b, c, threads: int) -> float:
    """Seconds of ``np.add(b, c, out=a)`` split in ``threads`` contiguous parts, each on a
    thread of its own (numpy's loops release the GIL, so the parts run at once)."""
    import threading
    n = len(a)
    cuts = [slice(k * n // threads, (k + 1) * n // threads) for k in range(threads)]
    jobs = [threading.Thread(target=np.add, args=(b[p], c[p]), kwargs={"out": a[p]})
            for p in cuts]
    t0 = time.perf_counter()
    for j in jobs:
        j.start()
    for j in jobs:
        j.join()
    return time.perf_counter() - t0


def _threads() -> int:
    """The threads Taichi's CPU loops run on."""
    return max(1, int(getattr(ti.cfg, "cpu_max_num_threads", 1) or 1))


class BandwidthProbe:
    """The machine's bandwidth, measured at the start and again beside each timing: best of
    ``repeats`` of numpy's add split over Taichi's threads (``_threaded_add``, STREAM's 24
    bytes per element) on arrays kept for the run. A fraction of the floor from one B measured at the start
    divides a timing by a bandwidth taken in another machine state; this one pairs them."""

    def __init__(self, n_elems: int = 1 << 25):
        self.b = np.random.default_rng(0).random(n_elems)
        self.c = np.random.default_rng(1).random(n_elems)
        self.a = np.empty_like(self.b)
        self.threads = _threads()

    def GBps(self, repeats: int = 3) -> float:
        t = min(_threaded_add(self.a, self.b, self.c, self.threads) for _ in range(repeats))
        return 24.0 * len(self.a) / t / 1e9


@ti.kernel
def _spin(out: nd, iters: ti.i32):
    """A chain of dependent multiply-adds per task, in registers: compute-bound, no memory."""
    for t in out:
        v = 1e-3 * t
        for _ in range(iters):
            v = v * 0.9999999 + 1e-7
        out[t] = v


class ComputeProbe:
    """The cores' own speed beside each timing: best of ``repeats`` of ``_spin`` over 64 tasks
    per thread, in G chain steps per second. It touches no memory, so where a timing is slow
    while this probe is not, the cores ran at their speed and the time went elsewhere (memory,
    caches, scheduling); where both are slow, the cores were (their clock, or time taken by
    other tenants of the machine: ``steal_ticks``)."""

    def __init__(self, iters: int = 1 << 17):
        self.threads = _threads()
        self.out = ti.ndarray(ti.f64, shape=64 * self.threads)
        self.iters = iters
        _spin(self.out, 8)  # compiled outside the timings
        ti.sync()

    def Gsteps(self, repeats: int = 3) -> float:
        best = math.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            _spin(self.out, self.iters)
            ti.sync()
            best = min(best, time.perf_counter() - t0)
        return self.out.shape[0] * self.iters / best / 1e9


def steal_ticks() -> tuple[int, int] | None:
    """(steal, total) CPU ticks of the whole machine so far, from /proc/stat (Linux; None
    elsewhere): the steal column counts the time a hypervisor ran others on our CPUs."""
    try:
        with open("/proc/stat") as fh:
            fields = fh.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu" or len(fields) < 9:
        return None
    ticks = [int(f) for f in fields[1:]]
    return ticks[7], sum(ticks[:8])


def _steal_share(before, after) -> float:
    if before is None or after is None or after[1] <= before[1]:
        return math.nan
    return (after[0] - before[0]) / (after[1] - before[1])


def stream_triad(probe: BandwidthProbe, repeats: int = 5) -> dict:
    """Best-of-``repeats`` bandwidth [GB/s] (STREAM convention: 24 bytes/element,
    write-allocate not counted) of numpy's one-pass ``a = b + c`` (STREAM's Add: numpy
    has no one-pass triad; a two-pass ``b + s*c`` would move 40 bytes) on one thread and
    split over as many threads as Taichi runs (``threads_GBps``: what the iteration's two
    threads can draw; one thread alone draws less, so a floor from it would be too low),
    and of a Taichi triad kernel ``a = b + s c`` over ndarrays (slower here than either:
    Taichi's loop does not stream at the machine's rate)."""
    a, b, c = probe.a, probe.b, probe.c
    n_elems = len(a)
    best_np = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        np.add(b, c, out=a)
        best_np = min(best_np, time.perf_counter() - t0)
    threads_GBps = probe.GBps(repeats)
    ta, tb, tc = (ti.ndarray(ti.f64, shape=n_elems) for _ in range(3))
    tb.from_numpy(b)
    tc.from_numpy(c)
    _triad(ta, tb, tc, 3.0)
    ti.sync()
    best_ti = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        _triad(ta, tb, tc, 3.0)
        ti.sync()
        best_ti = min(best_ti, time.perf_counter() - t0)
    check = float(np.max(np.abs(ta.to_numpy() - (b + 3.0 * c))))
    bytes_ = 24.0 * n_elems
    return {"numpy_GBps": bytes_ / best_np / 1e9, "taichi_GBps": bytes_ / best_ti / 1e9,
            "threads_GBps": threads_GBps, "threads": probe.threads,
            "best_GBps": max(bytes_ / best_np / 1e9, bytes_ / best_ti / 1e9, threads_GBps),
            "taichi_check": check, "elements": n_elems}


# --- the lattice under test ----------------------------------------------------------
def build_model(n: int, *, seed: int = 0, precision: str = "f64"):
    """The n^3-cube scene's arrays with realistic tangent data (see module docstring), as
    one flat namespace: the kernel arguments of the model, the state, the mechanics
    workspace and the Newton-PCG scratch, by the names the kernels give them
    (``precision``: ``solver.tangent_precision``, the storage of directions, tangent
    coefficients and preconditioner blocks; ``coefs``: what the tangent products read, per
    spring; ``entry_layout`` gives the per-entry form)."""
    from types import SimpleNamespace

    from tacrack.model import build_model as build
    from tacrack.physics.lattice import build_box
    from tacrack.scenes import CUBE_SIZE_CM, local_cube, with_changes
    from tacrack.solvers.newton import NewtonPCG, NewtonSettings
    from tacrack.solvers.ops import Mechanics
    from tacrack.state import new_state

    cfg = with_changes(local_cube("tiny"), cell_size=CUBE_SIZE_CM / n)
    lat = build_box(cfg.size, cfg.cell_size, density=cfg.clay.density)
    model = build(lat, cfg)
    state = new_state(model)
    mech = Mechanics(model, state, precision=precision)
    newton = NewtonPCG(mech, NewtonSettings.from_config(cfg.solver))
    rng = np.random.default_rng(seed)
    x0 = model.x_rest
    fixed = state.node_fixed()
    x = x0 + 0.02 * cfg.cell_size * rng.standard_normal(x0.shape) * (fixed != 7)[:, None]
    mech.x.from_numpy(x)
    lo, hi = x0.min(axis=0), x0.max(axis=0)
    on_box = ((np.abs(x0 - lo) < 1e-9) | (np.abs(x0 - hi) < 1e-9)).any(axis=1)
    state.set("spring_surface", on_box[lat.spring_nodes].any(axis=1))
    state.sync()
    mech.dry(15.0, incremental=False)
    mech.geometry()
    d = model.dev
    return SimpleNamespace(
        node_count=model.node_count, spring_count=model.spring_count, x=mech.x,
        node_mass=d.node_mass, node_fixed=mech.node_fixed, node_fixed_np=fixed,
        node_anchor_k=d.node_anchor_k, node_anchor_k_np=model.node_anchor_k,
        contact_k=model.contact_k, csr_offset=d.csr_offset, csr_neighbour=d.csr_neighbour,
        csr_spring=d.csr_spring, spring_dir=mech.spring_dir, spring_ha=mech.spring_ha,
        spring_hb=mech.spring_hb, partial=mech.partial, table_args=mech.table_args,
        precond=newton.precond, cg_u=newton.cg_u, cg_r=newton.cg_r, cg_z=newton.cg_z,
        cg_p=newton.cg_p, cg_q=newton.cg_q, precision=precision, layout="spring",
        coefs=mech.tangent_coefs())


def entry_layout(m):
    """``build_model``'s namespace with the tangent copied per adjacency entry
    (``solver.tangent_layout = 'entry'``, ``kernels.entry_tangent``) for the tangent
    products; everything else shared with ``m``."""
    from types import SimpleNamespace
    entry = ti.Vector.ndarray(K.ENTRY_WIDTH, m.spring_dir.dtype, shape=m.csr_spring.shape[0])
    K.entry_tangent(m.csr_spring, m.spring_dir, m.spring_ha, m.spring_hb, entry)
    return SimpleNamespace(**{**vars(m), "layout": "entry",
                              "coefs": (entry, m.spring_ha, m.spring_hb)})


@ti.kernel
def _cg_step(alpha: ti.f64, u: nd, p: nd, r: nd, q: nd, precond: nd, z: nd, partial: nd) -> K.vec2:
    """The unfused PCG update, first half: u += alpha p; r -= alpha q; z = P r; returns
    (r . z, r . r). Kept here (not in the solver) to time against the fused cg_update."""
    n = r.shape[0]
    nb = (n + K.BLOCK - 1) // K.BLOCK
    for blk in range(nb):
        acc = 0.0
        acc2 = 0.0
        for i in range(blk * K.BLOCK, ti.min(n, blk * K.BLOCK + K.BLOCK)):
            acc += K._cg_row(i, alpha, u, p, r, q, precond, z)
            acc2 += r[i].dot(r[i])
        partial[blk, 0] = acc
        partial[blk, 1] = acc2
    return ti.Vector([K._block_sum(partial, nb, 0), K._block_sum(partial, nb, 1)])


@ti.kernel
def _cg_direction(beta: ti.f64, z: nd, p: nd):
    """The unfused PCG update, second half: p = z + beta p."""
    for i in z:
        p[i] = z[i] + beta * p[i]


class NumpyPCG:
    """The same PCG iteration, vectorised in numpy (per CSR entry, summed per node)."""

    def __init__(self, model):
        m = model
        self.off = m.csr_offset.to_numpy().astype(np.int64)
        self.nbr = m.csr_neighbour.to_numpy().astype(np.int64)
        spr = m.csr_spring.to_numpy().astype(np.int64)
        n = m.node_count
        self.row = np.repeat(np.arange(n), np.diff(self.off))
        self.d = m.spring_dir.to_numpy()[spr]
        self.ha = m.spring_ha.to_numpy()[spr]
        self.hb = m.spring_hb.to_numpy()[spr]
        self.P = m.precond.to_numpy()
        fixed = m.node_fixed.to_numpy()
        self.mask = np.ones((n, 3))
        for c in range(3):
            self.mask[(fixed >> c) & 1 == 1, c] = 0.0
        self.mask[fixed == 7] = 0.0
        self.starts = self.off[:-1]
        self.nonempty = np.diff(self.off) > 0
        # node_diag (contact, anchors) and damp are zero for the glued cube: no anchors, and
        # no node below the table top, where the contact penalty would act
        assert (m.x.to_numpy()[:, 2] >= 0.0).all() and not m.node_anchor_k_np.any()  # table z = 0

    def tangent(self, p):
        dp = p[self.row] - p[self.nbr]
        ye = self.ha[:, None] * dp + (self.hb * np.einsum("ij,ij->i", self.d, dp))[:, None] * self.d
        y = np.zeros_like(p)
        y[self.nonempty] = np.add.reduceat(ye, self.starts[self.nonempty], axis=0)
        return y * self.mask

    def start(self, r):
        z = np.einsum("nij,nj->ni", self.P, r)
        return z, z.copy(), np.zeros_like(r), float(np.sum(r * z))

    def iterate(self, u, r, p, rz):
        q = self.tangent(p)
        alpha = rz / float(np.sum(p * q))
        u += alpha * p
        r -= alpha * q
        z = np.einsum("nij,nj->ni", self.P, r)
        rz_new = float(np.sum(r * z))
        p *= rz_new / rz
        p += z
        return rz_new


def taichi_iteration(model, rz):
    """One PCG iteration with the production kernels; returns the new r.z."""
    m = model
    pq = K.tangent_apply(m.cg_p, m.cg_q, m.x, m.node_mass, m.node_fixed, m.node_anchor_k,
                         m.csr_offset, m.csr_neighbour, m.csr_spring, *m.coefs, m.partial,
                         *m.table_args(), 0.0)
    rz_new, _ = _cg_step(float(rz) / float(pq), m.cg_u, m.cg_p, m.cg_r, m.cg_q, m.precond, m.cg_z, m.partial)
    _cg_direction(rz_new / rz, m.cg_z, m.cg_p)
    return rz_new


def two_launch_iteration(m, rz):
    """One iteration of the host-loop PCG (``NewtonPCG.pcg`` with ``cg_check_every`` 0):
    ``tangent_apply`` then the fused ``cg_update``; returns the new r.z."""
    pq = K.tangent_apply(m.cg_p, m.cg_q, m.x, m.node_mass, m.node_fixed, m.node_anchor_k,
                         m.csr_offset, m.csr_neighbour, m.csr_spring, *m.coefs, m.partial,
                         *m.table_args(), 0.0)
    return K.cg_update(float(rz) / float(pq), rz, m.cg_u, m.cg_p, m.cg_r, m.cg_q, m.precond,
                       m.cg_z, m.partial)


def taichi_start(model, r0):
    m = model
    K.block_jacobi(m.x, m.node_mass, m.node_fixed, m.node_anchor_k, m.csr_offset, m.csr_spring,
                   m.spring_dir, m.spring_ha, m.spring_hb, m.precond, *m.table_args(), 0.0,
                   ti.Matrix.ndarray(3, 3, ti.f64, shape=1), 0)  # no volume term: a stand-in
    m.cg_r.from_numpy(r0)
    return K.cg_start(m.cg_r, m.precond, m.cg_z, m.cg_p, m.cg_u, m.partial)


def iteration_bytes(model) -> dict:
    """Compulsory traffic of one iteration [bytes]: each array touched read once, each
    written array written once (write-allocate not counted, as in STREAM)."""
    n, s = model.node_count, model.spring_count
    e = 2 * s
    v = 24  # one f64 3-vector
    w = 4 if model.precision == "f32" else 8  # the tangent storage's word
    tangent = (v * n + v * n  # p read, q written
               + v * n + 8 * n + 4 * n + 8 * n  # x, node_mass, node_fixed, node_anchor_k
               + 4 * (n + 1) + 4 * e)  # csr_offset, csr_neighbour
    if model.layout == "entry":
        tangent += K.ENTRY_WIDTH * w * e  # the per-entry tangent: sqrt(hb) d, ha of every entry
    else:
        tangent += 4 * e + 5 * w * s  # csr_spring; spring_dir, spring_ha, spring_hb
    step = 2 * v * n + v * n + 2 * v * n + v * n + 9 * w * n + v * n  # u rw, p, r rw, q, P, z w
    direction = v * n + 2 * v * n  # z, p rw
    return {"tangent": tangent, "cg_step": step, "cg_direction": direction,
            "total": tangent + step + direction}


# --- variant: per-CSR-entry f32 coefficients -----------------------------------------
@ti.kernel
def _tangent_f32(p: nd, q: nd, node_fixed: nd, csr_offset: nd, csr_neighbour: nd,
                 entry_coef: nd, partial: nd) -> ti.f64:
    """q = K p from per-CSR-entry coefficients (dx, dy, dz, ha, hb) in f32, summed in
    f64 (the glued cube: no contact, no anchors, no damping term)."""
    n = p.shape[0]
    nb = (n + BLOCK - 1) // BLOCK
    for blk in range(nb):
        acc = 0.0
        for i in range(blk * BLOCK, ti.min(n, blk * BLOCK + BLOCK)):
            y = ti.Vector([0.0, 0.0, 0.0])
            fx = node_fixed[i]
            if fx != 7:
                pi = p[i]
                for e in range(csr_offset[i], csr_offset[i + 1]):
                    dp = pi - p[csr_neighbour[e]]
                    d = ti.Vector([ti.cast(entry_coef[e, 0], ti.f64), ti.cast(entry_coef[e, 1], ti.f64),
                                   ti.cast(entry_coef[e, 2], ti.f64)])
                    y += ti.cast(entry_coef[e, 3], ti.f64) * dp + (ti.cast(entry_coef[e, 4], ti.f64) * d.dot(dp)) * d
                y = K._mask(y, fx)
                acc += pi.dot(y)
            q[i] = y
        partial[blk, 0] = acc
    return K._block_sum(partial, nb, 0)


@ti.kernel
def _cg_step_f32(alpha: ti.f64, u: nd, p: nd, r: nd, q: nd, precond32: nd, z: nd,
                 partial: nd) -> ti.f64:
    n = r.shape[0]
    nb = (n + BLOCK - 1) // BLOCK
    for blk in range(nb):
        acc = 0.0
        for i in range(blk * BLOCK, ti.min(n, blk * BLOCK + BLOCK)):
            u[i] += alpha * p[i]
            ri = r[i] - alpha * q[i]
            r[i] = ri
            zi = ti.Vector([0.0, 0.0, 0.0])
            for a in ti.static(range(3)):
                for b in ti.static(range(3)):
                    zi[a] += ti.cast(precond32[i, a, b], ti.f64) * ri[b]
            z[i] = zi
            acc += ri.dot(zi)
        partial[blk, 0] = acc
    return K._block_sum(partial, nb, 0)


class VariantF32:
    def __init__(self, model):
        m = model
        spr = m.csr_spring.to_numpy()
        coef = np.concatenate([m.spring_dir.to_numpy()[spr], m.spring_ha.to_numpy()[spr, None],
                               m.spring_hb.to_numpy()[spr, None]], axis=1).astype(np.float32)
        self.coef = ti.ndarray(ti.f32, shape=coef.shape)
        self.coef.from_numpy(coef)
        P = m.precond.to_numpy().astype(np.float32)
        self.P = ti.ndarray(ti.f32, shape=P.shape)
        self.P.from_numpy(P)
        self.model = m

    def bytes(self) -> int:
        m = self.model
        n, e = m.node_count, 2 * m.spring_count
        tangent = 48 * n + 4 * n + 4 * (n + 1) + 4 * e + 20 * e
        step = 48 * n + 24 * n + 48 * n + 24 * n + 36 * n + 24 * n
        return tangent + step + 72 * n

    def iteration(self, rz):
        m = self.model
        pq = _tangent_f32(m.cg_p, m.cg_q, m.node_fixed, m.csr_offset, m.csr_neighbour, self.coef,
                          m.partial)
        rz_new = _cg_step_f32(float(rz) / float(pq), m.cg_u, m.cg_p, m.cg_r, m.cg_q, self.P, m.cg_z, m.partial)
        _cg_direction(rz_new / rz, m.cg_z, m.cg_p)
        return rz_new


def device_seconds_per_iteration(m, r0, min_seconds: float, launches: int = 16) -> float:
    """Seconds per iteration of the PCG the solver runs (``kernels.cg_iterations_dev``:
    ``CG_UNROLL`` iterations per launch, alpha, beta and the stopping test on the device, the
    host looking at the scalars once per ``launches`` launches, as ``NewtonPCG`` does every
    ``cg_check_every`` = 16 iterations). Blocks of ``launches`` launches from a fresh start
    (the start not timed), iterations counted by the device (``CG_ITERS``: a small lattice
    that converges exactly within a block does nothing in its last launches)."""
    total_t, total_it = 0.0, 0
    scal = ti.ndarray(ti.f64, shape=8)
    while total_t < min_seconds or total_it < 4 * K.CG_UNROLL:
        rz = taichi_start(m, r0)
        init = np.zeros(8)
        init[K.CG_RZ] = rz  # target 0: runs every launch unless it converges exactly
        scal.from_numpy(init)
        ti.sync()
        t0 = time.perf_counter()
        for _ in range(launches):
            K.cg_iterations_dev(m.cg_p, m.cg_q, m.x, m.node_mass, m.node_fixed, m.node_anchor_k,
                                m.csr_offset, m.csr_neighbour, m.csr_spring, *m.coefs, m.cg_u,
                                m.cg_r, m.precond, m.cg_z, m.partial, scal, *m.table_args(), 0.0)
        done = scal.to_numpy()[K.CG_ITERS]
        total_t += time.perf_counter() - t0
        total_it += int(done)
    return total_t / total_it


def _timed(fn, rz, min_iters: int, min_seconds: float, restart=None):
    """Seconds per call of ``fn`` (iterations chained through rz). A small lattice can
    converge exactly within the timing (p = 0, then p.q = 0): ``restart`` starts the
    iteration again (its cost is counted; it is one start per ~n iterations)."""
    ti.sync()
    t0 = time.perf_counter()
    it = 0
    while it < min_iters or time.perf_counter() - t0 < min_seconds:
        try:
            rz = fn(rz)
        except ZeroDivisionError:
            if restart is None:
                raise
            rz = restart()
        it += 1
    ti.sync()
    return (time.perf_counter() - t0) / it, it


def measure(n: int, *, bandwidth_GBps: float, check_iters: int = 3, variant: bool = True,
            min_seconds: float = 1.0, numpy_iters: int = 3,
            probe: "BandwidthProbe | None" = None, compute: "ComputeProbe | None" = None) -> dict:
    model = build_model(n)
    nn, ns = model.node_count, model.spring_count
    r0 = np.random.default_rng(1).standard_normal((nn, 3)) * (model.node_fixed_np != 7)[:, None]
    # agreement: a few iterations from the same start, Taichi vs numpy
    rz = taichi_start(model, r0)
    ref = NumpyPCG(model)
    z, p, u, rz_np = ref.start(r0.copy())
    r = r0.copy()
    rel_rz = abs(rz - rz_np) / abs(rz_np)
    for _ in range(check_iters):
        rz = taichi_iteration(model, rz)
        rz_np = ref.iterate(u, r, p, rz_np)
    agree = max(float(np.max(np.abs(model.cg_u.to_numpy() - u)) / np.max(np.abs(u))),
                float(np.max(np.abs(model.cg_r.to_numpy() - r)) / np.max(np.abs(r))),
                float(np.max(np.abs(model.cg_p.to_numpy() - p)) / np.max(np.abs(p))), rel_rz)
    u_check = u.copy()
    # timing (continue the same iteration; it does not converge in this many steps)
    t_ti, it_ti = _timed(lambda v: taichi_iteration(model, v), rz, 5, min_seconds,
                         restart=lambda: taichi_start(model, r0))
    t_np, it_np = _timed(lambda v: ref.iterate(u, r, p, v), rz_np, numpy_iters, 0.0)
    nbytes = iteration_bytes(model)
    floor = nbytes["total"] / (bandwidth_GBps * 1e9)
    row = {"n": n, "nodes": nn, "springs": ns, "taichi_s_per_iter": t_ti, "taichi_iters": it_ti,
           "taichi_Msprings_per_s": ns / t_ti / 1e6, "numpy_s_per_iter": t_np,
           "numpy_Msprings_per_s": ns / t_np / 1e6, "speedup_vs_numpy": t_np / t_ti,
           "agreement_rel": agree, "bytes_per_iter": nbytes["total"],
           "bytes_per_spring": nbytes["total"] / ns, "floor_s_per_iter": floor,
           "bandwidth_fraction": floor / t_ti, "floor_Msprings_per_s": ns / floor / 1e6}
    # per-kernel split of the Taichi iteration

    m = model
    t_tan, _ = _timed(lambda v: (K.tangent_apply(m.cg_p, m.cg_q, m.x, m.node_mass, m.node_fixed,
                                                 m.node_anchor_k, m.csr_offset, m.csr_neighbour,
                                                 m.csr_spring, *m.coefs, m.partial,
                                                 *m.table_args(), 0.0), v)[1],
                      rz, 5, min_seconds / 2)
    row["tangent_share"] = t_tan / t_ti
    # the host-loop PCG: tangent_apply + the fused cg_update (2 launches)
    rz_f = taichi_start(model, r0)
    t_f, _ = _timed(lambda v: two_launch_iteration(model, v), rz_f, 5, min_seconds,
                    restart=lambda: taichi_start(model, r0))
    row["fused_Msprings_per_s"] = ns / t_f / 1e6
    row["tangent_GBps"] = nbytes["tangent"] / t_tan / 1e9
    # the same fused iteration with f32 storage (solver.tangent_precision = 'f32')
    m32 = build_model(n, precision="f32")
    rz_32 = taichi_start(m32, r0)
    for _ in range(check_iters):
        rz_32 = taichi_iteration(m32, rz_32)
    row["f32_agreement_rel"] = float(np.max(np.abs(m32.cg_u.to_numpy() - u_check))
                                     / np.max(np.abs(u_check)))
    t_32, _ = _timed(lambda v: two_launch_iteration(m32, v), taichi_start(m32, r0), 5,
                     min_seconds, restart=lambda: taichi_start(m32, r0))
    b32 = iteration_bytes(m32)["total"]
    row["f32_Msprings_per_s"] = ns / t_32 / 1e6
    row["f32_bytes_per_spring"] = b32 / ns
    row["f32_floor_Msprings_per_s"] = ns / (b32 / (bandwidth_GBps * 1e9)) / 1e6
    row["f32_bandwidth_fraction"] = b32 / (bandwidth_GBps * 1e9) / t_32
    row["fused_bandwidth_fraction"] = floor / t_f
    # the PCG the solver runs (device scalars, four iterations per launch), f64 and f32
    # storage, each with the tangent read per spring and per adjacency entry
    # (solver.tangent_layout), interleaved three times, best of each
    mods = {"f64": model, "f32": m32, "f64_entry": entry_layout(model),
            "f32_entry": entry_layout(m32)}
    best = dict.fromkeys(mods, math.inf)
    paired = {key: [] for key in mods}  # (seconds per iteration, B beside it) per round
    beside = {key: [] for key in mods}  # (compute speed beside it, steal share during it)
    b_now = probe.GBps() if probe is not None else None
    c_now = compute.Gsteps() if compute is not None else None
    for _ in range(3):
        for key, mm in mods.items():
            ticks = steal_ticks()
            t = device_seconds_per_iteration(mm, r0, min_seconds / 2)
            steal = _steal_share(ticks, steal_ticks())
            best[key] = min(best[key], t)
            if probe is not None:
                b_next = probe.GBps()
                # the higher of the bandwidths just before and just after: the lower fraction
                paired[key].append((t, max(b_now, b_next)))
                b_now = b_next
            if compute is not None:
                c_next = compute.Gsteps()
                beside[key].append((max(c_now, c_next), steal))
                c_now = c_next
    for key, tag in (("f64", "device"), ("f32", "device32"), ("f64_entry", "entry"),
                     ("f32_entry", "entry32")):
        nb = iteration_bytes(mods[key])["total"]
        row[f"{tag}_Msprings_per_s"] = ns / best[key] / 1e6
        row[f"{tag}_bandwidth_fraction"] = nb / (bandwidth_GBps * 1e9) / best[key]
        row[f"{tag}_bytes_per_spring"] = nb / ns
        if paired[key]:
            fr = [nb / (b * 1e9) / t for t, b in paired[key]]
            row[f"{tag}_paired_fraction"] = float(np.median(fr))
            row[f"{tag}_paired_fraction_best"] = max(fr)
            row[f"{tag}_paired_Msprings_per_s"] = float(np.median([ns / t / 1e6 for t, _ in paired[key]]))
            row[f"{tag}_paired_GBps"] = float(np.median([b for _, b in paired[key]]))
        if beside[key]:
            row[f"{tag}_paired_Gsteps"] = float(np.median([c for c, _ in beside[key]]))
            steals = [st for _, st in beside[key] if math.isfinite(st)]
            row[f"{tag}_paired_steal"] = max(steals) if steals else math.nan
    if variant:
        var = VariantF32(model)
        rz_v = taichi_start(model, r0)
        for _ in range(check_iters):
            rz_v = var.iteration(rz_v)
        # agreement of the f32 variant with the f64 numpy iteration after check_iters
        row["variant_agreement_rel"] = float(np.max(np.abs(model.cg_u.to_numpy() - u_check))
                                             / np.max(np.abs(u_check)))
        t_v, _ = _timed(var.iteration, rz_v, 5, min_seconds, restart=lambda: taichi_start(model, r0))
        row["variant_s_per_iter"] = t_v
        row["variant_Msprings_per_s"] = ns / t_v / 1e6
        row["variant_bytes_per_iter"] = var.bytes()
        row["variant_bandwidth_fraction"] = var.bytes() / (bandwidth_GBps * 1e9) / t_v
    return row


COLUMNS = ["n", "nodes", "springs", "taichi_Msprings_per_s", "fused_Msprings_per_s", "numpy_Msprings_per_s",
           "speedup_vs_numpy", "agreement_rel", "bytes_per_spring", "floor_Msprings_per_s",
           "bandwidth_fraction", "tangent_share", "tangent_GBps", "variant_Msprings_per_s",
           "variant_bandwidth_fraction", "variant_agreement_rel", "taichi_s_per_iter",
           "numpy_s_per_iter", "floor_s_per_iter", "bytes_per_iter", "variant_bytes_per_iter",
           "fused_bandwidth_fraction", "f32_Msprings_per_s", "f32_bytes_per_spring",
           "f32_floor_Msprings_per_s", "f32_bandwidth_fraction", "f32_agreement_rel",
           "device_Msprings_per_s", "device_bandwidth_fraction", "device32_Msprings_per_s",
           "device32_bandwidth_fraction", "entry_Msprings_per_s", "entry_bandwidth_fraction",
           "entry_bytes_per_spring", "entry32_Msprings_per_s", "entry32_bandwidth_fraction",
           "entry32_bytes_per_spring"] + [
               f"{tag}_paired_{what}" for tag in ("device", "device32", "entry", "entry32")
               for what in ("fraction", "fraction_best", "Msprings_per_s", "GBps", "Gsteps",
                            "steal")]


def run(*, sizes=(16, 32, 64), out: Path | None = None, quick: bool = False,
        variant: bool = True) -> dict:
    probe = BandwidthProbe(1 << (22 if quick else 25))
    bw = stream_triad(probe, repeats=3 if quick else 5)
    print(f"STREAM-like: numpy add {bw['numpy_GBps']:.1f} GB/s (1 thread), "
          f"{bw['threads_GBps']:.1f} GB/s ({bw['threads']} threads), "
          f"Taichi triad {bw['taichi_GBps']:.1f} GB/s (max error {bw['taichi_check']:.1e}); "
          f"bandwidth B = {bw['best_GBps']:.1f} GB/s")
    compute = ComputeProbe(1 << (14 if quick else 17))
    print(f"cores: {compute.Gsteps():.2f} G dependent multiply-add steps/s on {compute.threads} "
          f"threads (ComputeProbe)")
    rows = []
    for n in sizes:
        row = measure(n, bandwidth_GBps=bw["best_GBps"], variant=variant,
                      min_seconds=0.3 if quick else 2.0, numpy_iters=1 if quick else 3,
                      probe=probe, compute=compute)
        rows.append(row)
    print()
    print("inner PCG iteration (tangent_apply + cg_step + cg_direction), f64, "
          f"{ti.cfg.cpu_max_num_threads if hasattr(ti.cfg, 'cpu_max_num_threads') else '?'} threads")
    hdr = (f"{'n':>4} {'springs':>9} {'Taichi M/s':>10} {'numpy M/s':>9} {'ratio':>6} "
           f"{'agree':>8} {'B/spring':>8} {'floor M/s':>9} {'of floor':>8} {'tangent':>7} "
           f"{'f32var M/s':>10} {'var agree':>9} {'fused M/s':>9}")
    print(hdr)
    for r in rows:
        print(f"{r['n']:>4} {r['springs']:>9} {r['taichi_Msprings_per_s']:>10.1f} "
              f"{r['numpy_Msprings_per_s']:>9.2f} {r['speedup_vs_numpy']:>6.1f} "
              f"{r['agreement_rel']:>8.1e} {r['bytes_per_spring']:>8.1f} "
              f"{r['floor_Msprings_per_s']:>9.1f} {r['bandwidth_fraction']:>8.2f} "
              f"{r['tangent_share']:>7.2f} {r.get('variant_Msprings_per_s', float('nan')):>10.1f} "
              f"{r.get('variant_agreement_rel', float('nan')):>9.1e} "
              f"{r.get('fused_Msprings_per_s', float('nan')):>9.1f}")
    print("(ratio = Taichi / numpy; of floor = (bytes / B) / measured time; tangent = "
          "tangent_apply's share of the iteration)")
    print()
    print("the two-launch iteration (tangent_apply + cg_update, a host round trip each), f64 "
          "and f32 storage (solver.tangent_precision)")
    print(f"{'n':>4} {'f64 M/s':>8} {'of floor':>8} {'f32 M/s':>8} {'B/spring':>8} "
          f"{'floor M/s':>9} {'of floor':>8} {'f32/f64':>7} {'f32 agree':>9}")
    for r in rows:
        print(f"{r['n']:>4} {r['fused_Msprings_per_s']:>8.1f} {r['fused_bandwidth_fraction']:>8.2f} "
              f"{r['f32_Msprings_per_s']:>8.1f} {r['f32_bytes_per_spring']:>8.1f} "
              f"{r['f32_floor_Msprings_per_s']:>9.1f} {r['f32_bandwidth_fraction']:>8.2f} "
              f"{r['f32_Msprings_per_s'] / r['fused_Msprings_per_s']:>7.2f} "
              f"{r['f32_agreement_rel']:>9.1e}")
    print()
    print("the PCG the solver runs (kernels.cg_iterations_dev: scalars on the device, "
          f"{K.CG_UNROLL} iterations per launch), best of 3 interleaved")
    print("(per spring: the tangent read through the spring index; per entry: "
          "solver.tangent_layout = 'entry'; of floor: each layout's own bytes)")
    print(f"{'n':>4} {'layout':>9} {'f64 M/s':>8} {'of floor':>8} {'B/spring':>8} "
          f"{'f32 M/s':>8} {'of floor':>8} {'B/spring':>8} {'f32/f64':>7}")
    for r in rows:
        for name, a, b in (("spring", "device", "device32"), ("entry", "entry", "entry32")):
            print(f"{r['n']:>4} {name:>9} {r[a + '_Msprings_per_s']:>8.1f} "
                  f"{r[a + '_bandwidth_fraction']:>8.2f} {r[a + '_bytes_per_spring']:>8.1f} "
                  f"{r[b + '_Msprings_per_s']:>8.1f} {r[b + '_bandwidth_fraction']:>8.2f} "
                  f"{r[b + '_bytes_per_spring']:>8.1f} "
                  f"{r[b + '_Msprings_per_s'] / r[a + '_Msprings_per_s']:>7.2f}")
    print()
    print("the same PCG, each of its 3 timings paired with the bandwidth measured just before and "
          "just after it (the higher of the two), medians over the 3 rounds")
    print("(of floor = (bytes / B beside it) / its time: both in one machine state)")
    print("(cores G/s: ComputeProbe just before and after, the higher, median; steal: the largest "
          "share of the machine's CPU time a hypervisor gave others during a timing)")
    print(f"{'n':>4} {'setting':>10} {'M/s':>8} {'B GB/s':>7} {'of floor':>8} {'best':>6} "
          f"{'cores G/s':>9} {'steal':>6}")
    for r in rows:
        for name, tag in (("f64 spring", "device"), ("f32 spring", "device32"),
                          ("f64 entry", "entry"), ("f32 entry", "entry32")):
            if f"{tag}_paired_fraction" in r:
                print(f"{r['n']:>4} {name:>10} {r[tag + '_paired_Msprings_per_s']:>8.1f} "
                      f"{r[tag + '_paired_GBps']:>7.1f} {r[tag + '_paired_fraction']:>8.2f} "
                      f"{r[tag + '_paired_fraction_best']:>6.2f} "
                      f"{r.get(tag + '_paired_Gsteps', math.nan):>9.2f} "
                      f"{100 * r.get(tag + '_paired_steal', math.nan):>5.1f}%")
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        name = "spring_quick.csv" if quick else "spring.csv"
        with open(out / name, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(COLUMNS + ["bandwidth_GBps", "numpy_triad_GBps", "taichi_triad_GBps",
                                  "numpy_threads_GBps"])
            for r in rows:
                w.writerow([r.get(c, "") for c in COLUMNS]
                           + [bw["best_GBps"], bw["numpy_GBps"], bw["taichi_GBps"],
                              bw["threads_GBps"]])
        print(f"wrote {out / name}")
    return {"bandwidth": bw, "rows": rows}


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m tacrack.bench spring", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=None,
                    help="cubes per side (default 16 32 64; --quick: 8 16)")
    ap.add_argument("--quick", action="store_true", help="small sizes, short timings")
    ap.add_argument("--no-variant", action="store_true", help="skip the f32 per-entry variant")
    ap.add_argument("--out", type=Path, default=Path("docs/bench"))
    args = ap.parse_args(argv)
    sizes = args.sizes or ((8, 16) if args.quick else (16, 32, 64))
    return run(sizes=sizes, out=args.out, quick=args.quick, variant=not args.no_variant)
