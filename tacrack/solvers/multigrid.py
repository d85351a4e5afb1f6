"""Aggregation multigrid preconditioner for the Newton-PCG (``solver.preconditioner =
'multigrid'``; docs/benchmarks.md, 'Multigrid').

One symmetric V-cycle per PCG iteration, B ~ A^-1 for A = K_psd + c M + node terms, where
K_psd is the spring tangent with every spring's transverse stiffness clamped at 0 (the
block-Jacobi preconditioner's PSD part, ``kernels.block_jacobi``), masked like the tangent
(held components: zero rows and columns).

Hierarchy (topology fixed per lattice, values rebuilt by ``setup``):
- level 0: the lattice's nodes (3 dofs), the operator applied matrix-free from the springs
  (``_psd_row``: the current geometry, so the finest level is never stale);
- level l >= 1: aggregates of 2 x 2 x 2 level l-1 nodes on the integer grid (3 x 3 x 3 fine
  nodes for level 1, ``FIRST``; ``Lattice.node_grid`` divided), 6 dofs each (3 translations,
  3 rotations about the aggregate's centre scaled by its size): the unsmoothed tentative
  prolongator P whose columns are the rigid motions of an aggregate restricted to it, rows of
  held components zero. Coarse operators are Galerkin, A_{l+1} = P^T A_l P: level 1 from
  the springs' 3x3 blocks (a Taichi kernel; a spring is a sum of two-node PSD terms, so every
  level is a sum of PSD terms touching at most two of its nodes), deeper levels in numpy from
  the block-CSR of the one above;
- the coarsest (at most ``COARSEST`` nodes) is solved with a dense pseudo-inverse (eigh:
  rigid modes of a piece without support have no stiffness; they are left out).

Smoother: Chebyshev of degree ``degree`` in D^-1 A (D the 3x3 / 6x6 diagonal blocks,
pseudo-inverted), on the interval [2 / ratio, 2]. 2 is a bound of lambda_max(D^-1 A) that
needs no estimate: for a sum of PSD terms T each touching at most two nodes I, J,
v^T T v <= 2 (v_I^T T_II v_I + v_J^T T_JJ v_J), so v^T A v <= 2 v^T D v. On (0, 2] the
Chebyshev residual polynomial stays within (-1, 1), so the smoother is convergent in the
A-norm; pre- and post-smoothing apply the same polynomial (its error propagator is
A-self-adjoint), and with a symmetric positive semi-definite coarse solve the V-cycle is
symmetric positive definite on the free dofs (B = S_bar + (I - S A) P B_c P^T (I - A S),
S_bar = 2 S - S A S > 0): PCG stays valid. That holds for any coarse operator, so the
coarse levels may lag the geometry: ``Multigrid.prepare`` keeps the hierarchy across Newton
steps and solves (through drying, breaks, freezes) until a solve's iterations show it stale
(more than ``GROWTH`` times the rate just after the rebuild) or ``MAX_AGE`` solves; masks
that changed since are applied by the fine prolongation (so held dofs stay held).

The additive cycle (``solver.multigrid_cycle = 'additive'``, ``Multigrid(additive=1)``):
z = c D^-1 r + F P0 B1 P0^T F r, with F the current masks, P0 the rigid motions of the first
aggregates (from each node's arm to its aggregate's centre, ``arm0``: 3 numbers a node
instead of P0's 18) and B1 the V-cycle above on the coarse levels. Symmetric positive
definite for the same reasons (a sum of two SPD terms); the V-cycle's two fine residuals,
each a pass over every spring, are gone, so an iteration costs one tangent product and a few
vector passes, about a block-Jacobi iteration, for about twice the V-cycle's iteration count
(docs/benchmarks.md section 7). Its first aggregates are ``FIRST_ADDITIVE`` (5^3): level 1's
block-CSR passes are then the cycle's largest cost after the tangent product, and larger
aggregates make them smaller. The CG update, the fine smoother and each node's share of the
restriction are one pass over the nodes (the shares stored in the aggregates' member order,
then summed per aggregate contiguously); the prolongation with r.z (summed per aggregate, in a
fixed order) is a pass over the aggregates' members.

One launch per PCG iteration (``cycle_kernel``): the tangent product, the CG update, the whole
V-cycle and the direction update are top-level loops of one kernel, unrolled at compile time
over the levels (all coarse levels packed in one numbering), every one guarded by the device
scalars, so a stopped solve's further launches do nothing and no launch returns a value: a
V-cycle makes no host round trip.
"""


import math
import time

import numpy as np
import taichi as ti

from tacrack.solvers import blas
from tacrack.solvers import kernels as K
from tacrack.solvers import graphs

nd = ti.types.ndarray()
_STATE = K.CG_STATE

COARSEST = 32
"""a level with at most this many nodes is solved densely"""
DEGREE = 1
"""Chebyshev smoothing steps before and after each coarse correction (coarse levels; 1: one
damped block-Jacobi sweep)"""
DEGREE_FINE = 1
"""the same on the finest level"""
GROWTH = 1.25
"""rebuild the hierarchy when a solve's iterations per ln(1/eta) exceed this factor times
the first one's after the last rebuild (``Multigrid.prepare``)"""
FIRST = 3
"""the first coarsening's aggregates: FIRST^3 fine nodes (2 x 2 x 2 after it); 3 gives level 1
3x fewer aggregates than 2 (its block-CSR passes cost about as much as a fine one) for about
as many CG iterations (docs/benchmarks.md, section 7)"""
FIRST_ADDITIVE = 5
"""the first aggregates of the additive cycle (``solver.multigrid_cycle = 'additive'``): with
no fine pass inside the cycle, level 1's block-CSR passes are its largest cost, and 5^3
aggregates make them small for about as many CG iterations as 3^3 or 4^3
(docs/benchmarks.md section 7)"""
MAX_AGE = 0
"""rebuild at least every this many PCG solves (0: only by the growth rule)"""
RATIO = 8.0
"""the smoother's interval is [LAMBDA_MAX / RATIO, LAMBDA_MAX]"""
LAMBDA_MAX = 2.0
"""bound of lambda_max(D^-1 A) on every level (see the module docstring)"""


