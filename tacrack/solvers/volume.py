"""The volume term (``clay.volume_stiffness`` > 0): each intact tet resists being crushed.

Springs alone give a tet no volume of its own: a tet squeezed flat costs only its edges'
length changes, and a spring's transverse stiffness in compression is negative, so a
compressed lattice can fold one cell wide and turn tets inside out. Where that happens (the
wet plate's root at the table edge, docs/fracture.md "A volume term") the answer depends on
the cell. The volume term gives each tet t whose six springs are all intact an energy

    psi_t = 1/2 kappa_t V_n (J0 - J)^2  for J = V / V_n < J0,  0 otherwise,

with V the tet's signed volume, V_n = V_0 A^3 its natural (dried) volume (A: the mean of
its springs' shrink ratios), J0 = ``clay.volume_onset`` and kappa_t = beta E_t, beta =
``clay.volume_stiffness`` and E_t = 1.8 k / (h A) the 5-tet lattice's Young's modulus from
the mean stiffness k of the tet's springs (``Clay.stiffness``: E = 1.8 k / h), so the term
scales as the springs do with the resolution and with drying. A tet with a broken spring
has none (the crack is free to open).

With dpsi/dV = -kappa (J0 - J) and d2psi/dV2 = kappa / V_n, the force on node a is
-dpsi/dV g_a, g_a = dV/dx_a (a cross product of two edges), and the tangent is
d2psi/dV2 g g^T (PSD, the block-Jacobi blocks' and the clamped tangent's part) plus
dpsi/dV d2V/dx2 (indefinite; the exact tangent only). V is a cubic in the positions, so
d2V/dx2 p is exact from the same cross products with one factor replaced by p.

Everything is gathered per node through a node-tet adjacency in a fixed order, as the
springs are (no float atomics): the runs stay deterministic. The kernels here are the
springs' (``kernels``) with the tets' terms added; the default path (beta = 0) never calls
them.
"""

import numpy as np
import taichi as ti

from tacrack.solvers import kernels as K

nd = ti.types.ndarray()

LATTICE_MODULUS = 1.8
"""E = 1.8 k / h: the 5-tet lattice's Young's modulus (``Clay.stiffness``)"""


@ti.func
def _edge(v: ti.template(), tet_nodes: ti.template(), t, j):
    """v at the tet's corner j minus v at its corner 0 (an edge, or a difference of p)."""
    return v[tet_nodes[t, j]] - v[tet_nodes[t, 0]]


@ti.func
def _edges(v: ti.template(), tet_nodes: ti.template(), t):
    """The rows e_j = v_j - v_0, j = 1, 2, 3, of tet t (its edges, or differences of p)."""
    return ti.Matrix.rows([_edge(v, tet_nodes, t, 1), _edge(v, tet_nodes, t, 2),
                           _edge(v, tet_nodes, t, 3)])


@ti.func
def _row(m, j: ti.template()):
    return ti.Vector([m[j, 0], m[j, 1], m[j, 2]])


@ti.func
def _grads(e):
    """Rows dV/dx_j, j = 1, 2, 3, from the edge rows e: for V = e1 . (e2 x e3) / 6,
    dV/dx_1 = e2 x e3 / 6, dV/dx_2 = e3 x e1 / 6, dV/dx_3 = e1 x e2 / 6 (dV/dx_0 is minus
    their sum)."""
    e1, e2, e3 = _row(e, 0), _row(e, 1), _row(e, 2)
    return ti.Matrix.rows([e2.cross(e3) / 6.0, e3.cross(e1) / 6.0, e1.cross(e2) / 6.0])


@ti.func
def _grad(x: ti.template(), tet_nodes: ti.template(), t, a):
    """dV/dx_a of tet t."""
    g = _grads(_edges(x, tet_nodes, t))
    out = -(_row(g, 0) + _row(g, 1) + _row(g, 2))
    if a == 1:
        out = _row(g, 0)
    elif a == 2:
        out = _row(g, 1)
    elif a == 3:
        out = _row(g, 2)
    return out


