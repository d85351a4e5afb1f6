"""Moisture in the clay: nonlinear diffusion through intact tets, evaporation from
exposed faces, implicit (backward Euler) steps in Taichi kernels (issue 8,
deliverable 1; docs/moisture.md derives and measures everything here).

Variable. ``w`` per lattice node, the normalised moisture: 1 = the clay as made,
0 = the shrink limit (where the paper's A reaches 0.89 and shrinkage stops).
Drying goes on below the shrink limit (pore water leaves without shrinkage) down
to the air-dry residual ``w_res < 0``, where evaporation stops. Water is counted
in "normalised water volume": ``water = sum_i M_i w_i`` with ``M_i`` the lumped
(row-sum) volume of node i [cm^3]; one unit of ``w`` in 1 cm^3 is the water the
clay loses between as-made and the shrink limit. Geometry is the rest
(reference) configuration: moisture lives on the material, not on the deformed
shape.

Equation. dw/dt = div(D(w) grad w) in intact material, with the evaporation
flux ``q = E g(w)`` [cm/s] out of every exposed face, zero flux elsewhere
(faces on the table, and faces between an intact and a broken tet unless the
caller marks them as exposed):

- ``D(w) = D_wet exp(-beta (1 - clip(w, w_res, 1)))`` [cm^2/s]. The exponential
  form is the usual approximation of moisture diffusivity in porous building
  materials (fired-clay brick among them: the Eindhoven NMR group's page,
  http://www.porousmedia.nl/nfcmr/Restop01.html, "commonly approximated by an
  exponential function"). Magnitude: effective moisture
  diffusivities of drying clay bodies of order 1e-9 to 1e-8 m^2/s (1e-5 to 1e-4
  cm^2/s), falling as the clay dries (Vasic, Radojevic, Grbavcic, J. Serb. Chem.
  Soc. 77 (2012) 523, and Chem. Eng. Process. 76 (2014) 33 compute such
  coefficients from clay-tile drying curves; the search tool found their
  abstracts, not their tables, so the numerical range is MODEL.md's, not read
  from the papers by us). The defaults (D_wet = 1e-4, beta = 1.3, so D = 2.7e-5
  at the shrink limit) lie in that range and were fitted to the paper's plate
  (demos/calibrate_moisture.py; the plate's A(t) bounds D from below only).
- ``g(w) = clip((w - w_res) / (w_crit - w_res), 0, 1)``: the constant-rate
  period (g = 1, the air limits the rate) while the surface is wetter than
  ``w_crit``, then a falling rate, zero at ``w_res``. Default ``w_crit = 0``: the
  constant-rate period lasts while the clay shrinks (Scherer, "Theory of
  drying", J. Am. Ceram. Soc. 73 (1990) 3: most shrinkage occurs during the
  constant-rate period).

Discretisation. Linear (P1) tets, lumped mass. The P1 stiffness of a tet has
off-diagonal entries ``-D_t V grad(phi_a) . grad(phi_b)`` on its 6 edges, which
are the lattice's springs: the global matrix is applied per spring as
``(K u)_i = sum_s c_s (u_i - u_j)`` with ``c_s = sum over the intact tets t
holding s of D_t g_ts``, ``g_ts = -V_t grad(phi_a) . grad(phi_b)``. On this
lattice every ``g_ts >= 0`` (0 on the three edges of a corner tet's hypotenuse
face), so the matrix is an M-matrix and the scheme keeps ``w`` in ``[w_res, 1]``
(discrete maximum principle). ``D_t = D(mean of the tet's 4 nodal w)``, zero for
a tet the caller masks off (broken): cracks are barriers. Evaporation is lumped
per node: ``a_i = sum over exposed faces holding i of area / 3``.

Step. Backward Euler, no stability limit: per Picard iteration k (D lagged at
the iterate w_k, evaporation linearised at w_k, i.e. Newton on that term)
``(M/dt + K(w_k) + E a g'(w_k)) w = M w_old / dt - E a (g(w_k) - g'(w_k) w_k)``,
solved by Jacobi-preconditioned CG for the correction from w_k; iterations stop
when the largest nodal change is below ``picard_tol``. A final diagonal sweep
``w += r / (M/dt + E a g')`` with the true residual r makes the residual's sum
vanish (the K part of any vector sums to zero), so the water balance
``sum M (w - w_old) = -dt sum E a (g(w_k) + g'(w_k) (w - w_k))`` holds to
round-off whatever the CG tolerance; the right-hand side is what
``evaporated`` books. Reductions are blocked and serial (``K.BLOCK``), no float
atomics: bit-reproducible on the CPU.
"""