# --- kernels ----------------------------------------------------------------------------
@ti.func
def _psd_row(i, p: ti.template(), x: ti.template(), node_mass: ti.template(),
             node_fixed: ti.template(), anchor_k: ti.template(), csr_offset: ti.template(),
             csr_neighbour: ti.template(), csr_spring: ti.template(), spring_dir: ti.template(),
             spring_ha: ti.template(), spring_hb: ti.template(), table_z, table_x_max,
             contact_k, damp):
    """Row i of (K_psd + damp M) p: ``kernels._row`` with ha clamped at 0 (the block-Jacobi
    blocks' operator)."""
    return K._row(i, p, False, 0, True, x, node_mass, node_fixed, anchor_k, csr_offset,
                  csr_neighbour, csr_spring, spring_dir, spring_ha, spring_hb, table_z,
                  table_x_max, contact_k, damp)


@ti.func
def _psd_row_w(i, w: ti.template(), k: ti.template(), x: ti.template(),
               node_mass: ti.template(), node_fixed: ti.template(), anchor_k: ti.template(),
               csr_offset: ti.template(), csr_neighbour: ti.template(),
               csr_spring: ti.template(), spring_dir: ti.template(), spring_ha: ti.template(),
               spring_hb: ti.template(), table_z, table_x_max, contact_k, damp):
    """``_psd_row`` of the vector w[k, :] (the fine level's packed scratch)."""
    return K._row(i, w, True, k, True, x, node_mass, node_fixed, anchor_k, csr_offset,
                  csr_neighbour, csr_spring, spring_dir, spring_ha, spring_hb, table_z,
                  table_x_max, contact_k, damp)


@ti.func
def _cheb_step(g, k: ti.template(), a: ti.template(), b: ti.template(), ro: ti.template(),
               col: ti.template(), sym: ti.template(), val: ti.template(), cw: ti.template(),
               dinv: ti.template()):
    """Chebyshev step k on coarse row g: r -= A d_k; d_{k+1} = a d_k + b D^-1 r (the two
    direction slots alternate); returns d_{k+1}."""
    rg = cw[_R, g] - _bsr_row(g, ro, col, sym, val, cw, _D + k % 2)
    cw[_R, g] = rg
    d = a * cw[_D + k % 2, g] + b * (dinv[g] @ rg)
    cw[_D + (k + 1) % 2, g] = d
    return d


@ti.func
def _bsr_row(g, ro: ti.template(), col: ti.template(), sym: ti.template(),
             val: ti.template(), cw: ti.template(), k: ti.template()):
    """Row g of a coarse operator (block-CSR, global indices) times cw[k, :]. Only the blocks
    on and above the diagonal are stored (half the memory traffic): block e is val[sym[e] - 1]
    if sym[e] > 0, else the transpose of val[-sym[e] - 1]."""
    y = ti.Vector.zero(ti.f64, 6)
    for e in range(ro[g], ro[g + 1]):
        t = sym[e]
        if t > 0:
            y += val[t - 1] @ cw[k, col[e]]
        else:
            y += val[-t - 1].transpose() @ cw[k, col[e]]
    return y


@ti.func
def _restricted(a, y, smooth: ti.template(), c0, dinv: ti.template(), cw: ti.template()):
    """Coarse node a's right-hand side y (the restricted residual) and, on a level that is
    smoothed (``smooth``: not the dense one), the first Chebyshev step from x = 0."""
    cw[_B, a] = y
    if ti.static(smooth):
        d = c0 * (dinv[a] @ y)
        cw[_X, a] = d
        cw[_D, a] = d
        cw[_R, a] = y


@ti.func
def _cg_update(i, u: ti.template(), p: ti.template(), r: ti.template(), q: ti.template(),
               scal: ti.template()):
    """Node i of the CG update u += alpha p, r -= alpha q (alpha from the device scalars)."""
    alpha = scal[K.CG_RZ] / scal[K.CG_PQ]
    u[i] += alpha * p[i]
    r[i] -= alpha * q[i]


# the coarse levels' packed scratch cw[k, g] (g: a node of any coarse level, levels one after
# the other): right-hand side, iterate, two Chebyshev directions, running residual
_B, _X, _D, _R = 0, 1, 2, 4
# the fine level's packed scratch fw[k, i]: two Chebyshev directions, running residual
_FR = 2


def chebyshev(degree: int, ratio: float):
    """Chebyshev steps (c0 of the first, (c1, c2) of the later ones) on
    [LAMBDA_MAX / ratio, LAMBDA_MAX]."""
    b = LAMBDA_MAX
    a = b / ratio
    theta, delta = 0.5 * (b + a), 0.5 * (b - a)
    sigma = theta / delta
    rho = 1.0 / sigma
    steps = []
    for _ in range(degree - 1):
        rho_new = 1.0 / (2.0 * sigma - rho)
        steps.append((rho_new * rho, 2.0 * rho_new / delta))
        rho = rho_new
    return 1.0 / theta, steps


_KERNELS = {}