@ti.kernel
def tet_geometry(x: nd, tet_nodes: nd, tet_springs: nd, tet_volume0: nd, spring_alive: nd,
                 spring_k: nd, spring_ratio_a: nd, beta: ti.f64, j0: ti.f64, cell: ti.f64,
                 tet_coef: nd, tet_energy: nd):
    """Per tet at x: (dpsi/dV, d2psi/dV2) into tet_coef, psi into tet_energy (zeros for a tet
    with a broken spring or above the onset)."""
    for t in tet_energy:
        alive = 1
        a_sum, k_sum = 0.0, 0.0
        for j in ti.static(range(6)):
            s = tet_springs[t, j]
            if spring_alive[s] == 0:
                alive = 0
            a_sum += spring_ratio_a[s]
            k_sum += spring_k[s]
        c1, c2, e = 0.0, 0.0, 0.0
        if alive != 0:
            a = a_sum / 6.0
            vn = tet_volume0[t] * a * a * a
            kappa = beta * LATTICE_MODULUS * (k_sum / 6.0) / (cell * a)
            ed = _edges(x, tet_nodes, t)
            jv = _row(ed, 0).dot(_row(ed, 1).cross(_row(ed, 2))) / 6.0 / vn
            if jv < j0:
                e = 0.5 * kappa * vn * (j0 - jv) * (j0 - jv)
                c1 = -kappa * (j0 - jv)
                c2 = kappa / vn
        tet_coef[t] = ti.Vector([c1, c2])
        tet_energy[t] = e


@ti.kernel
def tet_force(x: nd, tet_nodes: nd, tet_coef: nd, nt_offset: nd, nt_entry: nd, out: nd):
    """out[i] = the tets' force on node i, -sum_t dpsi_t/dV g_{t,i}."""
    for i in out:
        f = ti.Vector([0.0, 0.0, 0.0])
        for e in range(nt_offset[i], nt_offset[i + 1]):
            t, a = nt_entry[e] // 4, nt_entry[e] % 4
            c1 = tet_coef[t][0]
            if c1 != 0.0:
                f -= c1 * _grad(x, tet_nodes, t, a)
        out[i] = f


@ti.kernel
def tet_blocks(x: nd, tet_nodes: nd, tet_coef: nd, nt_offset: nd, nt_entry: nd, out: nd):
    """out[i] = the tets' diagonal tangent block at node i, sum_t d2psi_t/dV2 g g^T (d2V/dx_a2
    is zero: V is linear in each node's position)."""
    for i in out:
        m = ti.Matrix.zero(ti.f64, 3, 3)
        for e in range(nt_offset[i], nt_offset[i + 1]):
            t, a = nt_entry[e] // 4, nt_entry[e] % 4
            c2 = tet_coef[t][1]
            if c2 != 0.0:
                g = _grad(x, tet_nodes, t, a)
                m += c2 * g.outer_product(g)
        out[i] = m