import math
from dataclasses import dataclass

import numpy as np
import taichi as ti

from tacrack.physics.lattice import Lattice
from tacrack.physics.material import PAPER_CLAY, Clay
from tacrack.solvers import kernels as K

BLOCK = K.BLOCK
nd = ti.types.ndarray()
vec2 = ti.types.vector(2, ti.f64)
vec3 = ti.types.vector(3, ti.f64)

_TET_EDGE_LOCAL = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
"""local node pairs of ``Lattice.tet_springs[:, e]`` (the builder's order; checked)"""


@dataclass(frozen=True)
class MoistureParams:
    """Diffusivity law, evaporation and solver settings. Units: cm, s; w normalised.

    Defaults: calibrated on the paper's 10 x 2 x 0.4 cm plate (docs/moisture.md,
    demos/calibrate_moisture.py)."""

    diffusivity_wet: float = 1.0e-4
    """D_wet [cm^2/s]: D at w = 1 (top of the published 1e-5..1e-4 range for clay bodies)"""
    diffusivity_decay: float = 1.3
    """beta: D(w) = D_wet exp(-beta (1 - w)); fitted (D = 2.7e-5 cm^2/s at the shrink limit)"""
    evaporation_rate: float = 3.831e-6
    """E [cm/s]: constant-rate evaporation flux, in normalised water volume per area and
    time (fitted; about 1 mm of liquid water per day if the water lost down to the shrink
    limit is the 29.5 % volume shrinkage 1 - 0.89^3 of a saturated paste)"""
    critical_moisture: float = 0.0
    """w_crit: the surface evaporates at the full rate E while w >= w_crit"""
    residual_moisture: float = -0.75
    """w_res < w_crit: air-dry moisture, where evaporation stops and the floor of D(w)
    (unmeasured for the paper's clay; the plate's fit does not depend on it)"""
    initial_moisture: float = 1.0
    shrinkage_curve: str = "linear"
    """A against w (``shrink_ratio``): 'linear' or 'paper'"""
    picard_tol: float = 1e-6
    """Picard iterations stop when max |w_{k+1} - w_k| <= picard_tol"""
    max_picard: int = 30
    cg_rtol: float = 1e-9
    """CG stops when ||r||_2 <= cg_rtol ||rhs||_2"""
    max_cg: int = 2000

    def __post_init__(self):
        checks = [
            (self.diffusivity_wet > 0 and math.isfinite(self.diffusivity_wet), "diffusivity_wet must be > 0"),
            (self.diffusivity_decay >= 0 and math.isfinite(self.diffusivity_decay), "diffusivity_decay must be >= 0"),
            (self.evaporation_rate >= 0 and math.isfinite(self.evaporation_rate), "evaporation_rate must be >= 0"),
            (self.residual_moisture < self.critical_moisture, "residual_moisture must be below critical_moisture"),
            (self.residual_moisture <= self.initial_moisture, "initial_moisture must not be below residual_moisture"),
            (self.picard_tol > 0 and self.cg_rtol > 0, "tolerances must be > 0"),
            (self.max_picard >= 1 and self.max_cg >= 1, "iteration limits must be >= 1"),
            (self.shrinkage_curve in SHRINKAGE_CURVES,
             f"shrinkage_curve must be one of {', '.join(SHRINKAGE_CURVES)}"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ValueError(f"MoistureParams: {msg}")

    def diffusivity(self, w):
        """D(w) [cm^2/s] (numpy; the kernels use the same formula)."""
        wc = np.clip(np.asarray(w, dtype=np.float64), self.residual_moisture, 1.0)
        return self.diffusivity_wet * np.exp(-self.diffusivity_decay * (1.0 - wc))

    def evaporation_factor(self, w):
        """g(w): 1 while the surface is wet (w >= w_crit), falling linearly to 0 at w_res."""
        x = (np.asarray(w, dtype=np.float64) - self.residual_moisture) / (
            self.critical_moisture - self.residual_moisture)
        return np.clip(x, 0.0, 1.0)


SHRINKAGE_CURVES = ("linear", "paper")
"""the ``curve`` names; a name's index is the kernels' curve flag"""


def shrink_ratio(w, clay: Clay = PAPER_CLAY, curve: str = "linear"):
    """A(w), the free shrink ratio of clay at moisture w (MODEL.md section 10), none below
    the shrink limit (A_lim = clay.shrink_limit, 0.89) nor above the as-made A_0 (the
    cubic's constant, 1.0):
    - 'linear': A = A_lim + (A_0 - A_lim) clip(w, 0, 1), shrinkage linear in the water lost;
    - 'paper': the paper's A(t) at t = (1 - clip(w, 0, 1)) t_lim, t_lim the hour its cubic
      reaches the shrink limit (21.03 h): the plate's measured curve read against the water
      lost, the plate having dried at a constant rate (docs/moisture.md, 'The shrinkage
      curve')."""
    wc = np.clip(np.asarray(w, dtype=np.float64), 0.0, 1.0)
    if curve == "paper":
        return clay.shrink_ratio((1.0 - wc) * clay.limit_time())
    if curve != "linear":
        raise ValueError(f"unknown shrinkage curve {curve!r}; choose one of {', '.join(SHRINKAGE_CURVES)}")
    a0 = clay.shrink_coefficients[3]
    return clay.shrink_limit + (a0 - clay.shrink_limit) * wc


shrink_ratio_func = K._moisture_shrink_ratio
"""A(w) of ``shrink_ratio`` inside kernels: (w, a_wet, limit, curve 0/1, a3, a2, a1, t_lim)"""


def exposed_face_mask(lattice: Lattice, tet_intact: np.ndarray | None = None,
                      sealed: np.ndarray | None = None) -> np.ndarray:
    """Faces that evaporate: faces of an intact tet that no other intact tet shares
    (outer surface and crack walls), less the ``sealed`` ones (bool per face, e.g.
    ``base_face_mask``). The same definition as SurfaceState's exposed triangles."""
    intact = (np.ones(lattice.tet_count, dtype=bool) if tet_intact is None
              else np.asarray(tet_intact, dtype=bool))
    count = np.bincount(lattice.tet_faces[intact].ravel(), minlength=lattice.face_count)
    mask = count == 1
    if sealed is not None:
        mask &= ~np.asarray(sealed, dtype=bool)
    return mask


def plane_face_mask(lattice: Lattice, axis: int, value: float) -> np.ndarray:
    """Faces whose three nodes lie on the plane ``x[axis] = value`` (rest positions);
    ``plane_face_mask(lat, 2, 0.0)`` is the base on the table."""
    x = lattice.node_position[lattice.face_nodes, axis]
    tol = 1e-9 * max(1.0, abs(value)) + 1e-9 * lattice.cell_size
    return np.all(np.abs(x - value) <= tol, axis=1)


# --------------------------------------------------------------------------------------
# kernels
# --------------------------------------------------------------------------------------

@ti.func
def _diffusivity(w, d_wet, beta, w_res):
    return d_wet * ti.exp(-beta * (1.0 - ti.min(ti.max(w, w_res), 1.0)))


@ti.func
def _evap_factor(w, w_crit, w_res):
    """(g, dg/dw) of the evaporation factor."""
    x = (w - w_res) / (w_crit - w_res)
    g = 0.0
    dg = 0.0
    if x >= 1.0:
        g = 1.0
    elif x > 0.0:
        g = x
        dg = 1.0 / (w_crit - w_res)
    return ti.Vector([g, dg])


@ti.kernel
def _tet_diffusivity(w: nd, tet_nodes: nd, tet_conducting: nd, tet_d: nd,
                     d_wet: ti.f64, beta: ti.f64, w_res: ti.f64):
    for t in tet_d:
        d = 0.0
        if tet_conducting[t] != 0:
            wm = 0.25 * (w[tet_nodes[t, 0]] + w[tet_nodes[t, 1]] + w[tet_nodes[t, 2]] + w[tet_nodes[t, 3]])
            d = _diffusivity(wm, d_wet, beta, w_res)
        tet_d[t] = d


@ti.kernel
def _conductance(st_offset: nd, st_entry: nd, tet_geom: nd, tet_d: nd, cond: nd):
    """c_s = sum over the tets holding spring s of D_t g_ts (fixed order)."""
    for s in cond:
        c = 0.0
        for e in range(st_offset[s], st_offset[s + 1]):
            k = st_entry[e]
            c += tet_d[k // 6] * tet_geom[k]
        cond[s] = c


@ti.kernel
def _node_area(nf_offset: nd, nf_face: nd, face_area: nd, face_evap: nd, node_area: nd):
    """a_i = sum over the exposed faces holding node i of weight x area / 3 (fixed order;
    the weight is 1 on a face open to the air, less on a crack wall that the air reaches
    only through a narrow gap: ``narrow_crack_factor``)."""
    for i in node_area:
        a = 0.0
        for e in range(nf_offset[i], nf_offset[i + 1]):
            f = nf_face[e]
            wt = face_evap[f]
            if wt == 1.0:  # the outer surface: the same sum as without weights, bit for bit
                a += face_area[f] / 3.0
            elif wt > 0.0:
                a += wt * (face_area[f] / 3.0)
        node_area[i] = a


@ti.kernel
def _linearise(w: nd, w_old: nd, node_mass: nd, node_area: nd, csr_offset: nd,
               csr_neighbour: nd, csr_spring: nd, cond: nd, diag: nd, rhs: nd, flux_q: nd,
               flux_dq: nd, precond: nd, r: nd, z: nd, p: nd, delta: nd, partial: nd,
               inv_dt: ti.f64, e_rate: ti.f64, w_crit: ti.f64, w_res: ti.f64) -> vec3:
    """Assemble the linearised system at the iterate w (diagonal, right-hand side,
    Jacobi preconditioner), start CG on the correction: r = rhs - A w, z = P r, p = z,
    delta = 0. Returns (r . z, rhs . rhs, r . r)."""
    n = w.shape[0]
    nb = (n + BLOCK - 1) // BLOCK
    for blk in range(nb):
        s_rz = 0.0
        s_bb = 0.0
        s_rr = 0.0
        for i in range(blk * BLOCK, ti.min(n, blk * BLOCK + BLOCK)):
            wi = w[i]
            gd = _evap_factor(wi, w_crit, w_res)
            q = e_rate * node_area[i] * gd[0]
            dq = e_rate * node_area[i] * gd[1]
            m_dt = node_mass[i] * inv_dt
            d = m_dt + dq
            b = m_dt * w_old[i] - (q - dq * wi)
            kdiag = 0.0
            kw = 0.0
            for e in range(csr_offset[i], csr_offset[i + 1]):
                c = cond[csr_spring[e]]
                kdiag += c
                kw += c * (wi - w[csr_neighbour[e]])
            ri = b - (d * wi + kw)
            pre = 1.0 / (d + kdiag)
            zi = pre * ri
            diag[i] = d
            rhs[i] = b
            flux_q[i] = q
            flux_dq[i] = dq
            precond[i] = pre
            r[i] = ri
            z[i] = zi
            p[i] = zi
            delta[i] = 0.0
            s_rz += ri * zi
            s_bb += b * b
            s_rr += ri * ri
        partial[blk, 0] = s_rz
        partial[blk, 1] = s_bb
        partial[blk, 2] = s_rr
    return ti.Vector([K._block_sum(partial, nb, 0), K._block_sum(partial, nb, 1),
                      K._block_sum(partial, nb, 2)])


@ti.kernel
def _apply(u: nd, out: nd, diag: nd, csr_offset: nd, csr_neighbour: nd, csr_spring: nd,
           cond: nd, partial: nd) -> ti.f64:
    """out = A u = diag u + K u (gathered per node); returns u . out."""
    n = u.shape[0]
    nb = (n + BLOCK - 1) // BLOCK
    for blk in range(nb):
        acc = 0.0
        for i in range(blk * BLOCK, ti.min(n, blk * BLOCK + BLOCK)):
            ui = u[i]
            y = diag[i] * ui
            for e in range(csr_offset[i], csr_offset[i + 1]):
                y += cond[csr_spring[e]] * (ui - u[csr_neighbour[e]])
            out[i] = y
            acc += ui * y
        partial[blk, 0] = acc
    return K._block_sum(partial, nb, 0)


@ti.kernel
def _cg_update(alpha: ti.f64, rz_old: ti.f64, delta: nd, p: nd, r: nd, q: nd, precond: nd,
               z: nd, partial: nd) -> vec2:
    """delta += alpha p; r -= alpha q; z = P r; p = z + (r.z / rz_old) p. Returns (r.z, r.r)."""
    n = r.shape[0]
    nb = (n + BLOCK - 1) // BLOCK
    for blk in range(nb):
        s_rz = 0.0
        s_rr = 0.0
        for i in range(blk * BLOCK, ti.min(n, blk * BLOCK + BLOCK)):
            delta[i] += alpha * p[i]
            ri = r[i] - alpha * q[i]
            r[i] = ri
            zi = precond[i] * ri
            z[i] = zi
            s_rz += ri * zi
            s_rr += ri * ri
        partial[blk, 0] = s_rz
        partial[blk, 1] = s_rr
    out = ti.Vector([K._block_sum(partial, nb, 0), K._block_sum(partial, nb, 1)])
    partial[nb, 0] = out[0] / rz_old
    for i in z:
        p[i] = z[i] + partial[nb, 0] * p[i]
    return out


@ti.kernel
def _finish(w: nd, w_tmp: nd, delta: nd, diag: nd, rhs: nd, csr_offset: nd, csr_neighbour: nd,
            csr_spring: nd, cond: nd, flux_q: nd, flux_dq: nd, partial: nd) -> vec2:
    """w_tmp = w + delta; then the mass-conserving sweep w_new = w_tmp + r / diag with the
    true residual r = rhs - A w_tmp; books the linearised flux at w_new. w becomes w_new.
    Returns (sum_i flux_i [cm^3/s], max_i |w_new - w|)."""
    n = w.shape[0]
    nb = (n + BLOCK - 1) // BLOCK
    for i in w:
        w_tmp[i] = w[i] + delta[i]
    for blk in range(nb):
        s_flux = 0.0
        s_max = 0.0
        for i in range(blk * BLOCK, ti.min(n, blk * BLOCK + BLOCK)):
            ui = w_tmp[i]
            y = diag[i] * ui
            for e in range(csr_offset[i], csr_offset[i + 1]):
                y += cond[csr_spring[e]] * (ui - w_tmp[csr_neighbour[e]])
            wn = ui + (rhs[i] - y) / diag[i]
            delta[i] = wn
            s_flux += flux_q[i] + flux_dq[i] * (wn - w[i])
            s_max = ti.max(s_max, ti.abs(wn - w[i]))
        partial[blk, 0] = s_flux
        partial[blk, 1] = s_max
    out = ti.Vector([K._block_sum(partial, nb, 0), K._block_max(partial, nb, 1)])
    for i in w:
        w[i] = delta[i]
    return out


@ti.kernel
def _copy(src: nd, dst: nd):
    for i in src:
        dst[i] = src[i]


@ti.kernel
def _fill(dst: nd, value: ti.f64):
    for i in dst:
        dst[i] = value


@ti.kernel
def _water(w: nd, node_mass: nd, partial: nd) -> vec2:
    """(sum M_i w_i, sum M_i |w_i|)."""
    n = w.shape[0]
    nb = (n + BLOCK - 1) // BLOCK
    for blk in range(nb):
        acc = 0.0
        acc_abs = 0.0
        for i in range(blk * BLOCK, ti.min(n, blk * BLOCK + BLOCK)):
            acc += node_mass[i] * w[i]
            acc_abs += node_mass[i] * ti.abs(w[i])
        partial[blk, 0] = acc
        partial[blk, 1] = acc_abs
    return ti.Vector([K._block_sum(partial, nb, 0), K._block_sum(partial, nb, 1)])


@ti.kernel
def spring_moisture_kernel(w: nd, spring_nodes: nd, out: nd):
    """out[s] = mean of the moisture of spring s's two nodes."""
    for s in out:
        out[s] = 0.5 * (w[spring_nodes[s, 0]] + w[spring_nodes[s, 1]])


@ti.kernel
def spring_shrink_ratio_kernel(w: nd, spring_nodes: nd, out: nd, a0: ti.f64, limit: ti.f64,
                               curve: ti.i32, a3: ti.f64, a2: ti.f64, a1: ti.f64, t_lim: ti.f64):
    """out[s] = A(mean moisture of spring s's two nodes)."""
    for s in out:
        out[s] = shrink_ratio_func(0.5 * (w[spring_nodes[s, 0]] + w[spring_nodes[s, 1]]), a0, limit,
                                   curve, a3, a2, a1, t_lim)


# --------------------------------------------------------------------------------------
# the field
# --------------------------------------------------------------------------------------

def tet_edge_geometry(lattice: Lattice) -> np.ndarray:
    """g_te = -V_t grad(phi_a) . grad(phi_b) for the 6 edges of every tet, in the order
    of ``lattice.tet_springs`` [cm]; shape (T, 6)."""
    x = lattice.node_position[lattice.tet_nodes]  # (T, 4, 3)
    jac = x[:, 1:, :] - x[:, :1, :]  # rows = edge vectors from node 0
    ginv = np.linalg.inv(jac)  # grad phi_k (k = 1..3) = column k-1
    grads = np.empty((lattice.tet_count, 4, 3))
    grads[:, 1:, :] = np.transpose(ginv, (0, 2, 1))
    grads[:, 0, :] = -grads[:, 1:, :].sum(axis=1)
    a, b = _TET_EDGE_LOCAL[:, 0], _TET_EDGE_LOCAL[:, 1]
    dots = np.einsum("tek,tek->te", grads[:, a, :], grads[:, b, :])
    vol = np.abs(np.linalg.det(jac)) / 6.0
    return -vol[:, None] * dots


def surface_distance(lattice: Lattice, exposed: np.ndarray, sources: np.ndarray,
                     edges: np.ndarray) -> np.ndarray:
    """Shortest distance [cm, rest geometry] from the ``sources`` nodes to every node,
    along the springs ``edges`` (indices) whose two ends are ``exposed`` nodes: how far
    inside a crack a wall node lies, measured along the crack's walls from the surface it
    opens on. inf where no such path reaches (a void sealed from the air). Bellman-Ford
    sweeps in numpy (each sweep relaxes every edge both ways; as many sweeps as the
    longest path has springs)."""
    sn = lattice.spring_nodes[edges]
    keep = exposed[sn[:, 0]] & exposed[sn[:, 1]]
    a, b = sn[keep, 0], sn[keep, 1]
    length = lattice.spring_rest_length[edges][keep]
    d = np.where(sources & exposed, 0.0, np.inf)
    while True:
        new = d.copy()
        np.minimum.at(new, b, d[a] + length)
        np.minimum.at(new, a, d[b] + length)
        if np.array_equal(new, d):
            return d
        d = new


def narrow_crack_factor(depth: np.ndarray, opening: np.ndarray, boundary_layer: float) -> np.ndarray:
    """Share of the full evaporation rate E that a crack wall gets at ``depth`` z [cm]
    below the crack's mouth where the crack is ``opening`` delta [cm] wide: exp(-z /
    lambda), lambda = sqrt(delta l / 2), l = ``boundary_layer`` [cm]. The fin solution for
    vapour in a deep slot (docs/moisture.md, 'Narrow cracks'): the outer surface loses
    E = D_v dc / l through a still-air layer of thickness l; in a slot of width delta
    whose walls see that same resistance, the vapour concentration c(z) obeys
    D_v delta c'' = 2 D_v (c - c_sat) / l, so the wall flux falls as exp(-z / lambda).
    1 at the mouth (z = 0); 0 where the crack is closed (delta = 0) below it, and where no
    path reaches the air (z = inf). ``boundary_layer`` 0 or less: 1 everywhere (every wall
    evaporates at the full rate)."""
    z = np.asarray(depth, dtype=np.float64)
    if boundary_layer <= 0.0:
        return np.ones_like(z)
    lam = np.sqrt(np.maximum(np.asarray(opening, dtype=np.float64), 0.0) * boundary_layer / 2.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.exp(-z / lam)
    return np.where(z <= 0.0, 1.0, np.where(lam > 0.0, np.nan_to_num(f, nan=0.0), 0.0))


class MoistureField:
    """Normalised moisture per node of a lattice, stepped implicitly.

    Device arrays are allocated once here; ``step`` allocates nothing. All masks
    start as: every tet conducts, every boundary face evaporates (call
    ``set_evaporating_faces`` to seal the base)."""

    def __init__(self, lattice: Lattice, params: MoistureParams | None = None, *, w=None):
        """``w``: a caller's f64 (N,) ndarray to hold the moisture (the simulation's state
        field ``node_moisture``); default: one of its own. It is set to the initial moisture."""
        self.lattice = lattice
        self.params = params or MoistureParams()
        lat = lattice
        n, t, s, f = lat.node_count, lat.tet_count, lat.spring_count, lat.face_count
        if t == 0:
            raise ValueError("MoistureField needs a lattice with tets")
        # the builder's edge order, relied on by tet_edge_geometry
        pairs = np.sort(lat.tet_nodes[:, _TET_EDGE_LOCAL], axis=2)
        if not np.array_equal(lat.spring_nodes[lat.tet_springs], pairs):
            raise ValueError("lattice.tet_springs is not in the (01, 02, 03, 12, 13, 23) edge order")
        geom = tet_edge_geometry(lat)
        self.tet_edge_geometry = geom
        mass = np.zeros(n)
        np.add.at(mass, lat.tet_nodes.ravel(), np.repeat(lat.tet_volume / 4.0, 4))
        self.node_volume = mass
        """lumped volume M_i [cm^3] (all tets, broken or not: the material stays)"""
        # spring -> (tet * 6 + local edge), sorted by spring, then tet
        flat_spring = lat.tet_springs.ravel()
        order = np.argsort(flat_spring, kind="stable")
        st_offset = np.zeros(s + 1, dtype=np.int32)
        np.cumsum(np.bincount(flat_spring, minlength=s), out=st_offset[1:])
        csr_offset, csr_neighbour, csr_spring = lat.node_springs_csr()
        # node -> faces
        fn = lat.face_nodes.ravel()
        forder = np.argsort(fn, kind="stable")
        nf_offset = np.zeros(n + 1, dtype=np.int32)
        np.cumsum(np.bincount(fn, minlength=n), out=nf_offset[1:])
        nf_face = np.repeat(np.arange(f, dtype=np.int32), 3)[forder]
        xf = lat.node_position[lat.face_nodes]
        self.face_area = 0.5 * np.linalg.norm(np.cross(xf[:, 1] - xf[:, 0], xf[:, 2] - xf[:, 0]), axis=1)

        def arr(a, dtype):
            out = ti.ndarray(dtype, shape=a.shape)
            out.from_numpy(np.ascontiguousarray(a))
            return out

        def zeros(shape, dtype=ti.f64):
            return ti.ndarray(dtype, shape=shape)

        self._tet_nodes = arr(lat.tet_nodes.astype(np.int32), ti.i32)
        self._tet_geom = arr(geom.ravel(), ti.f64)
        self._st_offset = arr(st_offset, ti.i32)
        self._st_entry = arr(order.astype(np.int32), ti.i32)
        self._csr_offset = arr(csr_offset.astype(np.int32), ti.i32)
        self._csr_neighbour = arr(csr_neighbour.astype(np.int32), ti.i32)
        self._csr_spring = arr(csr_spring.astype(np.int32), ti.i32)
        self._nf_offset = arr(nf_offset, ti.i32)
        self._nf_face = arr(nf_face, ti.i32)
        self._face_area = arr(self.face_area, ti.f64)
        self._node_mass = arr(mass, ti.f64)
        self._tet_conducting = zeros((t,), ti.i32)
        self._face_evap = zeros((f,))
        self._node_area = zeros((n,))
        self._tet_d = zeros((t,))
        self._cond = zeros((s,))
        self.w = zeros((n,)) if w is None else w
        """moisture per node (ti.ndarray f64 (N,)); callers may read it in kernels"""
        self._w_old, self._w_tmp, self._delta = zeros((n,)), zeros((n,)), zeros((n,))
        self._diag, self._rhs, self._q, self._dq = zeros((n,)), zeros((n,)), zeros((n,)), zeros((n,))
        self._pre, self._r, self._z, self._p, self._ap = (zeros((n,)) for _ in range(5))
        nb = (max(n, s, t) + BLOCK - 1) // BLOCK
        self._partial = zeros((nb + 1, 3))
        self.evaporated = 0.0
        """cumulative evaporated water [cm^3 of normalised water], as booked by the solved system"""
        self.time = 0.0
        """seconds stepped so far"""
        self.set_conducting_tets(np.ones(t, dtype=bool))
        self.set_evaporating_faces(lat.face_tet_count == 1)
        _fill(self.w, float(self.params.initial_moisture))

    # --- masks ------------------------------------------------------------------------
    def set_conducting_tets(self, mask) -> None:
        """Bool per tet: True where moisture diffuses (intact tets)."""
        m = np.asarray(mask, dtype=bool)
        if m.shape != (self.lattice.tet_count,):
            raise ValueError(f"tet mask needs shape ({self.lattice.tet_count},), got {m.shape}")
        self._tet_conducting.from_numpy(m.astype(np.int32))

    def set_evaporating_faces(self, mask, weight=None) -> None:
        """Bool per face: True for faces that evaporate (outer surface and crack walls, not
        the faces on the table). ``weight`` (optional, per face, in [0, 1]): the share of the
        full rate E an evaporating face gets (``narrow_crack_factor``; default 1)."""
        m = np.asarray(mask, dtype=bool)
        if m.shape != (self.lattice.face_count,):
            raise ValueError(f"face mask needs shape ({self.lattice.face_count},), got {m.shape}")
        wt = m.astype(np.float64)
        if weight is not None:
            w = np.asarray(weight, dtype=np.float64)
            if w.shape != m.shape or not np.all((w >= 0.0) & (w <= 1.0)):
                raise ValueError(f"face weights need shape {m.shape} and values in [0, 1]")
            wt *= w
        self._face_evap.from_numpy(wt)
        _node_area(self._nf_offset, self._nf_face, self._face_area, self._face_evap, self._node_area)

    def evaporating_area(self) -> float:
        """Total area of the evaporating faces [cm^2] (sum of the nodal shares a_i)."""
        return float(self._node_area.to_numpy().sum())

    # --- state ------------------------------------------------------------------------
    def set_moisture(self, w) -> None:
        w = np.asarray(w, dtype=np.float64)
        if w.shape == ():
            _fill(self.w, float(w))
        else:
            self.w.from_numpy(np.ascontiguousarray(w))

    def to_numpy(self) -> np.ndarray:
        return self.w.to_numpy()

    def water(self) -> float:
        """Total water sum_i M_i w_i [cm^3 of normalised water]."""
        return float(_water(self.w, self._node_mass, self._partial)[0])

    def water_abs(self) -> float:
        """sum_i M_i |w_i|: the scale of the round-off in ``water``."""
        return float(_water(self.w, self._node_mass, self._partial)[1])

    def mean_shrink_ratio(self, clay: Clay = PAPER_CLAY) -> float:
        """Volume-weighted (lumped) mean of A(w) over the nodes."""
        a = shrink_ratio(self.to_numpy(), clay, self.params.shrinkage_curve)
        return float(np.dot(self.node_volume, a) / self.node_volume.sum())

    def spring_moisture(self, spring_nodes, out) -> None:
        """out[s] = mean w of spring s's two nodes (ti.ndarray int32 (S, 2), f64 (S,))."""
        spring_moisture_kernel(self.w, spring_nodes, out)

    def spring_shrink_ratio(self, spring_nodes, out, clay: Clay = PAPER_CLAY) -> None:
        """out[s] = A(mean w of spring s's two nodes)."""
        a3, a2, a1, a0 = (float(c) for c in clay.shrink_coefficients)
        spring_shrink_ratio_kernel(self.w, spring_nodes, out, a0, float(clay.shrink_limit),
                                   SHRINKAGE_CURVES.index(self.params.shrinkage_curve), a3, a2, a1,
                                   float(clay.limit_time()))

    # --- stepping ---------------------------------------------------------------------
    def step(self, dt: float) -> dict:
        """Advance by ``dt`` seconds (backward Euler). Returns a dict: evaporated (this
        step), picard (iterations), cg (total CG iterations), change (last Picard change),
        converged (Picard), cg_converged (every solve reached its tolerance)."""
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"moisture step needs dt > 0 seconds, got {dt}")
        p = self.params
        inv_dt = 1.0 / dt
        _copy(self.w, self._w_old)
        cg_total = 0
        cg_ok = True
        converged = False
        flux = 0.0
        change = math.inf
        it = 0
        for it in range(1, p.max_picard + 1):
            _tet_diffusivity(self.w, self._tet_nodes, self._tet_conducting, self._tet_d,
                             p.diffusivity_wet, p.diffusivity_decay, p.residual_moisture)
            _conductance(self._st_offset, self._st_entry, self._tet_geom, self._tet_d, self._cond)
            rz, bb, rr = _linearise(self.w, self._w_old, self._node_mass, self._node_area,
                                    self._csr_offset, self._csr_neighbour, self._csr_spring,
                                    self._cond, self._diag, self._rhs, self._q, self._dq, self._pre,
                                    self._r, self._z, self._p, self._delta, self._partial,
                                    inv_dt, p.evaporation_rate, p.critical_moisture,
                                    p.residual_moisture)
            tol2 = p.cg_rtol * p.cg_rtol * bb
            k = 0
            while rr > tol2 and k < p.max_cg:
                pq = _apply(self._p, self._ap, self._diag, self._csr_offset, self._csr_neighbour,
                            self._csr_spring, self._cond, self._partial)
                if not pq > 0.0:
                    break
                rz_new, rr = _cg_update(rz / pq, rz, self._delta, self._p, self._r, self._ap,
                                        self._pre, self._z, self._partial)
                rz = rz_new
                k += 1
            cg_total += k
            cg_ok = cg_ok and rr <= tol2
            flux, change = _finish(self.w, self._w_tmp, self._delta, self._diag, self._rhs,
                                   self._csr_offset, self._csr_neighbour, self._csr_spring,
                                   self._cond, self._q, self._dq, self._partial)
            if not math.isfinite(change):
                raise FloatingPointError("moisture step produced a non-finite value")
            if change <= p.picard_tol:
                converged = True
                break
        evaporated = dt * flux
        self.evaporated += evaporated
        self.time += dt
        return {"evaporated": float(evaporated), "picard": it, "cg": cg_total,
                "change": float(change), "converged": converged, "cg_converged": bool(cg_ok)}