def cycle_kernel(levels: int, degree_fine: int, degree: int, ratio: float, *,
                 iterate: bool, post: bool = True, additive: int = 0,
                 external_tangent: bool = False):
    """The V-cycle (``iterate`` False: z = B r) or one whole PCG iteration with it (True: the
    tangent product q = A p, u += alpha p, r -= alpha q, z = B r, r.z, the stopping test and
    p = z + beta p) in ONE kernel, for a hierarchy of ``levels`` coarse levels (the last one
    dense). Every step of the cycle is a top-level loop (a parallel task of its own, run in
    order), unrolled at compile time over the levels and smoothing steps; the level bounds are
    read from ``meta``. Fused per level: the Chebyshev steps (A d, the residual update and the
    next direction in one pass), the residual with the restriction (computed per aggregate
    from its members' rows), the first smoothing step of the level below with the restriction
    (it needs only its own row), the post-smoothing's first step with the residual.
    ``post`` False drops the post-smoothing (an unsymmetric cycle: the tests' negative
    control only). ``additive`` 1: the finest level additive (the module docstring; no fine
    residual, pre- or post-smoothing passes); 2: every level additive (each level's x = c D^-1 b
    plus the prolongated correction from below, no block-CSR pass; the benchmark's variant
    only, docs/benchmarks.md section 7). ``external_tangent`` (with ``iterate``): the tangent
    product q = A p and its curvature test are left to a launch just before (the volume
    term's, ``volume.tangent_apply_dev``); the rest of the iteration is the same."""
    coarse_add = int(additive) >= 2 and levels > 0
    additive = int(additive) >= 1 and levels > 0
    if coarse_add:
        degree = 1
    key = (levels, degree_fine, degree, float(ratio), iterate, post, additive, coarse_add,
           bool(external_tangent))
    if key in _KERNELS:
        return _KERNELS[key]
    c0f, stf = chebyshev(degree_fine, ratio)
    c0c, stc = chebyshev(degree, ratio)
    nbsr = max(levels - 1, 0)  # block-CSR levels; the last coarse level is dense
    BLOCK = K.BLOCK
    rev = tuple(reversed(range(nbsr)))

    @ti.kernel
    def mg_cycle(p: nd, q: nd, u: nd, r: nd, z: nd, precond: nd, partial: nd, scal: nd,
                 x: nd, node_mass: nd, node_fixed: nd, anchor_k: nd, csr_offset: nd,
                 csr_neighbour: nd, csr_spring: nd, spring_dir: nd, spring_ha: nd,
                 spring_hb: nd, fw: nd, prol0: nd, arm0: nd, pos0: nd, w0: nd, parent0: nd,
                 meta: nd,
                 parent: nd, coff: nd, children: nd, ro: nd, col: nd, sym: nd, val: nd,
                 dinv: nd, prol: nd, ainv: nd, cw: nd, table_z: ti.f64, table_x_max: ti.f64,
                 contact_k: ti.f64, damp: ti.f64):
        n = x.shape[0]
        nb = (n + BLOCK - 1) // BLOCK
        if ti.static(iterate and not external_tangent):  # q = A p, p.q, the curvature test
            K._tangent_pass_dev(p, q, x, node_mass, node_fixed, anchor_k, csr_offset,
                                csr_neighbour, csr_spring, spring_dir, spring_ha, spring_hb,
                                partial, scal, table_z, table_x_max, contact_k, damp)
        if ti.static(additive):
            # the CG update and the fine smoother z = c D^-1 r (a node pass) with each node's
            # share of the restriction P0^T F r (its masked residual and torque about its
            # aggregate's centre, F the current masks), stored at the node's place among its
            # aggregate's members (pos0); then per aggregate the sum of its members' shares,
            # read contiguously, and the first smoothing step of level 1. (Gathered per member
            # from r, the masks and the arms, this sum was the iteration's slowest pass once
            # the tangent product had pushed them out of the cache.)
            for i in r:
                if scal[_STATE] == 0.0:
                    if ti.static(iterate):
                        _cg_update(i, u, p, r, q, scal)
                    ri = r[i]
                    z[i] = c0f * K._precond(precond, i, ri)
                    rm = K._mask(ri, node_fixed[i])
                    tq = arm0[i].cross(rm)
                    w0[pos0[i]] = ti.Vector([rm[0], rm[1], rm[2], tq[0], tq[1], tq[2]])
            for a in range(meta[0], meta[1]):
                if scal[_STATE] == 0.0:
                    y = ti.Vector.zero(ti.f64, 6)
                    for t in range(coff[a], coff[a + 1]):
                        y += w0[t]
                    _restricted(a, y, levels > 1, c0c, dinv, cw)
        if ti.static(not additive):
            # fine level, pre-smoothing: the first Chebyshev step (with the CG update)
            for i in r:
                if scal[_STATE] == 0.0:
                    if ti.static(iterate):
                        _cg_update(i, u, p, r, q, scal)
                    ri = r[i]
                    fw[_FR, i] = ri
                    di = c0f * K._precond(precond, i, ri)
                    fw[0, i] = di
                    z[i] = di
        for k in ti.static(range(degree_fine - 1 if not additive else 0)):
            for i in r:
                if scal[_STATE] == 0.0:
                    ri = fw[_FR, i] - _psd_row_w(i, fw, k % 2, x, node_mass, node_fixed,
                                                 anchor_k, csr_offset, csr_neighbour,
                                                 csr_spring, spring_dir, spring_ha, spring_hb,
                                                 table_z, table_x_max, contact_k, damp)
                    fw[_FR, i] = ri
                    di = stf[k][0] * fw[k % 2, i] + stf[k][1] * K._precond(precond, i, ri)
                    fw[(k + 1) % 2, i] = di
                    z[i] += di
        if ti.static(levels > 0):
            if ti.static(not additive):
                # restriction of the fine residual r - A z (computed per aggregate member)
                # and the first smoothing step of level 1
                for a in range(meta[0], meta[1]):
                    if scal[_STATE] == 0.0:
                        y = ti.Vector.zero(ti.f64, 6)
                        for t in range(coff[a], coff[a + 1]):
                            i = children[t]
                            res = r[i] - _psd_row(i, z, x, node_mass, node_fixed, anchor_k,
                                                  csr_offset, csr_neighbour, csr_spring,
                                                  spring_dir, spring_ha, spring_hb, table_z,
                                                  table_x_max, contact_k, damp)
                            y += prol0[i].transpose() @ res
                        _restricted(a, y, levels > 1, c0c, dinv, cw)
            # down the block-CSR levels
            for lv in ti.static(range(nbsr)):
                for k in ti.static(range(degree - 1)):
                    for g in range(meta[lv], meta[lv + 1]):
                        if scal[_STATE] == 0.0:
                            cw[_X, g] += _cheb_step(g, k, stc[k][0], stc[k][1], ro, col, sym,
                                                    val, cw, dinv)
                for a in range(meta[lv + 1], meta[lv + 2]):
                    if scal[_STATE] == 0.0:
                        y = ti.Vector.zero(ti.f64, 6)
                        for t in range(coff[a], coff[a + 1]):
                            c = children[t]
                            if ti.static(coarse_add):
                                y += prol[c].transpose() @ cw[_B, c]
                            else:
                                res = cw[_B, c] - _bsr_row(c, ro, col, sym, val, cw, _X)
                                y += prol[c].transpose() @ res
                        _restricted(a, y, lv + 1 < nbsr, c0c, dinv, cw)
            # the coarsest level: x = A^+ b
            for g in range(meta[levels - 1], meta[levels]):
                if scal[_STATE] == 0.0:
                    s = meta[levels - 1]
                    y = ti.Vector.zero(ti.f64, 6)
                    for h in range(s, meta[levels]):
                        y += ainv[g - s, h - s] @ cw[_B, h]
                    cw[_X, g] = y
            # up the block-CSR levels: prolongation, then post-smoothing
            for lv in ti.static(rev):
                for g in range(meta[lv], meta[lv + 1]):
                    if scal[_STATE] == 0.0:
                        cw[_X, g] += prol[g] @ cw[_X, parent[g]]
                if ti.static(post and not coarse_add):
                    for g in range(meta[lv], meta[lv + 1]):
                        if scal[_STATE] == 0.0:
                            rg = cw[_B, g] - _bsr_row(g, ro, col, sym, val, cw, _X)
                            cw[_R, g] = rg
                            cw[_D, g] = c0c * (dinv[g] @ rg)
                    for k in ti.static(range(degree - 1)):
                        for g in range(meta[lv], meta[lv + 1]):
                            if scal[_STATE] == 0.0:
                                d = _cheb_step(g, k, stc[k][0], stc[k][1], ro, col, sym, val,
                                               cw, dinv)
                                if ti.static(k == 0):
                                    cw[_X, g] += cw[_D, g]
                                cw[_X, g] += d
                    if ti.static(degree == 1):
                        for g in range(meta[lv], meta[lv + 1]):
                            if scal[_STATE] == 0.0:
                                cw[_X, g] += cw[_D, g]
            if ti.static(additive):
                # the fine level: z += P0 x over the aggregates' members (the current masks),
                # with r.z summed per aggregate (in a fixed order)
                for a in range(meta[0], meta[1]):
                    if scal[_STATE] == 0.0:
                        c = cw[_X, a]
                        ct = ti.Vector([c[0], c[1], c[2]])
                        cr = ti.Vector([c[3], c[4], c[5]])
                        acc = 0.0
                        for t in range(coff[a], coff[a + 1]):
                            i = children[t]
                            zi = z[i] + K._mask(ct + cr.cross(arm0[i]), node_fixed[i])
                            z[i] = zi
                            if ti.static(iterate):
                                acc += r[i].dot(zi)
                        if ti.static(iterate):
                            partial[a, 0] = acc
            else:
                # the fine level: prolongation (masked: the hierarchy may predate the masks)
                for i in z:
                    if scal[_STATE] == 0.0:
                        z[i] += K._mask(prol0[i] @ cw[_X, parent0[i]], node_fixed[i])
            if ti.static(post and not additive):
                for i in r:
                    if scal[_STATE] == 0.0:
                        ri = r[i] - _psd_row(i, z, x, node_mass, node_fixed, anchor_k,
                                             csr_offset, csr_neighbour, csr_spring, spring_dir,
                                             spring_ha, spring_hb, table_z, table_x_max,
                                             contact_k, damp)
                        fw[_FR, i] = ri
                        fw[0, i] = c0f * K._precond(precond, i, ri)
                for k in ti.static(range(degree_fine - 1)):
                    for i in r:
                        if scal[_STATE] == 0.0:
                            ri = fw[_FR, i] - _psd_row_w(i, fw, k % 2, x, node_mass, node_fixed,
                                                         anchor_k, csr_offset, csr_neighbour,
                                                         csr_spring, spring_dir, spring_ha,
                                                         spring_hb, table_z, table_x_max,
                                                         contact_k, damp)
                            fw[_FR, i] = ri
                            di = (stf[k][0] * fw[k % 2, i]
                                  + stf[k][1] * K._precond(precond, i, ri))
                            fw[(k + 1) % 2, i] = di
                            if ti.static(k == 0):
                                z[i] += fw[0, i]
                            z[i] += di
                if ti.static(degree_fine == 1):
                    for i in z:
                        if scal[_STATE] == 0.0:
                            z[i] += fw[0, i]
        if ti.static(iterate):  # r.z (deterministic blocks), the stopping test, p = z + beta p
            nsum = nb
            if ti.static(additive):  # summed per aggregate above
                nsum = meta[1] - meta[0]
            else:
                for blk in range(nb):
                    if scal[_STATE] == 0.0:
                        acc = 0.0
                        for i in range(blk * BLOCK, ti.min(n, blk * BLOCK + BLOCK)):
                            acc += r[i].dot(z[i])
                        partial[blk, 0] = acc
            if scal[_STATE] == 0.0:
                rz = K._block_sum(partial, nsum, 0)
                partial[nb, 1] = rz / scal[K.CG_RZ]
                scal[K.CG_RZ] = rz
                scal[K.CG_ITERS] += 1.0
                if rz <= scal[K.CG_TARGET]:
                    scal[_STATE] = 1.0
                    partial[nb, 1] = 0.0
            for i in z:
                if scal[_STATE] == 0.0:
                    p[i] = z[i] + partial[nb, 1] * p[i]

    _KERNELS[key] = mg_cycle
    return mg_cycle