@ti.func
def _tet_pass(p: ti.template(), x: ti.template(), tet_nodes: ti.template(),
              tet_coef: ti.template(), tet_y: ti.template(), exact, scal: ti.template(),
              gated: ti.template()):
    """tet_y[t, a] = the tet's part of row a of the tangent times p: d2psi/dV2 (g . p) g_a
    + (``exact``) dpsi/dV (d2V/dx2 p)_a."""
    for t in range(tet_y.shape[0]):
        run = 1
        if ti.static(gated):
            if scal[K.CG_STATE] != 0.0:
                run = 0
        if run != 0:
            c1, c2 = tet_coef[t][0], tet_coef[t][1]
            y0 = ti.Vector([0.0, 0.0, 0.0])
            y1 = ti.Vector([0.0, 0.0, 0.0])
            y2 = ti.Vector([0.0, 0.0, 0.0])
            y3 = ti.Vector([0.0, 0.0, 0.0])
            if c2 != 0.0:
                e = _edges(x, tet_nodes, t)
                d = _edges(p, tet_nodes, t)
                g = _grads(e)
                e1, e2, e3 = _row(e, 0), _row(e, 1), _row(e, 2)
                d1, d2, d3 = _row(d, 0), _row(d, 1), _row(d, 2)
                g1, g2, g3 = _row(g, 0), _row(g, 1), _row(g, 2)
                w = c2 * (g1.dot(d1) + g2.dot(d2) + g3.dot(d3))
                y1 = w * g1
                y2 = w * g2
                y3 = w * g3
                if exact != 0:
                    y1 += (c1 / 6.0) * (d2.cross(e3) + e2.cross(d3))
                    y2 += (c1 / 6.0) * (d3.cross(e1) + e3.cross(d1))
                    y3 += (c1 / 6.0) * (d1.cross(e2) + e1.cross(d2))
                y0 = -(y1 + y2 + y3)
            tet_y[t, 0] = y0
            tet_y[t, 1] = y1
            tet_y[t, 2] = y2
            tet_y[t, 3] = y3


