"""Aggregation multigrid preconditioner for the Newton-PCG (``solver.preconditioner =
'multigrid'``; docs/benchmarks.md, 'Multigrid').

One symmetric V-cycle per PCG iteration, B ~ A^-1 for A = K_psd + c M + node terms, where
K_psd is the spring tangent with every spring's transverse stiffness clamped at 0 (the
block-Jacobi preconditioner's PSD part, ``kernels.block_jacobi``), masked like the tangent
(held components: zero rows and columns).

Hierarchy (topology fixed per lattice, values rebuilt by ``setup``):
- level 0: the lattice's nodes (3 dofs), the operator applied matrix-free from the springs
  (``_psd_row``: the current geometry, so the finest level is never stale);
- level l >= 1: aggregates of 2 x 2 x 2 level l-1 nodes on the integer grid
  (``Lattice.node_grid`` halved l times), 6 dofs each (3 translations, 3 rotations about the
  aggregate's centre scaled by its size): the unsmoothed tentative prolongator P whose
  columns are the rigid motions of an aggregate restricted to it, rows of held components
  zero. Coarse operators are Galerkin, A_{l+1} = P^T A_l P, assembled in numpy: level 1 from
  the springs' 3x3 blocks (a spring is a sum of two-node PSD terms, so every level is a sum
  of PSD terms touching at most two of its nodes), deeper levels from the block-CSR of the
  one above;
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
coarse levels may lag the geometry (rebuilt once per relaxation, ``NewtonPCG``).

Every kernel takes the device-scalar PCG's scalars and does nothing once the solve has
stopped (launches past the stop cost nothing but the launch), and none returns a value:
a V-cycle makes no host round trip.
"""


import time

import numpy as np
import taichi as ti

from tacrack.solvers import kernels as K

nd = ti.types.ndarray()
_STATE = K.CG_STATE

COARSEST = 32
"""a level with at most this many nodes is solved densely"""
DEGREE = 2
"""Chebyshev smoothing steps before and after each coarse correction"""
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
    """Row i of (K_psd + damp M) p: ``kernels._tangent_row`` with ha clamped at 0 (the
    block-Jacobi blocks' operator)."""
    y = ti.Vector([0.0, 0.0, 0.0])
    if node_fixed[i] != 7:
        pi = p[i]
        for e in range(csr_offset[i], csr_offset[i + 1]):
            s = csr_spring[e]
            dp = pi - p[csr_neighbour[e]]
            d = spring_dir[s]
            ha = ti.max(spring_ha[s], 0.0)
            hb = spring_ha[s] + spring_hb[s] - ha
            y += ha * dp + (hb * d.dot(dp)) * d
        y += K._node_diag(x[i][2], x[i][0], table_z, table_x_max, contact_k, anchor_k[i]) * pi
        y += (damp * node_mass[i]) * pi
        y = K._mask(y, node_fixed[i])
    return y


@ti.kernel
def psd_apply(p: nd, q: nd, x: nd, node_mass: nd, node_fixed: nd, anchor_k: nd,
              csr_offset: nd, csr_neighbour: nd, csr_spring: nd, spring_dir: nd,
              spring_ha: nd, spring_hb: nd, table_z: ti.f64, table_x_max: ti.f64,
              contact_k: ti.f64, damp: ti.f64, scal: nd):
    for i in p:
        if scal[_STATE] == 0.0:
            q[i] = _psd_row(i, p, x, node_mass, node_fixed, anchor_k, csr_offset, csr_neighbour,
                            csr_spring, spring_dir, spring_ha, spring_hb, table_z, table_x_max,
                            contact_k, damp)


@ti.kernel
def bsr_apply(offset: nd, col: nd, val: nd, p: nd, q: nd, scal: nd):
    """q = A p, A in block-CSR (row offsets, column of each block, the blocks)."""
    for i in p:
        if scal[_STATE] == 0.0:
            y = val[offset[i]] @ p[col[offset[i]]]
            for e in range(offset[i] + 1, offset[i + 1]):
                y += val[e] @ p[col[e]]
            q[i] = y