@ti.func
def _free(fixed):
    """1 for each component of a node that is not held, 0 for each held one."""
    return K._mask(ti.Vector([1.0, 1.0, 1.0]), fixed)


@ti.func
def _cross_matrix(v):
    """[v]x, with [v]x w = v x w."""
    return ti.Matrix([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@ti.kernel
def first_prolongation(offset: nd, member: nd, x: nd, node_fixed: nd, size: ti.f64,
                       centre: nd, arm0: nd, prol0: nd):
    """Level 1's aggregates: each one's centre (the mean of its members' positions, summed in
    member order), each node's arm to it over the aggregate's side (``arm0``) and its rows of
    the tentative prolongator P = F [I | -[arm]x] (``prol0``, F the node's free components:
    held rows zero)."""
    for a in centre:
        c = ti.Vector([0.0, 0.0, 0.0])
        for t in range(offset[a], offset[a + 1]):
            c += x[member[t]]
        c /= ti.max(offset[a + 1] - offset[a], 1)
        centre[a] = c
        for t in range(offset[a], offset[a + 1]):
            i = member[t]
            arm = (x[i] - c) / size
            arm0[i] = arm
            f = _free(node_fixed[i])
            cr = _cross_matrix(arm)
            pm = ti.Matrix.zero(ti.f64, 3, 6)
            for r in ti.static(range(3)):
                pm[r, r] = f[r]
                for k in ti.static(range(3)):
                    pm[r, 3 + k] = -f[r] * cr[r, k]
            prol0[i] = pm


@ti.kernel
def assemble_springs(offset: nd, code: nd, spring_nodes: nd, arm0: nd, node_fixed: nd,
                     spring_dir: nd, spring_ha: nd, spring_hb: nd, val: nd):
    """Level 1's blocks from the springs, gathered per block (a fixed order: deterministic).
    With P_n = F_n [I | -A_n] a node's prolongator rows (A_n = [arm_n]x, F_n its free
    components) and K_s a spring's PSD tangent block (ha clamped at 0, as
    ``kernels.block_jacobi``), a spring s = (i, j) puts sum over its two ends' pairs of
    sign P_a^T K_s P_b into its aggregates' blocks. A term code c >= 0 is one pair of a
    spring whose ends lie in two aggregates, c = 4 s + role (0: a = b = i, +; 1: a = b = j,
    +; 2: a = i, b = j, -; 3: a = j, b = i, -), each
        P_a^T K P_b = [[M, -M A_b], [A_a M, -A_a M A_b]],  M = F_a K F_b;
    c < 0 is a spring s = -c - 1 inside one aggregate, its four pairs (all in the diagonal
    block) summed as one, (P_i - P_j)^T K (P_i - P_j) with P_i - P_j = [G | -H],
    G = F_i - F_j, H = F_i A_i - F_j A_j:
        [[G K G, -G K H], [-(G K H)^T, H^T K H]]."""
    for e in val:
        acc = ti.Matrix.zero(ti.f64, 6, 6)
        for t in range(offset[e], offset[e + 1]):
            c = code[t]
            s = c // 4 if c >= 0 else -c - 1
            i, j = spring_nodes[s, 0], spring_nodes[s, 1]
            d = ti.cast(spring_dir[s], ti.f64)
            ha0, hb0 = ti.cast(spring_ha[s], ti.f64), ti.cast(spring_hb[s], ti.f64)
            ha = ti.max(ha0, 0.0)
            hb = ha0 + hb0 - ha
            ks = ha * ti.Matrix.identity(ti.f64, 3) + hb * d.outer_product(d)
            if c < 0:
                fi, fj = _free(node_fixed[i]), _free(node_fixed[j])
                g = fi - fj
                ai, aj = _cross_matrix(arm0[i]), _cross_matrix(arm0[j])
                hm = ti.Matrix.zero(ti.f64, 3, 3)
                for r in ti.static(range(3)):
                    for k in ti.static(range(3)):
                        hm[r, k] = fi[r] * ai[r, k] - fj[r] * aj[r, k]
                kh = ks @ hm
                hkh = hm.transpose() @ kh
                for r in ti.static(range(3)):
                    for k in ti.static(range(3)):
                        acc[r, k] += g[r] * ks[r, k] * g[k]
                        acc[r, 3 + k] -= g[r] * kh[r, k]
                        acc[3 + k, r] -= g[r] * kh[r, k]
                        acc[3 + r, 3 + k] += hkh[r, k]
            else:
                role = c % 4
                na, nb = i, j
                sign = -1.0
                if role == 0:
                    nb, sign = i, 1.0
                elif role == 1:
                    na, sign = j, 1.0
                elif role == 3:
                    na, nb = j, i
                fa, fb = _free(node_fixed[na]), _free(node_fixed[nb])
                m = ti.Matrix.zero(ti.f64, 3, 3)
                for r in ti.static(range(3)):
                    for k in ti.static(range(3)):
                        m[r, k] = sign * fa[r] * ks[r, k] * fb[k]
                ab = _cross_matrix(arm0[nb])
                aa = _cross_matrix(arm0[na])
                mab = m @ ab
                am = aa @ m
                amab = aa @ mab
                for r in ti.static(range(3)):
                    for k in ti.static(range(3)):
                        acc[r, k] += m[r, k]
                        acc[r, 3 + k] -= mab[r, k]
                        acc[3 + r, k] += am[r, k]
                        acc[3 + r, 3 + k] -= amab[r, k]
        val[e] = acc


@ti.kernel
def assemble_nodes(offset: nd, member: nd, slot_diag: nd, arm0: nd, x: nd, node_mass: nd,
                   node_fixed: nd, anchor_k: nd, val: nd, table_z: ti.f64,
                   table_x_max: ti.f64, contact_k: ti.f64, damp: ti.f64):
    """Add every node's own terms (contact, friction anchor, damp M: a diagonal dg) to its
    aggregate's diagonal block: P^T diag(dg) P = [[D, -D A], [A D, -A D A]], D = F diag(dg)."""
    for a in slot_diag:
        acc = ti.Matrix.zero(ti.f64, 6, 6)
        for t in range(offset[a], offset[a + 1]):
            i = member[t]
            dg = K._node_diag(x[i][2], x[i][0], table_z, table_x_max, contact_k, anchor_k[i])
            dg += damp * node_mass[i]
            dv = dg * _free(node_fixed[i])
            am = _cross_matrix(arm0[i])
            da = ti.Matrix.zero(ti.f64, 3, 3)
            for r in ti.static(range(3)):
                for k in ti.static(range(3)):
                    da[r, k] = dv[r] * am[r, k]
            ada = am @ da
            for r in ti.static(range(3)):
                acc[r, r] += dv[r]
                for k in ti.static(range(3)):
                    acc[r, 3 + k] -= da[r, k]
                    acc[3 + k, r] -= da[r, k]
                    acc[3 + r, 3 + k] -= ada[r, k]
        val[slot_diag[a]] += acc


# --- numpy setup ---------------------------------------------------------------------------
def _cross(v):
    """(n, 3, 3) matrices [v]x with [v]x w = v x w."""
    m = np.zeros(v.shape[:-1] + (3, 3))
    m[..., 0, 1], m[..., 0, 2] = -v[..., 2], v[..., 1]
    m[..., 1, 0], m[..., 1, 2] = v[..., 2], -v[..., 0]
    m[..., 2, 0], m[..., 2, 1] = -v[..., 1], v[..., 0]
    return m


def _group(keys: np.ndarray):
    """(unique keys, inverse index) of int64 keys."""
    return np.unique(keys, return_inverse=True)


def _pinv_blocks(blocks: np.ndarray, rel: float = 1e-12) -> np.ndarray:
    """Pseudo-inverse of each symmetric PSD block (eigenvalues below rel x the block's
    largest left out)."""
    w, v = np.linalg.eigh(0.5 * (blocks + np.swapaxes(blocks, -1, -2)))
    top = w.max(axis=-1, keepdims=True)
    keep = w > rel * np.maximum(top, 0.0)
    winv = np.where(keep & (top > 0.0), 1.0 / np.where(keep, w, 1.0), 0.0)
    return (v * winv[..., None, :]) @ np.swapaxes(v, -1, -2)


def _accumulate(slots: np.ndarray, values: np.ndarray, count: int) -> np.ndarray:
    """Sum of ``values`` (m, a, b) into ``count`` slots by ``slots`` (m,)."""
    flat = values.reshape(len(values), -1)
    out = np.empty((count, flat.shape[1]))
    for k in range(flat.shape[1]):
        out[:, k] = np.bincount(slots, weights=flat[:, k], minlength=count)
    return out.reshape((count,) + values.shape[1:])


class _Level:
    """A coarse level: its nodes' aggregate map from the level above and its operator."""

    def __init__(self, agg: np.ndarray, count: int, grid: np.ndarray, size: float):
        self.agg = agg.astype(np.int32)
        """(n_above,) aggregate of each node of the level above"""
        self.count = count
        self.grid = grid
        """(count, 3) integer grid coordinates"""
        self.size = size
        """aggregate side [cm]: the rotation dofs' length scale"""
        order = np.argsort(self.agg, kind="stable")
        self.member = order.astype(np.int32)
        self.offset = np.concatenate([[0], np.cumsum(np.bincount(self.agg, minlength=count))]
                                     ).astype(np.int32)
        self.dense = False


class Multigrid:
    """The hierarchy of one lattice and its Taichi scratch; ``setup`` rebuilds its values
    from the current geometry, ``apply`` runs one V-cycle."""

    def __init__(self, mech, *, degree: int = DEGREE, degree_fine: int = DEGREE_FINE,
                 ratio: float = RATIO, coarsest: int = COARSEST, growth: float = GROWTH,
                 max_age: int = MAX_AGE, first: int | None = None, additive: int = 0):
        self.mech = mech
        self.additive = int(additive)
        # the first aggregates: FIRST^3 for the V-cycle, FIRST_ADDITIVE^3 for the additive one
        first = (FIRST_ADDITIVE if additive else FIRST) if first is None else int(first)
        self.degree, self.degree_fine, self.ratio = int(degree), int(degree_fine), float(ratio)
        m = mech.model
        lat = m.lattice
        n = mech.node_count
        self.spring_nodes = np.asarray(lat.spring_nodes, dtype=np.int64)
        grid = np.asarray(lat.node_grid, dtype=np.int64)
        grid = grid - grid.min(axis=0) if n else grid
        self.levels: list[_Level] = []
        size = float(m.lattice.cell_size)
        count = n
        while count > coarsest:
            f = first if not self.levels else 2
            g = grid // f
            span = g.max(axis=0) + 1
            keys, agg = _group((g[:, 0] * span[1] + g[:, 1]) * span[2] + g[:, 2])
            cg = np.stack([keys // (span[1] * span[2]), (keys // span[2]) % span[1],
                           keys % span[2]], axis=1)
            if len(keys) == count:  # nothing merged (a degenerate grid): stop
                break
            size *= float(f)
            self.levels.append(_Level(agg, len(keys), cg, size))
            grid, count = cg, len(keys)
        if self.levels:
            self.levels[-1].dense = True
        if self.additive and self.levels and self.levels[0].count > mech.partial.shape[0]:
            # r.z is summed per first aggregate into the reduction scratch's rows
            raise ValueError(f"additive multigrid: {self.levels[0].count} first aggregates, "
                             f"more than the {mech.partial.shape[0]} reduction rows")
        self._pattern()
        self._allocate()
        self.setups = 0
        self.setup_seconds = 0.0
        self.launches = 0
        self.solves = 0
        self.look_history: list[tuple[float, int]] = []
        """(ln(1 / eta), iterations) of the last solve and of the last one before it at
        another tolerance: where the next solve first looks at its scalars
        (``newton.first_look``)"""
        self.growth, self.max_age = float(growth), int(max_age)
        self.age, self.base_rate, self.last_stale, self.rebuilds_stale = 0, None, False, 0

    # --- sparsity (fixed per lattice) ----------------------------------------------------
    def _pattern(self):
        """Block-CSR pattern of every coarse operator and the slots the terms sum into."""
        if not self.levels:
            return
        a, b = self.spring_nodes.T
        lv = self.levels[0]
        ia, ib = lv.agg[a].astype(np.int64), lv.agg[b].astype(np.int64)
        rows, cols = self._csr(lv, np.concatenate([ia, ib]), np.concatenate([ib, ia]))
        nc = lv.count
        key = rows * nc + cols
        lookup = lambda r, c: np.searchsorted(key, r * nc + c)  # noqa: E731
        lv.slot_aa, lv.slot_bb = lookup(ia, ia), lookup(ib, ib)
        lv.slot_ab, lv.slot_ba = lookup(ia, ib), lookup(ib, ia)
        lv.slot_diag = lookup(np.arange(nc), np.arange(nc))
        # the terms of each level-1 block, in a fixed order (``assemble_springs``): a spring
        # across two aggregates gives four (one per pair of its ends), one inside an
        # aggregate one (its four pairs summed: -(s + 1))
        s = np.arange(len(a), dtype=np.int64)
        inside = ia == ib
        across = ~inside
        slots = np.concatenate([lv.slot_aa[inside], lv.slot_aa[across], lv.slot_bb[across],
                                lv.slot_ab[across], lv.slot_ba[across]])
        codes = np.concatenate([-(s[inside] + 1)] + [4 * s[across] + role
                                                     for role in range(4)])
        order = np.argsort(slots, kind="stable")
        lv.term_code = codes[order].astype(np.int32)
        lv.term_offset = np.concatenate([[0], np.cumsum(np.bincount(slots, minlength=len(lv.rows)))]
                                        ).astype(np.int32)
        for up, lv in zip(self.levels, self.levels[1:]):
            ra, rb = lv.agg[up.rows], lv.agg[up.cols]
            lv.rows, lv.cols = self._csr(lv, ra, rb)
            lv.slot_up = np.searchsorted(lv.rows * lv.count + lv.cols, ra.astype(np.int64)
                                         * lv.count + rb)

    @staticmethod
    def _csr(lv, r, c):
        nc = lv.count
        diag = np.arange(nc, dtype=np.int64)
        key = np.unique(np.concatenate([r * nc + c, diag * nc + diag]))
        lv.rows, lv.cols = key // nc, key % nc
        lv.row_offset = np.concatenate([[0], np.cumsum(np.bincount(lv.rows, minlength=nc))]
                                       ).astype(np.int32)
        return lv.rows, lv.cols

    def _allocate(self):
        """Taichi arrays: the level-1 assembly's, and the cycle's packed ones (every coarse
        level one after the other in global numbering: ``meta`` its starts)."""
        n = self.mech.node_count
        lvs = self.levels
        self.prol0 = ti.Matrix.ndarray(3, 6, ti.f64, shape=max(n, 1))
        self.arm0 = ti.Vector.ndarray(3, ti.f64, shape=max(n, 1))
        self.centre0 = ti.Vector.ndarray(3, ti.f64, shape=max(lvs[0].count if lvs else 1, 1))
        # the additive cycle's restriction: each node's place among its aggregate's members
        # and the members' shares there (the V-cycle gets one-element stand-ins)
        many = n if (self.additive and lvs) else 1
        self.pos0 = ti.ndarray(ti.i32, shape=max(many, 1))
        self.w0 = ti.Vector.ndarray(6, ti.f64, shape=max(many, 1))
        if self.additive and lvs:
            place = np.empty(n, np.int32)
            place[lvs[0].member] = np.arange(n, dtype=np.int32)
            self.pos0.from_numpy(place)
        self.fw = ti.Vector.ndarray(3, ti.f64, shape=(3, max(n, 1)))
        if lvs:
            v = lvs[0].dev = {}
            for name in ("offset", "member", "term_code", "term_offset", "slot_diag"):
                arr = getattr(lvs[0], name).astype(np.int32)
                v[name] = ti.ndarray(ti.i32, shape=len(arr))
                v[name].from_numpy(arr)
            v["val"] = ti.Matrix.ndarray(6, 6, ti.f64, shape=len(lvs[0].rows))
        start = np.concatenate([[0], np.cumsum([lv.count for lv in lvs])]).astype(np.int64)
        self.start = start
        total = int(start[-1])
        parent = np.zeros(max(total, 1), np.int32)
        coff, children, ro, col = [np.zeros(1, np.int64)], [], [np.zeros(1, np.int64)], []
        base_c = base_e = base_u = 0
        sym = []
        for k, lv in enumerate(lvs):
            if k + 1 < len(lvs):
                parent[start[k]:start[k + 1]] = start[k + 1] + lvs[k + 1].agg
            kids = lv.member.astype(np.int64) + (start[k - 1] if k > 0 else 0)
            children.append(kids)
            coff.append(lv.offset[1:].astype(np.int64) + base_c)
            base_c += len(kids)
            if lv.dense:
                ro.append(np.full(lv.count, base_e, np.int64))
            else:
                ro.append(lv.row_offset[1:].astype(np.int64) + base_e)
                col.append(lv.cols.astype(np.int64) + start[k])
                # the stored (upper) blocks: slot of each entry, of its transpose if below
                key = lv.rows * lv.count + lv.cols
                upper = lv.rows <= lv.cols
                lv.upper = np.nonzero(upper)[0]
                slot = np.full(len(key), -1, np.int64)
                slot[lv.upper] = base_u + np.arange(len(lv.upper))
                tr = np.searchsorted(key, lv.cols * lv.count + lv.rows)
                sym.append(np.where(upper, slot + 1, -(slot[tr] + 1)))
                base_e += len(lv.cols)
                base_u += len(lv.upper)
        self.nnz, self.nnz_stored = base_e, base_u
        ints = {"meta": start, "parent": parent,
                "coff": np.concatenate(coff), "children": np.concatenate(children or [[0]]),
                "ro": np.concatenate(ro), "col": np.concatenate(col or [[0]]),
                "sym": np.concatenate(sym or [[1]]),
                "parent0": lvs[0].agg if lvs else np.zeros(max(n, 1))}
        self.dev = {}
        for name, arr in ints.items():
            self.dev[name] = ti.ndarray(ti.i32, shape=max(len(arr), 1))
            self.dev[name].from_numpy(np.asarray(arr, np.int32))
        m6 = lambda k: ti.Matrix.ndarray(6, 6, ti.f64, shape=max(k, 1))  # noqa: E731
        self.dev["val"], self.dev["dinv"], self.dev["prol"] = m6(base_u), m6(total), m6(total)
        m = lvs[-1].count if lvs else 1
        self.dev["ainv"] = ti.Matrix.ndarray(6, 6, ti.f64, shape=(m, m))
        self.dev["cw"] = ti.Vector.ndarray(6, ti.f64, shape=(5, max(total, 1)))
        self._val = np.zeros((max(base_u, 1), 6, 6))
        self._dinv = np.zeros((max(total, 1), 6, 6))
        self._prol = np.zeros((max(total, 1), 6, 6))

    # --- values ----------------------------------------------------------------------------
    def setup(self, damp: float):
        """Rebuild every coarse operator, smoother and the coarsest inverse from the current
        geometry (after ``mech.geometry()`` and ``mech.forces()``), masks and supports, for
        the tangent with ``damp`` x M."""
        t0 = time.perf_counter()
        self.damp = float(damp)
        if self.levels:
            mats = self._assemble_first(damp)
            with blas.one_thread():  # the same bits on any machine (tacrack.solvers.blas)
                for i, lv in enumerate(self.levels):
                    if i > 0:
                        mats = self._galerkin(self.levels[i - 1], lv, mats, i)
                    self._finish(lv, mats, i)
            self.dev["val"].from_numpy(self._val)
            self.dev["dinv"].from_numpy(self._dinv)
            self.dev["prol"].from_numpy(self._prol)
        self.setups += 1
        self.setup_seconds += time.perf_counter() - t0
        self.age = 0
        self.base_rate = None

    def _assemble_first(self, damp):
        mech, m = self.mech, self.mech.model
        lv = self.levels[0]
        first_prolongation(lv.dev["offset"], lv.dev["member"], mech.x, mech.node_fixed,
                           lv.size, self.centre0, self.arm0, self.prol0)
        centre = self.centre0.to_numpy()
        lv.centre = centre
        v = lv.dev
        md = m.dev
        assemble_springs(v["term_offset"], v["term_code"], md.spring_nodes, self.arm0,
                         mech.node_fixed, mech.spring_dir, mech.spring_ha, mech.spring_hb,
                         v["val"])
        assemble_nodes(v["offset"], v["member"], v["slot_diag"], self.arm0, mech.x,
                       md.node_mass, mech.node_fixed, mech.anchor_k_eff, v["val"],
                       *mech.table_args(), damp)
        return v["val"].to_numpy()

    def _galerkin(self, up, lv, vals_up, i):
        """A_lv = P^T A_up P (P the 6x6 rigid-motion blocks of lv's aggregates of up's nodes)."""
        cnt = np.maximum(np.diff(lv.offset), 1)
        centre = np.stack([np.bincount(lv.agg, up.centre[:, c], lv.count) for c in range(3)], 1)
        centre /= cnt[:, None]
        lv.centre = centre
        prol = np.zeros((up.count, 6, 6))
        prol[:, :3, :3] = np.eye(3)
        prol[:, :3, 3:] = -_cross((up.centre - centre[lv.agg]) / lv.size)
        prol[:, 3:, 3:] = (up.size / lv.size) * np.eye(3)
        self._prol[self.start[i - 1]:self.start[i]] = prol
        contrib = np.swapaxes(prol[up.rows], 1, 2) @ vals_up @ prol[up.cols]
        return _accumulate(lv.slot_up, contrib, len(lv.rows))

    def _finish(self, lv, vals, i):
        if lv.dense:
            m = lv.count * 6
            dense = np.zeros((lv.count, 6, lv.count, 6))
            dense[lv.rows, :, lv.cols, :] = vals
            dense = dense.reshape(m, m)
            inv = _pinv_blocks(dense[None])[0].reshape(lv.count, 6, lv.count, 6)
            self.dev["ainv"].from_numpy(np.ascontiguousarray(inv.transpose(0, 2, 1, 3)))
        else:
            e0 = int(self.stored_base(i))
            self._val[e0:e0 + len(lv.upper)] = vals[lv.upper]
            dslot = np.searchsorted(lv.rows * lv.count + lv.cols,
                                    np.arange(lv.count, dtype=np.int64) * (lv.count + 1))
            self._dinv[self.start[i]:self.start[i + 1]] = _pinv_blocks(vals[dslot])

    def stored_base(self, i):
        """First stored block of coarse level i in the packed block-CSR."""
        return sum(len(lv.upper) for lv in self.levels[:i] if not lv.dense)

    # --- reuse across Newton steps and solves ------------------------------------------------
    def prepare(self, damp: float) -> bool:
        """Before a PCG solve: rebuild the hierarchy if it has gone stale, by the rule
        (``growth``, ``max_age``): never built; ``max_age`` PCG solves since the rebuild; or
        the last solve's iterations above ``growth`` x the rate measured by the first solve
        after the rebuild (iterations per ln(1 / eta), eta its relative tolerance), plus 2
        (the count's granularity). Returns whether it rebuilt. The finest level is always the
        current operator (applied matrix-free), so a lagged hierarchy changes iteration
        counts only: the cycle stays SPD whatever the coarse operators."""
        stale = (self.setups == 0 or (self.max_age and self.age >= self.max_age)
                 or self.last_stale)
        if stale:
            self.setup(damp)
            self.rebuilds_stale += int(self.setups > 1)
        self.age += 1
        self.last_stale = False
        return stale

    def forget_history(self):
        """The next solve rebuilds, as a new hierarchy would (``prepare``): a run resumed from
        a frame starts with a new hierarchy, so the run that wrote the frame calls this right
        after writing it (``NewtonPCG.forget_history``), and both go on with the same
        iterates, byte for byte."""
        self.last_stale = True

    def record(self, iterations: int, eta: float):
        """A PCG solve's iterations at relative tolerance eta (``prepare``'s rule)."""
        self.solves += 1
        scale = max(math.log(1.0 / max(eta, 1e-300)), 1e-3)
        if self.base_rate is None:
            self.base_rate = iterations / scale
        elif iterations > self.growth * self.base_rate * scale + 2.0:
            self.last_stale = True

    # --- the cycle ---------------------------------------------------------------------------
    def _kernel_args(self, iterate, p, q, u, r, z, precond, partial, scal, damp, post=True,
                     external_tangent=False):
        mech, md, dv = self.mech, self.mech.model.dev, self.dev
        kern = cycle_kernel(len(self.levels), self.degree_fine, self.degree, self.ratio,
                            iterate=iterate, post=post, additive=self.additive,
                            external_tangent=external_tangent)
        return kern, (p, q, u, r, z, precond, partial, scal, mech.x, md.node_mass,
                      mech.node_fixed, mech.anchor_k_eff, md.csr_offset, md.csr_neighbour,
                      md.csr_spring, *mech.tangent_coefs(), self.fw,
                      self.prol0, self.arm0, self.pos0, self.w0, dv["parent0"], dv["meta"],
                      dv["parent"], dv["coff"],
                      dv["children"], dv["ro"], dv["col"], dv["sym"], dv["val"], dv["dinv"],
                      dv["prol"], dv["ainv"], dv["cw"], *mech.table_args(), damp)

    def _launch(self, iterate, p, q, u, r, z, precond, partial, scal, damp, post=True):
        kern, args = self._kernel_args(iterate, p, q, u, r, z, precond, partial, scal, damp, post)
        graphs.launch(kern, *args)
        self.launches += 1

    def apply(self, r, z, precond, scal, *, post=True):
        """z = B r: one V-cycle, one launch (``precond``: the fine level's inverse diagonal
        blocks, ``kernels.block_jacobi`` of the same tangent; ``scal``: the PCG's device
        scalars, the cycle does nothing once they say stopped; ``post`` False: the
        unsymmetric cycle without post-smoothing, for the tests only)."""
        self._launch(False, r, r, r, r, z, precond, self.mech.partial, scal, self.damp, post)

    def iterate(self, p, q, u, r, z, precond, scal, damp, count: int = 1):
        """``count`` whole device-scalar PCG iterations with z = B r, one launch each
        (``cycle_kernel``), through compute graphs (``graphs.Repeat``): the same launches in
        the same order, one Python call per power of two."""
        if self.mech.volume is not None:
            # the volume term (clay.volume_stiffness): its tangent product (springs and tets)
            # in a launch of its own, then the rest of the iteration; the cycle itself, a
            # preconditioner, stays the springs' (their levels and smoother), which keeps it
            # symmetric positive definite, and the PCG's operator is the whole tangent
            kern, args = self._kernel_args(True, p, q, u, r, z, precond, self.mech.partial,
                                           scal, damp, external_tangent=True)
            for _ in range(count):
                self.mech.tangent_apply_dev(p, q, damp, scal)
                graphs.launch(kern, *args)
            self.launches += 2 * count
            return
        kern, args = self._kernel_args(True, p, q, u, r, z, precond, self.mech.partial, scal,
                                       damp)
        graphs.repeat(kern)(count, *args)
        self.launches += count