@ti.func
def _tet_row(i, y, tet_y: ti.template(), nt_offset: ti.template(), nt_entry: ti.template(),
             node_fixed: ti.template()):
    """Row i of the springs' product ``y`` with the tets' parts gathered and masked."""
    out = y
    if node_fixed[i] != 7:
        acc = ti.Vector([0.0, 0.0, 0.0])
        for e in range(nt_offset[i], nt_offset[i + 1]):
            acc += tet_y[nt_entry[e] // 4, nt_entry[e] % 4]
        out += K._mask(acc, node_fixed[i])
    return out


@ti.func
def _block(blk, n, p: ti.template(), q: ti.template(), x: ti.template(),
           node_mass: ti.template(), node_fixed: ti.template(), node_anchor_k: ti.template(),
           csr_offset: ti.template(), csr_neighbour: ti.template(), csr_spring: ti.template(),
           spring_dir: ti.template(), spring_ha: ti.template(), spring_hb: ti.template(),
           tet_y: ti.template(), nt_offset: ti.template(), nt_entry: ti.template(),
           table_z, table_x_max, contact_k, damp):
    acc = 0.0
    for i in range(blk * K.BLOCK, ti.min(n, blk * K.BLOCK + K.BLOCK)):
        y = K._tangent_row(i, p, x, node_mass, node_fixed, node_anchor_k, csr_offset,
                           csr_neighbour, csr_spring, spring_dir, spring_ha, spring_hb,
                           table_z, table_x_max, contact_k, damp)
        y = _tet_row(i, y, tet_y, nt_offset, nt_entry, node_fixed)
        acc += p[i].dot(y)
        q[i] = y
    return acc


@ti.kernel
def tangent_apply(p: nd, q: nd, x: nd, node_mass: nd, node_fixed: nd, node_anchor_k: nd,
                  csr_offset: nd, csr_neighbour: nd, csr_spring: nd, spring_dir: nd,
                  spring_ha: nd, spring_hb: nd, partial: nd, tet_nodes: nd, tet_coef: nd,
                  tet_y: nd, nt_offset: nd, nt_entry: nd, exact: ti.i32, table_z: ti.f64,
                  table_x_max: ti.f64, contact_k: ti.f64, damp: ti.f64) -> ti.f64:
    """``kernels.tangent_apply`` with the tets: q = (K + damp M) p; returns p . q."""
    _tet_pass(p, x, tet_nodes, tet_coef, tet_y, exact, partial, False)
    n = x.shape[0]
    nb = (n + K.BLOCK - 1) // K.BLOCK
    for blk in range(nb):
        partial[blk, 0] = _block(blk, n, p, q, x, node_mass, node_fixed, node_anchor_k,
                                 csr_offset, csr_neighbour, csr_spring, spring_dir, spring_ha,
                                 spring_hb, tet_y, nt_offset, nt_entry, table_z, table_x_max,
                                 contact_k, damp)
    return K._block_sum(partial, nb, 0)


@ti.func
def _tangent_pass_dev(p: ti.template(), q: ti.template(), x: ti.template(),
                      node_mass: ti.template(), node_fixed: ti.template(),
                      node_anchor_k: ti.template(), csr_offset: ti.template(),
                      csr_neighbour: ti.template(), csr_spring: ti.template(),
                      spring_dir: ti.template(), spring_ha: ti.template(),
                      spring_hb: ti.template(), partial: ti.template(), scal: ti.template(),
                      tet_nodes: ti.template(), tet_coef: ti.template(), tet_y: ti.template(),
                      nt_offset: ti.template(), nt_entry: ti.template(), exact,
                      table_z, table_x_max, contact_k, damp):
    """``kernels._tangent_pass_dev`` with the tets."""
    _tet_pass(p, x, tet_nodes, tet_coef, tet_y, exact, scal, True)
    n = x.shape[0]
    nb = (n + K.BLOCK - 1) // K.BLOCK
    for blk in range(nb):
        if scal[K.CG_STATE] == 0.0:
            partial[blk, 0] = _block(blk, n, p, q, x, node_mass, node_fixed, node_anchor_k,
                                     csr_offset, csr_neighbour, csr_spring, spring_dir,
                                     spring_ha, spring_hb, tet_y, nt_offset, nt_entry, table_z,
                                     table_x_max, contact_k, damp)
    K._close_tangent_pass(partial, nb, scal)


@ti.kernel
def tangent_apply_dev(p: nd, q: nd, x: nd, node_mass: nd, node_fixed: nd, node_anchor_k: nd,
                      csr_offset: nd, csr_neighbour: nd, csr_spring: nd, spring_dir: nd,
                      spring_ha: nd, spring_hb: nd, partial: nd, scal: nd, tet_nodes: nd,
                      tet_coef: nd, tet_y: nd, nt_offset: nd, nt_entry: nd, exact: ti.i32,
                      table_z: ti.f64, table_x_max: ti.f64, contact_k: ti.f64, damp: ti.f64):
    _tangent_pass_dev(p, q, x, node_mass, node_fixed, node_anchor_k, csr_offset, csr_neighbour,
                      csr_spring, spring_dir, spring_ha, spring_hb, partial, scal, tet_nodes,
                      tet_coef, tet_y, nt_offset, nt_entry, exact, table_z, table_x_max,
                      contact_k, damp)


def _make_cg_iterations(k: int):
    """``kernels._make_cg_iterations`` with the tets."""

    @ti.kernel
    def cg_iterations(p: nd, q: nd, x: nd, node_mass: nd, node_fixed: nd, node_anchor_k: nd,
                      csr_offset: nd, csr_neighbour: nd, csr_spring: nd, spring_dir: nd,
                      spring_ha: nd, spring_hb: nd, u: nd, r: nd, precond: nd, z: nd,
                      partial: nd, scal: nd, tet_nodes: nd, tet_coef: nd, tet_y: nd,
                      nt_offset: nd, nt_entry: nd, exact: ti.i32, table_z: ti.f64,
                      table_x_max: ti.f64, contact_k: ti.f64, damp: ti.f64):
        for _ in ti.static(range(k)):
            _tangent_pass_dev(p, q, x, node_mass, node_fixed, node_anchor_k, csr_offset,
                              csr_neighbour, csr_spring, spring_dir, spring_ha, spring_hb,
                              partial, scal, tet_nodes, tet_coef, tet_y, nt_offset, nt_entry,
                              exact, table_z, table_x_max, contact_k, damp)
            K._update_pass_dev(u, p, r, q, precond, z, partial, scal)

    return cg_iterations


cg_iteration_dev = _make_cg_iterations(1)
cg_iterations_dev = _make_cg_iterations(K.CG_UNROLL)


def node_tet_adjacency(tet_nodes: np.ndarray, node_count: int) -> tuple[np.ndarray, np.ndarray]:
    """(offsets (N + 1,), entries 4 t + a): the tets at each node and the node's corner in
    each, sorted by node then tet (the gathers' fixed order)."""
    tet_nodes = np.asarray(tet_nodes, dtype=np.int64)
    node = tet_nodes.ravel()
    entry = np.arange(node.size, dtype=np.int64)  # = 4 t + a
    order = np.lexsort((entry, node))
    offsets = np.zeros(node_count + 1, dtype=np.int32)
    np.add.at(offsets, node + 1, 1)
    return np.cumsum(offsets).astype(np.int32), entry[order].astype(np.int32)


class VolumeTerm:
    """The tets' device arrays and the launches of the volume term for one (model, state)."""

    def __init__(self, model, state):
        lat = model.lattice
        clay = model.config.clay
        self.state = state
        self.beta, self.onset = float(clay.volume_stiffness), float(clay.volume_onset)
        self.cell = float(lat.cell_size)
        t, n = lat.tet_count, model.node_count
        self.tet_nodes = ti.ndarray(ti.i32, shape=(t, 4))
        self.tet_nodes.from_numpy(np.ascontiguousarray(lat.tet_nodes, dtype=np.int32))
        self.tet_springs = ti.ndarray(ti.i32, shape=(t, 6))
        self.tet_springs.from_numpy(np.ascontiguousarray(lat.tet_springs, dtype=np.int32))
        self.tet_volume0 = ti.ndarray(ti.f64, shape=t)
        self.tet_volume0.from_numpy(np.ascontiguousarray(lat.tet_volume, dtype=np.float64))
        off, ent = node_tet_adjacency(lat.tet_nodes, n)
        self.nt_offset = ti.ndarray(ti.i32, shape=n + 1)
        self.nt_offset.from_numpy(off)
        self.nt_entry = ti.ndarray(ti.i32, shape=max(1, len(ent)))
        self.nt_entry.from_numpy(ent if len(ent) else np.zeros(1, np.int32))
        self.coef = ti.Vector.ndarray(2, ti.f64, shape=t)
        self.energy = ti.ndarray(ti.f64, shape=t)
        self.y = ti.Vector.ndarray(3, ti.f64, shape=(t, 4))
        self.force = ti.Vector.ndarray(3, ti.f64, shape=n)
        self.blocks = ti.Matrix.ndarray(3, 3, ti.f64, shape=n)
        self.partial = ti.ndarray(ti.f64, shape=((t + K.BLOCK - 1) // K.BLOCK * 2 + 2, 2))
        """block partial sums of the energy's reduction"""
        self.exact = 1
        """1: the tangent has the indefinite part (after ``geometry``); 0: the PSD one
        (after the solver's clamp)"""

    def geometry(self, x):
        d = self.state.dev
        tet_geometry(x, self.tet_nodes, self.tet_springs, self.tet_volume0, d["spring_alive"],
                     d["spring_k"], d["spring_ratio_a"], self.beta, self.onset, self.cell,
                     self.coef, self.energy)
        self.exact = 1

    def forces(self, x):
        tet_force(x, self.tet_nodes, self.coef, self.nt_offset, self.nt_entry, self.force)
        return self.force

    def diagonal_blocks(self, x):
        tet_blocks(x, self.tet_nodes, self.coef, self.nt_offset, self.nt_entry, self.blocks)
        return self.blocks

    def args(self):
        """The tets' arguments of the tangent kernels here."""
        return self.tet_nodes, self.coef, self.y, self.nt_offset, self.nt_entry, self.exact

    def energy_sum(self) -> float:
        """The tets' energy [erg] at the last ``geometry``."""
        return K.spring_energy_sum(self.energy, self.partial)