@ti.kernel
def smooth_first(b: nd, dinv: nd, x: nd, d: nd, r: nd, c: ti.f64, accumulate: ti.i32,
                 scal: nd):
    """The first Chebyshev step from residual b: r = b, d = c D^-1 b, x = d (or x += d)."""
    for i in b:
        if scal[_STATE] == 0.0:
            bi = b[i]
            r[i] = bi
            di = c * (dinv[i] @ bi)
            d[i] = di
            if accumulate != 0:
                x[i] += di
            else:
                x[i] = di


@ti.kernel
def smooth_step(r: nd, ad: nd, dinv: nd, x: nd, d: nd, c1: ti.f64, c2: ti.f64, scal: nd):
    """A later Chebyshev step: r -= A d, d = c1 d + c2 D^-1 r, x += d."""
    for i in r:
        if scal[_STATE] == 0.0:
            ri = r[i] - ad[i]
            r[i] = ri
            di = c1 * d[i] + c2 * (dinv[i] @ ri)
            d[i] = di
            x[i] += di


@ti.kernel
def sub_to(out: nd, a: nd, b: nd, scal: nd):
    """out = a - b."""
    for i in out:
        if scal[_STATE] == 0.0:
            out[i] = a[i] - b[i]


@ti.kernel
def restrict(offset: nd, member: nd, prol: nd, r: nd, b: nd, scal: nd):
    """b_I = sum over the members i of aggregate I of P_i^T r_i."""
    for a in b:
        if scal[_STATE] == 0.0:
            i0 = member[offset[a]]
            y = prol[i0].transpose() @ r[i0]
            for e in range(offset[a] + 1, offset[a + 1]):
                i = member[e]
                y += prol[i].transpose() @ r[i]
            b[a] = y


@ti.kernel
def prolong(agg: nd, prol: nd, e: nd, x: nd, scal: nd):
    """x_i += P_i e_agg(i)."""
    for i in x:
        if scal[_STATE] == 0.0:
            x[i] += prol[i] @ e[agg[i]]


@ti.kernel
def dense_solve(ainv: nd, b: nd, x: nd, scal: nd):
    """x = A^+ b on the coarsest level (A^+ as blocks (n, n))."""
    n = b.shape[0]
    for i in range(n):
        if scal[_STATE] == 0.0:
            y = ainv[i, 0] @ b[0]
            for j in range(1, n):
                y += ainv[i, j] @ b[j]
            x[i] = y


@ti.kernel
def assemble_springs(offset: nd, code: nd, spring_nodes: nd, prol: nd, spring_dir: nd,
                     spring_ha: nd, spring_hb: nd, val: nd):
    """Level 1's blocks from the springs, gathered per block (a fixed order: deterministic):
    block e sums sign P_a^T K_s P_b over its terms, code = 4 s + role (0: a = b = the spring's
    first node, 1: both its second, 2: first and second, -; 3: second and first, -), K_s the
    spring's PSD tangent block (ha clamped at 0, as ``kernels.block_jacobi``)."""
    for e in val:
        acc = ti.Matrix.zero(ti.f64, 6, 6)
        for t in range(offset[e], offset[e + 1]):
            s = code[t] // 4
            role = code[t] % 4
            i, j = spring_nodes[s, 0], spring_nodes[s, 1]
            ni, nj = i, j
            sign = -1.0
            if role == 0:
                nj, sign = i, 1.0
            elif role == 1:
                ni, sign = j, 1.0
            elif role == 3:
                ni, nj = j, i
            d = spring_dir[s]
            ha = ti.max(spring_ha[s], 0.0)
            hb = spring_ha[s] + spring_hb[s] - ha
            ks = ha * ti.Matrix.identity(ti.f64, 3) + hb * d.outer_product(d)
            acc += sign * (prol[ni].transpose() @ (ks @ prol[nj]))
        val[e] = acc


@ti.kernel
def assemble_nodes(offset: nd, member: nd, slot_diag: nd, prol: nd, x: nd, node_mass: nd,
                   anchor_k: nd, val: nd, table_z: ti.f64, table_x_max: ti.f64,
                   contact_k: ti.f64, damp: ti.f64):
    """Add every node's own terms (contact, friction anchor, damp M) to its aggregate's
    diagonal block."""
    for a in slot_diag:
        acc = ti.Matrix.zero(ti.f64, 6, 6)
        for t in range(offset[a], offset[a + 1]):
            i = member[t]
            dg = K._node_diag(x[i][2], x[i][0], table_z, table_x_max, contact_k, anchor_k[i])
            dg += damp * node_mass[i]
            pm = prol[i]
            for c in ti.static(range(3)):
                for r in ti.static(range(6)):
                    pm[c, r] = pm[c, r] * dg[c]
            acc += prol[i].transpose() @ pm
        val[slot_diag[a]] += acc


@ti.kernel
def cg_step_dev(u: nd, p: nd, r: nd, q: nd, scal: nd):
    """u += alpha p, r -= alpha q with alpha = r.z / p.q (a running device-scalar PCG)."""
    for i in u:
        if scal[_STATE] == 0.0:
            alpha = scal[K.CG_RZ] / scal[K.CG_PQ]
            u[i] += alpha * p[i]
            r[i] -= alpha * q[i]


@ti.kernel
def cg_direction_dev(r: nd, z: nd, p: nd, partial: nd, scal: nd):
    """r.z (deterministic blocks), the stopping test, p = z + (r.z / r.z_old) p."""
    n = r.shape[0]
    nb = (n + K.BLOCK - 1) // K.BLOCK
    for blk in range(nb):
        if scal[_STATE] == 0.0:
            acc = 0.0
            for i in range(blk * K.BLOCK, ti.min(n, blk * K.BLOCK + K.BLOCK)):
                acc += r[i].dot(z[i])
            partial[blk, 0] = acc
    if scal[_STATE] == 0.0:
        rz = K._block_sum(partial, nb, 0)
        partial[nb, 1] = rz / scal[K.CG_RZ]
        scal[K.CG_RZ] = rz
        scal[K.CG_ITERS] += 1.0
        if rz <= scal[K.CG_TARGET]:
            scal[_STATE] = 1.0
            partial[nb, 1] = 0.0
    for i in z:
        if scal[_STATE] == 0.0:
            p[i] = z[i] + partial[nb, 1] * p[i]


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

    def __init__(self, mech, *, degree: int = DEGREE, ratio: float = RATIO,
                 coarsest: int = COARSEST):
        self.mech = mech
        self.degree, self.ratio = int(degree), float(ratio)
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
            g = grid // 2
            span = g.max(axis=0) + 1
            keys, agg = _group((g[:, 0] * span[1] + g[:, 1]) * span[2] + g[:, 2])
            cg = np.stack([keys // (span[1] * span[2]), (keys // span[2]) % span[1],
                           keys % span[2]], axis=1)
            if len(keys) == count:  # nothing merged (a degenerate grid): stop
                break
            size *= 2.0
            self.levels.append(_Level(agg, len(keys), cg, size))
            grid, count = cg, len(keys)
        if self.levels:
            self.levels[-1].dense = True
        self._pattern()
        self._allocate()
        self.setups = 0
        self.setup_seconds = 0.0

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
        # the terms of each level-1 block, in a fixed order (``assemble_springs``)
        slots = np.concatenate([lv.slot_aa, lv.slot_bb, lv.slot_ab, lv.slot_ba])
        codes = (4 * np.arange(len(a), dtype=np.int64)[None, :]
                 + np.arange(4, dtype=np.int64)[:, None]).ravel()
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
        n = self.mech.node_count
        vec3 = lambda k: ti.Vector.ndarray(3, ti.f64, shape=k)  # noqa: E731
        vec6 = lambda k: ti.Vector.ndarray(6, ti.f64, shape=k)  # noqa: E731
        self.fine = {name: vec3(n) for name in ("d", "r", "ad")}
        self.prol0 = ti.Matrix.ndarray(3, 6, ti.f64, shape=max(n, 1))
        for i, lv in enumerate(self.levels):
            lv.dev = {name: vec6(lv.count) for name in ("b", "x", "d", "r", "ad")}
            for name in ("agg", "member", "offset"):
                arr = getattr(lv, name)
                lv.dev[name] = ti.ndarray(ti.i32, shape=len(arr))
                lv.dev[name].from_numpy(arr)
            if i == 0:
                for name in ("term_code", "term_offset", "slot_diag"):
                    arr = getattr(lv, name).astype(np.int32)
                    lv.dev[name] = ti.ndarray(ti.i32, shape=len(arr))
                    lv.dev[name].from_numpy(arr)
            if i > 0:
                lv.dev["prol"] = ti.Matrix.ndarray(6, 6, ti.f64, shape=len(lv.agg))
            if lv.dense:
                lv.dev["ainv"] = ti.Matrix.ndarray(6, 6, ti.f64, shape=(lv.count, lv.count))
            lv.dev["val"] = ti.Matrix.ndarray(6, 6, ti.f64, shape=len(lv.rows))
            if not lv.dense:
                lv.dev["dinv"] = ti.Matrix.ndarray(6, 6, ti.f64, shape=lv.count)
                lv.dev["row_offset"] = ti.ndarray(ti.i32, shape=lv.count + 1)
                lv.dev["row_offset"].from_numpy(lv.row_offset)
                lv.dev["col"] = ti.ndarray(ti.i32, shape=len(lv.cols))
                lv.dev["col"].from_numpy(lv.cols.astype(np.int32))

    # --- values ----------------------------------------------------------------------------
    def setup(self, damp: float):
        """Rebuild every coarse operator, smoother and the coarsest inverse from the current
        geometry (after ``mech.geometry()`` and ``mech.forces()``), masks and supports, for
        the tangent with ``damp`` x M."""
        t0 = time.perf_counter()
        self.damp = float(damp)
        if self.levels:
            mats = self._assemble_first(damp)
            for i, lv in enumerate(self.levels):
                if i > 0:
                    mats = self._galerkin(self.levels[i - 1], lv, mats)
                self._finish(lv, mats)
        self.setups += 1
        self.setup_seconds += time.perf_counter() - t0

    def _assemble_first(self, damp):
        mech, m = self.mech, self.mech.model
        lv = self.levels[0]
        x = mech.x.to_numpy()
        fixed = mech.node_fixed.to_numpy()
        free = np.stack([((fixed >> c) & 1) == 0 for c in range(3)], axis=1).astype(np.float64)
        cnt = np.maximum(np.diff(lv.offset), 1)
        centre = np.stack([np.bincount(lv.agg, x[:, c], lv.count) for c in range(3)], 1)
        centre /= cnt[:, None]
        prol = np.zeros((len(x), 3, 6))
        prol[:, :, :3] = np.eye(3)
        prol[:, :, 3:] = -_cross((x - centre[lv.agg]) / lv.size)
        prol *= free[:, :, None]
        self.prol0.from_numpy(prol)
        lv.centre = centre
        v = lv.dev
        md = m.dev
        assemble_springs(v["term_offset"], v["term_code"], md.spring_nodes, self.prol0,
                         mech.spring_dir, mech.spring_ha, mech.spring_hb, v["val"])
        assemble_nodes(v["offset"], v["member"], v["slot_diag"], self.prol0, mech.x,
                       md.node_mass, mech.anchor_k_eff, v["val"], *mech.table_args(), damp)
        vals = v["val"].to_numpy()
        return vals

    def _galerkin(self, up, lv, vals_up):
        """A_lv = P^T A_up P (P the 6x6 rigid-motion blocks of lv's aggregates of up's nodes)."""
        cnt = np.maximum(np.diff(lv.offset), 1)
        centre = np.stack([np.bincount(lv.agg, up.centre[:, c], lv.count) for c in range(3)], 1)
        centre /= cnt[:, None]
        lv.centre = centre
        prol = np.zeros((up.count, 6, 6))
        prol[:, :3, :3] = np.eye(3)
        prol[:, :3, 3:] = -_cross((up.centre - centre[lv.agg]) / lv.size)
        prol[:, 3:, 3:] = (up.size / lv.size) * np.eye(3)
        lv.dev["prol"].from_numpy(prol)
        contrib = np.swapaxes(prol[up.rows], 1, 2) @ vals_up @ prol[up.cols]
        return _accumulate(lv.slot_up, contrib, len(lv.rows))

    def _finish(self, lv, vals):
        if lv.dense:
            m = lv.count * 6
            dense = np.zeros((lv.count, 6, lv.count, 6))
            dense[lv.rows, :, lv.cols, :] = vals
            dense = dense.reshape(m, m)
            inv = _pinv_blocks(dense[None])[0].reshape(lv.count, 6, lv.count, 6)
            lv.dev["ainv"].from_numpy(np.ascontiguousarray(inv.transpose(0, 2, 1, 3)))
        else:
            if lv is not self.levels[0]:
                lv.dev["val"].from_numpy(vals)
            dslot = np.searchsorted(lv.rows * lv.count + lv.cols,
                                    np.arange(lv.count, dtype=np.int64) * (lv.count + 1))
            diag = vals[dslot]
            lv.dev["dinv"].from_numpy(_pinv_blocks(diag))

    # --- the V-cycle ---------------------------------------------------------------------------
    def _coefficients(self):
        """Chebyshev steps (c0 of the first, (c1, c2) of the later ones) on [b / ratio, b]."""
        b = LAMBDA_MAX
        a = b / self.ratio
        theta, delta = 0.5 * (b + a), 0.5 * (b - a)
        sigma = theta / delta
        rho = 1.0 / sigma
        steps = []
        for _ in range(self.degree - 1):
            rho_new = 1.0 / (2.0 * sigma - rho)
            steps.append((rho_new * rho, 2.0 * rho_new / delta))
            rho = rho_new
        return 1.0 / theta, steps

    def apply(self, r, z, precond, scal):
        """z = B r: one V-cycle (``precond``: the fine level's inverse diagonal blocks,
        ``kernels.block_jacobi`` of the same tangent; ``scal``: the PCG's device scalars, the
        cycle does nothing once they say stopped)."""
        mech, m = self.mech, self.mech.model.dev
        damp = self.damp
        c0, steps = self._coefficients()
        f = self.fine

        def op(p, q):
            psd_apply(p, q, mech.x, m.node_mass, mech.node_fixed, mech.anchor_k_eff,
                      m.csr_offset, m.csr_neighbour, m.csr_spring, mech.spring_dir,
                      mech.spring_ha, mech.spring_hb, *mech.table_args(), damp, scal)

        self._smooth(op, r, precond, z, f, c0, steps, scal, accumulate=False)
        if not self.levels:
            return
        op(z, f["ad"])
        sub_to(f["r"], r, f["ad"], scal)
        lv = self.levels[0]
        restrict(lv.dev["offset"], lv.dev["member"], self.prol0, f["r"], lv.dev["b"], scal)
        self._cycle(0, c0, steps, scal)
        prolong(lv.dev["agg"], self.prol0, lv.dev["x"], z, scal)
        op(z, f["ad"])
        sub_to(f["r"], r, f["ad"], scal)
        self._smooth(op, f["r"], precond, z, f, c0, steps, scal, accumulate=True)

    def _smooth(self, op, b, dinv, x, w, c0, steps, scal, *, accumulate):
        """Chebyshev smoothing of A x = b from x (0 unless ``accumulate``); b is the residual
        at the start (copied into w['r'], where the steps update it; b may be w['r'])."""
        smooth_first(b, dinv, x, w["d"], w["r"], c0, int(accumulate), scal)
        for c1, c2 in steps:
            op(w["d"], w["ad"])
            smooth_step(w["r"], w["ad"], dinv, x, w["d"], c1, c2, scal)

    def _cycle(self, i, c0, steps, scal):
        lv = self.levels[i]
        v = lv.dev
        if lv.dense:
            dense_solve(v["ainv"], v["b"], v["x"], scal)
            return

        def op(p, q):
            bsr_apply(v["row_offset"], v["col"], v["val"], p, q, scal)

        self._smooth(op, v["b"], v["dinv"], v["x"], v, c0, steps, scal, accumulate=False)
        nxt = self.levels[i + 1]
        op(v["x"], v["ad"])
        sub_to(v["r"], v["b"], v["ad"], scal)
        restrict(nxt.dev["offset"], nxt.dev["member"], nxt.dev["prol"], v["r"], nxt.dev["b"], scal)
        self._cycle(i + 1, c0, steps, scal)
        prolong(nxt.dev["agg"], nxt.dev["prol"], nxt.dev["x"], v["x"], scal)
        op(v["x"], v["ad"])
        sub_to(v["r"], v["b"], v["ad"], scal)
        self._smooth(op, v["r"], v["dinv"], v["x"], v, c0, steps, scal, accumulate=True)
