"""Taichi kernels of the spring lattice: geometry, forces, tangent, CG, drying, explicit steps.

Module-level kernels over ``ti.ndarray`` arguments: each compiles once per
argument dtype/shape rank and then takes any lattice size for a few ms, so many
small scenes (the test suite) do not recompile. Kernels read no Python globals
except the constants below, allocate nothing and are deterministic on the CPU:
forces are gathered per node through a CSR adjacency in a fixed order (no float
atomics), and every reduction sums fixed blocks serially, then the block sums
serially.

Conventions: ``spring_nodes[s] = (a, b)``; ``spring_dir[s]`` is the unit vector
from a to b; ``spring_tension[s] = k (l - L)`` (positive in tension) pulls a
towards b. ``node_force`` is the net force = minus the energy gradient; fixed
nodes have zero force and zero tangent rows. ``node_fixed`` is a bit mask of held
components (1 = x, 2 = y, 4 = z; 7 = fully held, e.g. glued to the table).
"""

import taichi as ti

BLOCK = 16
"""entries per block in deterministic reductions: small blocks give the CPU backend
enough parallel tasks to balance (512 ran the tangent product at half the speed)"""

nd = ti.types.ndarray()
vec2 = ti.types.vector(2, ti.f64)
vec3 = ti.types.vector(3, ti.f64)
mat3 = ti.types.matrix(3, 3, ti.f64)


def _dtype(arr):
    """(scalar dtype of a kernel's ndarray argument,), read at compile time (``_stored``)."""
    t = arr.get_type().element_type
    return (t.element_type() if hasattr(t, "element_type") else t,)


ENTRY_WIDTH = 4
"""numbers per CSR entry of the per-entry tangent (``solver.tangent_layout = 'entry'``):
w = sqrt(hb) d and ha (``entry_tangent``)"""


def _per_entry(arr):
    """Whether a tangent-coefficient argument is the per-CSR-entry layout (elements of
    ``ENTRY_WIDTH``: sqrt(hb) d, ha; ``Mechanics.entry_tangent``) rather than the springs'
    directions (elements of 3), read at compile time (``_row``)."""
    t = arr.get_type().element_type
    return tuple(t.shape()) == (ENTRY_WIDTH,) if hasattr(t, "shape") else False


@ti.func
def _stored(arr: ti.template(), v):
    """v cast to the scalar type of ``arr``, for a store into it: an f32 array
    (``solver.tangent_precision``) takes f64 values without Taichi's precision warning."""
    return ti.cast(v, ti.static(_dtype(arr))[0])


@ti.func
def _shrink_ratio(age, a3, a2, a1, limit, t_limit):
    a = 1.0
    if age >= t_limit:
        a = limit
    elif age > 0.0:
        a = ti.max(((a3 * age + a2) * age + a1) * age + 1.0, limit)
    return a


@ti.func
def _skin_ratio(f, age, a3, a2, a1, limit, t_limit):
    """A of a spring weighing f in the skin (drying.skin_depth), dried for ``age`` hours:
    1 - f (1 - A(age)); A(age) itself at f = 1 (the paper's bits at S = h / 2), 1 at f = 0."""
    a = 1.0
    if f >= 1.0:
        a = _shrink_ratio(age, a3, a2, a1, limit, t_limit)
    elif f > 0.0:
        a = 1.0 - f * (1.0 - _shrink_ratio(age, a3, a2, a1, limit, t_limit))
    return a


@ti.func
def _moisture_shrink_ratio(w, a_wet, limit, curve, a3, a2, a1, t_limit):
    """A(w) of the diffusion model (tacrack.physics.moisture.shrink_ratio): ``curve`` 0 the
    linear law limit + (a_wet - limit) clip(w, 0, 1), 1 the paper's A(t) at the time
    (1 - clip(w, 0, 1)) t_limit of drying at a constant rate."""
    wc = ti.min(ti.max(w, 0.0), 1.0)
    a = limit + (a_wet - limit) * wc
    if curve != 0:
        a = _shrink_ratio((1.0 - wc) * t_limit, a3, a2, a1, limit, t_limit)
    return a


@ti.kernel
def scatter(dst: nd, idx: nd, val: nd):
    """dst[idx[i]] = val[i] (``State.sync`` of a host field changed at a few entries)."""
    for i in idx:
        dst[idx[i]] = val[i]


@ti.kernel
def dry_springs(spring_nodes: nd, x: nd, spring_alive: nd, spring_surface: nd,
                spring_exposed_time: nd, spring_rest0: nd, spring_spread: nd,
                spring_weight: nd, spring_ratio_a: nd, spring_k: nd, spring_rest: nd, spring_threshold: nd,
                t_now: ti.f64, a3: ti.f64, a2: ti.f64, a1: ti.f64, limit: ti.f64,
                t_limit: ti.f64, k_base: ti.f64, k_slope: ti.f64, k_offset: ti.f64,
                c_scale: ti.f64, c_width: ti.f64, c_offset: ti.f64, c_gain: ti.f64,
                h_scale: ti.f64, incremental: ti.i32, moisture: nd, use_moisture: ti.i32,
                a_wet: ti.f64, curve: ti.i32, skin: nd, skin2: nd, exposed_time2: nd,
                use_skin: ti.i32):
    """Drying update of every spring at drying hour ``t_now`` (MODEL.md section 4).

    The surface model (``use_moisture`` = 0): surface springs take A from their own
    clock (t_now - exposed time), interior springs keep A = 1. The diffusion model
    (``use_moisture`` = 1): every spring takes A from the mean moisture w of its two
    nodes, A = limit + (a_wet - limit) clip(w, 0, 1) (``curve`` = 0: shrinkage linear in the
    water lost, none below the shrink limit) or the paper's A(t) at t = (1 - clip(w, 0, 1))
    t_limit (``curve`` = 1; tacrack.physics.moisture.shrink_ratio). ``incremental`` = 1 keeps each spring's force continuous
    when its stiffness changes before applying the new shrinkage (MODEL.md
    section 9); 0 sets L = L0 A and k = K(A) (the paper read literally). ``c_gain``
    scales the critical strain C - 1 (the threshold regularisation; 1 = the paper's)."""
    for s in spring_alive:
        if spring_alive[s] != 0:
            a_old = spring_ratio_a[s]
            a_new = 1.0
            if use_moisture != 0:
                w = 0.5 * (moisture[spring_nodes[s, 0]] + moisture[spring_nodes[s, 1]])
                a_new = _moisture_shrink_ratio(w, a_wet, limit, curve, a3, a2, a1, t_limit)
            elif use_skin != 0:
                a_new = ti.min(
                    _skin_ratio(skin[s], t_now - spring_exposed_time[s], a3, a2, a1, limit, t_limit),
                    _skin_ratio(skin2[s], t_now - exposed_time2[s], a3, a2, a1, limit, t_limit))
            elif spring_surface[s] != 0:
                a_new = _shrink_ratio(t_now - spring_exposed_time[s], a3, a2, a1, limit, t_limit)
            a_new = ti.min(a_new, a_old)  # A never rises again
            k_old = spring_k[s]
            k_new = k_base * (k_slope * a_new + k_offset) * h_scale * spring_weight[s]
            if incremental != 0:
                i, j = spring_nodes[s, 0], spring_nodes[s, 1]
                length = (x[j] - x[i]).norm()
                rest_tmp = length - (k_old / k_new) * (length - spring_rest[s])
                spring_rest[s] = rest_tmp * (a_new / a_old)
            else:
                spring_rest[s] = spring_rest0[s] * a_new
            spring_k[s] = k_new
            spring_ratio_a[s] = a_new
            c = c_scale * ti.exp((a_new - limit) / c_width) + c_offset
            spring_threshold[s] = 1.0 + (c - 1.0) * (1.0 + spring_spread[s]) * c_gain


@ti.kernel
def spring_geometry(x: nd, spring_nodes: nd, spring_alive: nd, spring_breakable: nd, spring_k: nd,
                    spring_rest: nd, spring_rest0: nd, spring_ratio_a: nd,
                    spring_threshold: nd, spring_dir: nd, spring_tension: nd,
                    spring_ha: nd, spring_hb: nd, spring_energy: nd, spring_ratio: nd,
                    clamp: ti.i32, gauge_a: nd, gauge_b: nd, gauge_rest: nd, use_gauge: ti.i32,
                    gauge_a2: nd, gauge_b2: nd, gauge_wa: nd, gauge_wb: nd,
                    tooth: nd, tooth_strain: nd, tooth_stiffness: nd, use_teeth: ti.i32,
                    elastic: ti.i32, gauge_off: nd, gauge_mem: nd, gauge_w: nd):
    """Per spring: direction, tension, energy, stretch/threshold ratio and the
    tangent K_s = ha I + hb d d^T with ha = k (1 - L/l), hb = k - ha: the exact
    Hessian, or with ``clamp`` = 1 ha = k max(0, 1 - L/l), which keeps the tangent
    positive semi-definite in compression. With ``use_gauge`` = 1 the stretch that is
    compared with the threshold is measured over the spring's gauge chain, between
    nodes gauge_a and gauge_b whose rest distance is gauge_rest (drying.threshold_scaling
    = 'gauge'; tacrack.physics.fracture.gauge_chains); with ``use_gauge`` = 2 its ends lie
    the fractions gauge_wa and gauge_wb further, along the springs to gauge_a2 and gauge_b2
    (drying.gauge_fit = 'exact'). With ``use_teeth`` = 1 a spring on
    tooth t of its saw-tooth (drying.threshold_scaling = 'cohesive') has the stiffness
    k tooth_stiffness[t] and the critical strain (C - 1) tooth_strain[t]
    (tacrack.physics.fracture.teeth_tables). ``elastic`` (drying.break_stretch): 0 the stretch
    over the natural length as above; 1 less the drift of the rest from the natural length,
    (L - L0 A) / (L0 A), the stretch that loads the spring (over a gauge chain, the drifts of
    its members, gauge_w[q] of member gauge_mem[q] for q in gauge_off[s]..gauge_off[s+1],
    over the chain's natural length); 2 the larger of the two (the drift where negative)."""
    for s in spring_alive:
        if spring_alive[s] != 0:
            i, j = spring_nodes[s, 0], spring_nodes[s, 1]
            e = x[j] - x[i]
            length = e.norm()
            d = e / ti.max(length, 1e-300)
            k = spring_k[s]
            threshold = spring_threshold[s]
            if use_teeth != 0:
                t = tooth[s]
                k *= tooth_stiffness[t]
                threshold = 1.0 + (threshold - 1.0) * tooth_strain[t]
            stretch = length - spring_rest[s]
            spring_dir[s] = _stored(spring_dir, d)
            spring_tension[s] = k * stretch
            spring_energy[s] = 0.5 * k * stretch * stretch
            ha = k * (1.0 - spring_rest[s] / ti.max(length, 1e-300))
            if clamp != 0:
                ha = ti.max(0.0, ha)
            spring_ha[s] = _stored(spring_ha, ha)
            spring_hb[s] = _stored(spring_hb, k - ha)
            # stretch over the natural (dried) length L0 A, over the threshold; springs that
            # cannot break (both ends held) report 0. ``elastic`` = 1 (drying.break_stretch =
            # 'elastic'): less the rest's drift from the natural length, (L - L0 A) / (L0 A)
            natural = spring_rest0[s] * spring_ratio_a[s]
            drift = 0.0
            if elastic != 0:
                drift = spring_rest[s] / natural - 1.0
                if use_gauge != 0:  # a chain: its members' drifts, as much of each as it holds
                    own = (gauge_a[s] == i) & (gauge_b[s] == j)
                    if use_gauge == 2:
                        own = own & (gauge_wa[s] == 0.0) & (gauge_wb[s] == 0.0)
                    if own == 0:
                        total = 0.0
                        for q in range(gauge_off[s], gauge_off[s + 1]):
                            m = gauge_mem[q]
                            total += gauge_w[q] * (spring_rest[m]
                                                   - spring_rest0[m] * spring_ratio_a[m])
                        drift = total / (gauge_rest[s] * spring_ratio_a[s])
                if elastic == 2:  # 'either': the larger of the two stretches
                    drift = ti.min(drift, 0.0)
            if use_gauge != 0:
                pa, pb = x[gauge_a[s]], x[gauge_b[s]]
                if use_gauge == 2:  # the part springs at the chain's ends
                    pa += gauge_wa[s] * (x[gauge_a2[s]] - pa)
                    pb += gauge_wb[s] * (x[gauge_b2[s]] - pb)
                glen = (pb - pa).norm()
                spring_ratio[s] = ((glen / (gauge_rest[s] * spring_ratio_a[s]) - drift) / threshold
                                   * spring_breakable[s])
            else:
                spring_ratio[s] = ((length / natural - drift) / threshold
                                   * spring_breakable[s])
        else:
            _dead_spring(s, spring_dir, spring_tension, spring_ha, spring_hb, spring_energy,
                         spring_ratio)


@ti.kernel
def band_raw(spring_ratio: nd, spring_threshold: nd, raw: nd):
    """``drying.gauge_band``: each spring's own gauge stretch over its natural length,
    ratio x threshold, from what ``spring_geometry`` left (0 where the spring cannot break
    or is dead: those are left out of every band)."""
    for s in spring_ratio:
        raw[s] = spring_ratio[s] * spring_threshold[s]


@ti.kernel
def band_drop(idx: nd, raw: nd):
    """``drying.gauge_band``: the springs idx (just broken) leave every band."""
    for t in idx:
        raw[idx[t]] = 0.0


@ti.kernel
def band_average(raw: nd, spring_threshold: nd, band_offset: nd, band_member: nd,
                 spring_ratio: nd):
    """``drying.gauge_band``: a spring's criterion, the mean of ``raw`` over its band's
    members that report one (alive, breakable; ``fracture.band_companions``), over its own
    threshold; 0 where its own raw is 0 (dead, or it cannot break)."""
    for s in spring_ratio:
        out = 0.0
        if raw[s] > 0.0:
            total, count = 0.0, 0
            for k in range(band_offset[s], band_offset[s + 1]):
                v = raw[band_member[k]]
                if v > 0.0:
                    total += v
                    count += 1
            out = total / count / spring_threshold[s]
        spring_ratio[s] = out


@ti.func
def _dead_spring(s, spring_dir: ti.template(), spring_tension: ti.template(),
                 spring_ha: ti.template(), spring_hb: ti.template(),
                 spring_energy: ti.template(), spring_ratio: ti.template()):
    """The geometry pass's values of a dead spring s: zeros."""
    spring_dir[s] = _stored(spring_dir, ti.Vector([0.0, 0.0, 0.0]))
    spring_tension[s] = 0.0
    spring_energy[s] = 0.0
    spring_ha[s] = _stored(spring_ha, 0.0)
    spring_hb[s] = _stored(spring_hb, 0.0)
    spring_ratio[s] = 0.0


@ti.kernel
def clear_springs(idx: nd, spring_dir: nd, spring_tension: nd, spring_ha: nd, spring_hb: nd,
                  spring_energy: nd, spring_ratio: nd):
    """The geometry pass's values of a dead spring (``spring_geometry``, its else branch),
    at the springs idx only."""
    for t in idx:
        _dead_spring(idx[t], spring_dir, spring_tension, spring_ha, spring_hb, spring_energy,
                     spring_ratio)


@ti.kernel
def clamp_tangent(spring_alive: nd, spring_k: nd, spring_ha: nd, spring_hb: nd, tooth: nd,
                  tooth_stiffness: nd, use_teeth: ti.i32):
    """The PSD tangent from the exact one ``spring_geometry`` left (at the same positions):
    every compressed spring's ha (< 0) set to 0 and its hb to k (times its tooth's stiffness
    with ``use_teeth``), the values ``spring_geometry`` with ``clamp`` = 1 stores, bit for
    bit; the other springs' coefficients are already those. Reads k and ha, writes only
    the compressed springs' pair, instead of a whole geometry pass."""
    for s in spring_alive:
        if spring_alive[s] != 0 and spring_ha[s] < 0:
            k = spring_k[s]
            if use_teeth != 0:
                k *= tooth_stiffness[tooth[s]]
            spring_ha[s] = _stored(spring_ha, 0.0)
            spring_hb[s] = _stored(spring_hb, k)


@ti.func
def _block_sum(partial: ti.template(), nb, col: ti.template()):
    """Serial sum of column ``col`` of the first ``nb`` block partials: with the blocks
    summed serially inside, the total does not depend on the thread count or order."""
    tot = 0.0
    ti.loop_config(serialize=True)
    for blk in range(nb):
        tot += partial[blk, col]
    return tot


@ti.func
def _block_max(partial: ti.template(), nb, col: ti.template()):
    best = 0.0
    ti.loop_config(serialize=True)
    for blk in range(nb):
        best = ti.max(best, partial[blk, col])
    return best


@ti.func
def _mask(v, fixed):
    out = v
    for c in ti.static(range(3)):
        if (fixed >> c) & 1:
            out[c] = 0.0
    return out


@ti.func
def _contact(z, xx, table_z, table_x_max):
    """How far a node is inside the table, a solid block under its top (z < table_z) up to
    its edge (x <= table_x_max), as the push out through the nearer face: (dx, dz) =
    (table_x_max - x, 0) through the edge's face, or (0, table_z - z) through the top;
    (0, 0) outside. Its length is continuous across the edge, and so is the penalty energy
    (a node sagging past the edge below the top is pushed out sideways, not up through it)."""
    dx, dz = 0.0, 0.0
    if xx <= table_x_max and z < table_z:
        side, top = table_x_max - xx, table_z - z
        if side < top:
            dx = side
        else:
            dz = top
    return ti.Vector([dx, dz])


@ti.kernel
def node_force(x: nd, x_anchor: nd, anchor_cap: nd, anchor_k_eff: nd, node_mass: nd,
               node_fixed: nd, node_anchor_k: nd, csr_offset: nd, csr_spring: nd,
               spring_nodes: nd, spring_dir: nd, spring_tension: nd, force: nd, partial: nd,
               gravity: ti.f64, table_z: ti.f64, table_x_max: ti.f64, contact_k: ti.f64,
               extra: nd, use_extra: ti.i32) -> vec2:
    """Net force on every node (springs, gravity, table contact, friction anchors, each
    anchor's pull capped at ``anchor_cap``: ``_anchor_pull``; ``use_extra``: plus extra[i],
    the volume term's, ``volume.tet_force``); returns (sum |f|^2,
    sum fscale^2) over free nodes, where a node's force scale is the sum of the
    magnitudes of the forces acting on it. ``anchor_k_eff`` gets each anchor's
    stiffness for the tangent: ka, or the secant cap / |d| of a slipping one."""
    n = x.shape[0]
    nb = (n + BLOCK - 1) // BLOCK
    for blk in range(nb):
        s_res = 0.0
        s_scale = 0.0
        for i in range(blk * BLOCK, ti.min(n, blk * BLOCK + BLOCK)):
            f = ti.Vector([0.0, 0.0, 0.0])
            if node_fixed[i] != 7:
                scale = node_mass[i] * gravity
                for e in range(csr_offset[i], csr_offset[i + 1]):
                    s = csr_spring[e]
                    t = spring_tension[s]
                    sign = 1.0
                    if spring_nodes[s, 0] != i:
                        sign = -1.0
                    f += (sign * t) * ti.cast(spring_dir[s], ti.f64)
                    scale += ti.abs(t)
                if use_extra != 0:
                    f += extra[i]
                    scale += extra[i].norm()
                f[2] -= node_mass[i] * gravity
                pen = _contact(x[i][2], x[i][0], table_z, table_x_max)
                f[0] += contact_k * pen[0]
                f[2] += contact_k * pen[1]
                dx = x[i][0] - x_anchor[i][0]
                dy = x[i][1] - x_anchor[i][1]
                ka = node_anchor_k[i]
                pull = _anchor_pull(dx, dy, ka, anchor_cap[i])
                f[0] -= pull[0]
                f[1] -= pull[1]
                keff = ka
                if ka * ka * (dx * dx + dy * dy) > anchor_cap[i] * anchor_cap[i]:
                    keff = anchor_cap[i] / ti.sqrt(dx * dx + dy * dy)
                anchor_k_eff[i] = keff
                f = _mask(f, node_fixed[i])
                s_res += f.dot(f)
                s_scale += scale * scale
            force[i] = f
        partial[blk, 0] = s_res
        partial[blk, 1] = s_scale
    out = ti.Vector([_block_sum(partial, nb, 0), _block_sum(partial, nb, 1)])
    return out


@ti.func
def _anchor_pull(dx, dy, ka, cap):
    """(pull_x, pull_y, energy) of a friction anchor of stiffness ka offset by (dx, dy)
    whose pull is capped at cap [dyn]: elastic, ka d, up to the cap; beyond it the pull
    stays cap along d (the bond slips), energy cap |d| - cap^2 / (2 ka)."""
    d2 = dx * dx + dy * dy
    out = ti.Vector([ka * dx, ka * dy, 0.5 * ka * d2])
    if ka > 0.0 and ka * ka * d2 > cap * cap:
        r = ti.sqrt(d2)
        out = ti.Vector([cap * dx / r, cap * dy / r, cap * r - 0.5 * cap * cap / ka])
    return out


@ti.kernel
def total_energy(x: nd, x_anchor: nd, anchor_cap: nd, x_rest: nd, node_mass: nd,
                 node_anchor_k: nd, spring_energy: nd, partial: nd, gravity: ti.f64,
                 table_z: ti.f64, table_x_max: ti.f64, contact_k: ti.f64) -> ti.f64:
    """Elastic + gravitational (relative to the rest position) + contact + anchor energy [erg]."""
    ns = spring_energy.shape[0]
    nbs = (ns + BLOCK - 1) // BLOCK
    n = x.shape[0]
    nbn = (n + BLOCK - 1) // BLOCK
    for blk in range(nbs + nbn):
        acc = 0.0
        if blk < nbs:
            for s in range(blk * BLOCK, ti.min(ns, blk * BLOCK + BLOCK)):
                acc += spring_energy[s]
        else:
            b = blk - nbs
            for i in range(b * BLOCK, ti.min(n, b * BLOCK + BLOCK)):
                pen = _contact(x[i][2], x[i][0], table_z, table_x_max)
                pull = _anchor_pull(x[i][0] - x_anchor[i][0], x[i][1] - x_anchor[i][1],
                                    node_anchor_k[i], anchor_cap[i])
                acc += (node_mass[i] * gravity * (x[i][2] - x_rest[i][2])
                        + 0.5 * contact_k * pen.dot(pen) + pull[2])
        partial[blk, 0] = acc
    return _block_sum(partial, nbs + nbn, 0)


@ti.kernel
def spring_energy_sum(spring_energy: nd, partial: nd) -> ti.f64:
    """Elastic energy [erg] of the springs alone."""
    ns = spring_energy.shape[0]
    nbs = (ns + BLOCK - 1) // BLOCK
    for blk in range(nbs):
        acc = 0.0
        for s in range(blk * BLOCK, ti.min(ns, blk * BLOCK + BLOCK)):
            acc += spring_energy[s]
        partial[blk, 0] = acc
    return _block_sum(partial, nbs, 0)


@ti.func
def _node_diag(z, xx, table_z, table_x_max, contact_k, ka):
    pen = _contact(z, xx, table_z, table_x_max)
    dx, dz = 0.0, 0.0
    if pen[0] > 0.0:
        dx = contact_k
    if pen[1] > 0.0:
        dz = contact_k
    return ti.Vector([ka + dx, ka, dz])


@ti.kernel
def block_jacobi(x: nd, node_mass: nd, node_fixed: nd, node_anchor_k: nd, csr_offset: nd,
                 csr_spring: nd, spring_dir: nd, spring_ha: nd, spring_hb: nd, precond: nd,
                 table_z: ti.f64, table_x_max: ti.f64, contact_k: ti.f64, damp: ti.f64,
                 extra: nd, use_extra: ti.i32):
    """Inverse of each node's 3x3 diagonal tangent block (block-Jacobi preconditioner);
    ``use_extra``: plus extra[i] (the volume term's, ``volume.tet_blocks``)."""
    for i in x:
        m = ti.Matrix.zero(ti.f64, 3, 3)
        fx = node_fixed[i]
        if fx != 7:
            for e in range(csr_offset[i], csr_offset[i + 1]):
                s = csr_spring[e]
                d = ti.cast(spring_dir[s], ti.f64)
                # PSD part only (transverse stiffness clamped at 0): the preconditioner
                # must stay positive definite even where the exact tangent is not
                ha0, hb0 = ti.cast(spring_ha[s], ti.f64), ti.cast(spring_hb[s], ti.f64)
                ha = ti.max(ha0, 0.0)
                hb = ha0 + hb0 - ha
                m += ha * ti.Matrix.identity(ti.f64, 3) + hb * d.outer_product(d)
            if use_extra != 0:
                m += extra[i]
            dg = _node_diag(x[i][2], x[i][0], table_z, table_x_max, contact_k, node_anchor_k[i])
            for c in ti.static(range(3)):
                m[c, c] += dg[c] + damp * node_mass[i]
            for c in ti.static(range(3)):
                if (fx >> c) & 1:
                    for c2 in ti.static(range(3)):
                        m[c, c2] = 0.0
                        m[c2, c] = 0.0
                    m[c, c] = 1.0
            # springs that span less than 3-D (a node left on a sheet or a strand) leave
            # the block singular: regularise with 1e-8 of its trace; a node without any
            # stiffness is left out
            tr = m[0, 0] + m[1, 1] + m[2, 2]
            for c in ti.static(range(3)):
                m[c, c] += 1e-8 * tr
            if tr > 0.0:
                m = m.inverse()
                for c in ti.static(range(3)):
                    if (fx >> c) & 1:
                        m[c, c] = 0.0
            else:
                m = ti.Matrix.zero(ti.f64, 3, 3)
        precond[i] = _stored(precond, m)


@ti.kernel
def tangent_apply(p: nd, q: nd, x: nd, node_mass: nd, node_fixed: nd, node_anchor_k: nd,
                  csr_offset: nd, csr_neighbour: nd, csr_spring: nd, spring_dir: nd,
                  spring_ha: nd, spring_hb: nd, partial: nd, table_z: ti.f64,
                  table_x_max: ti.f64, contact_k: ti.f64, damp: ti.f64) -> ti.f64:
    """q = (K + damp M) p: the matrix-free tangent product, gathered per node, with an
    optional Levenberg-Marquardt term damp * mass; returns p . q."""
    n = x.shape[0]
    nb = (n + BLOCK - 1) // BLOCK
    for blk in range(nb):
        partial[blk, 0] = _tangent_block(blk, n, p, q, x, node_mass, node_fixed, node_anchor_k,
                                         csr_offset, csr_neighbour, csr_spring, spring_dir,
                                         spring_ha, spring_hb, table_z, table_x_max, contact_k,
                                         damp)
    return _block_sum(partial, nb, 0)


@ti.func
def _at(v: ti.template(), packed: ti.template(), slot, j):
    """v[j] of a vector ndarray, or v[slot, j] of a packed (slots, n) one (``packed``)."""
    out = ti.Vector([0.0, 0.0, 0.0])
    if ti.static(packed):
        out = v[slot, j]
    else:
        out = v[j]
    return out


@ti.func
def _row(i, p: ti.template(), packed: ti.template(), slot, clamp: ti.template(),
         x: ti.template(), node_mass: ti.template(), node_fixed: ti.template(),
         node_anchor_k: ti.template(), csr_offset: ti.template(), csr_neighbour: ti.template(),
         csr_spring: ti.template(), spring_dir: ti.template(), spring_ha: ti.template(),
         spring_hb: ti.template(), table_z, table_x_max, contact_k, damp):
    """Row i of (K + damp M) p (zero for a fully held node); ``clamp``: of the PSD tangent
    (ha clamped at 0, the block-Jacobi blocks' operator); ``packed``: p is slot ``slot`` of
    a packed vector array (``_at``). ``spring_dir`` is either the springs' directions, with
    their coefficients in spring_ha and spring_hb, or the tangent per CSR entry (elements of
    ``ENTRY_WIDTH``: w = sqrt(hb) d and ha, made from the springs' values in the adjacency's
    order, ``solver.tangent_layout = 'entry'``), read in order with no indirection through
    csr_spring (spring_ha, spring_hb and csr_spring then unread). A spring's term is
    ha dp + hb (d . dp) d, from an entry ha dp + (w . dp) w; clamped (an ha < 0 set to 0,
    hb to hb + ha), (1 + ha / |w|^2) (w . dp) w."""
    y = ti.Vector([0.0, 0.0, 0.0])
    if node_fixed[i] != 7:
        pi = _at(p, packed, slot, i)
        for e in range(csr_offset[i], csr_offset[i + 1]):
            dp = pi - _at(p, packed, slot, csr_neighbour[e])
            if ti.static(_per_entry(spring_dir)):
                c = ti.cast(spring_dir[e], ti.f64)
                w = ti.Vector([c[0], c[1], c[2]])
                ha, f = c[3], 1.0
                if ti.static(clamp):
                    if ha < 0.0:
                        ww = w.dot(w)
                        if ww > 0.0:
                            f += ha / ww
                        ha = 0.0
                y += ha * dp + (f * w.dot(dp)) * w
            else:
                s = csr_spring[e]
                d = ti.cast(spring_dir[s], ti.f64)
                ha, hb = ti.cast(spring_ha[s], ti.f64), ti.cast(spring_hb[s], ti.f64)
                if ti.static(clamp):
                    c = ti.max(ha, 0.0)
                    hb = ha + hb - c
                    ha = c
                y += ha * dp + (hb * d.dot(dp)) * d
        y += _node_diag(x[i][2], x[i][0], table_z, table_x_max, contact_k, node_anchor_k[i]) * pi
        y += (damp * node_mass[i]) * pi
        y = _mask(y, node_fixed[i])
    return y


@ti.kernel
def entry_tangent(csr_spring: nd, spring_dir: nd, spring_ha: nd, spring_hb: nd, entry: nd):
    """The tangent per CSR entry (``solver.tangent_layout = 'entry'``): entry[e] = (sqrt(hb)
    d, ha) of spring s = csr_spring[e], computed in f64 from s's stored values and stored in
    the storage's own dtype. Four numbers, not five: hb = k L / l is never negative (k - ha
    with ha = k (1 - L / l); the clamp's hb + ha = k where ha < 0; 0 on a dead spring), so
    hb d d^T = w w^T. ``_row`` computes the same terms from either layout, up to the
    rounding of w (and the order fast math gives the sums)."""
    for e in csr_spring:
        s = csr_spring[e]
        d = ti.cast(spring_dir[s], ti.f64)
        w = ti.sqrt(ti.max(ti.cast(spring_hb[s], ti.f64), 0.0)) * d
        entry[e] = _stored(entry, ti.Vector([w[0], w[1], w[2], ti.cast(spring_ha[s], ti.f64)]))


@ti.func
def _tangent_row(i, p: ti.template(), x: ti.template(), node_mass: ti.template(),
                 node_fixed: ti.template(), node_anchor_k: ti.template(),
                 csr_offset: ti.template(), csr_neighbour: ti.template(),
                 csr_spring: ti.template(), spring_dir: ti.template(), spring_ha: ti.template(),
                 spring_hb: ti.template(), table_z, table_x_max, contact_k, damp):
    """Row i of (K + damp M) p (zero for a fully held node)."""
    return _row(i, p, False, 0, False, x, node_mass, node_fixed, node_anchor_k, csr_offset,
                csr_neighbour, csr_spring, spring_dir, spring_ha, spring_hb, table_z,
                table_x_max, contact_k, damp)


@ti.func
def _tangent_block(blk, n, p: ti.template(), q: ti.template(), x: ti.template(),
                   node_mass: ti.template(), node_fixed: ti.template(),
                   node_anchor_k: ti.template(), csr_offset: ti.template(),
                   csr_neighbour: ti.template(), csr_spring: ti.template(),
                   spring_dir: ti.template(), spring_ha: ti.template(), spring_hb: ti.template(),
                   table_z, table_x_max, contact_k, damp):
    """q = (K + damp M) p over the nodes of reduction block ``blk``; returns their p . q."""
    acc = 0.0
    for i in range(blk * BLOCK, ti.min(n, blk * BLOCK + BLOCK)):
        y = _tangent_row(i, p, x, node_mass, node_fixed, node_anchor_k, csr_offset,
                         csr_neighbour, csr_spring, spring_dir, spring_ha, spring_hb,
                         table_z, table_x_max, contact_k, damp)
        acc += p[i].dot(y)
        q[i] = y
    return acc


# --- PCG with its scalars on the device (no host round trip per iteration) ---------------
# cg_scalars layout: 0 r.z, 1 p.q, 2 target r.z, 3 state (0 running, 1 converged, 2 zero
# curvature, 3 negative curvature), 4 iterations done. A stopped solve's further launches do
# nothing, so the host may look at the state only every few iterations and still get, bit
# for bit, what a check after every iteration gives.
CG_RZ, CG_PQ, CG_TARGET, CG_STATE, CG_ITERS = 0, 1, 2, 3, 4


@ti.func
def _tangent_pass_dev(p: ti.template(), q: ti.template(), x: ti.template(),
                      node_mass: ti.template(), node_fixed: ti.template(),
                      node_anchor_k: ti.template(), csr_offset: ti.template(),
                      csr_neighbour: ti.template(), csr_spring: ti.template(),
                      spring_dir: ti.template(), spring_ha: ti.template(),
                      spring_hb: ti.template(), partial: ti.template(), scal: ti.template(),
                      table_z, table_x_max, contact_k, damp):
    """q = (K + damp M) p and p . q into scal[CG_PQ], while the solve runs (a parallel
    loop, then a serial sum: called at a kernel's top level, each stays a task of its own)."""
    n = x.shape[0]
    nb = (n + BLOCK - 1) // BLOCK
    for blk in range(nb):
        if scal[CG_STATE] == 0.0:
            partial[blk, 0] = _tangent_block(blk, n, p, q, x, node_mass, node_fixed,
                                             node_anchor_k, csr_offset, csr_neighbour,
                                             csr_spring, spring_dir, spring_ha, spring_hb,
                                             table_z, table_x_max, contact_k, damp)
    _close_tangent_pass(partial, nb, scal)


@ti.func
def _close_tangent_pass(partial: ti.template(), nb, scal: ti.template()):
    """p . q from the blocks' partial sums into scal[CG_PQ], and the curvature test, while the
    solve runs (a top-level serial step of the kernel that calls it)."""
    if scal[CG_STATE] == 0.0:
        scal[CG_PQ] = _block_sum(partial, nb, 0)
        if scal[CG_PQ] <= 0.0:  # zero stiffness (a loose node) or negative curvature
            scal[CG_STATE] = 2.0 if scal[CG_PQ] == 0.0 else 3.0


@ti.kernel
def tangent_apply_dev(p: nd, q: nd, x: nd, node_mass: nd, node_fixed: nd, node_anchor_k: nd,
                      csr_offset: nd, csr_neighbour: nd, csr_spring: nd, spring_dir: nd,
                      spring_ha: nd, spring_hb: nd, partial: nd, scal: nd, table_z: ti.f64,
                      table_x_max: ti.f64, contact_k: ti.f64, damp: ti.f64):
    """``tangent_apply`` of a running device-scalar PCG: p . q into scal[CG_PQ]."""
    _tangent_pass_dev(p, q, x, node_mass, node_fixed, node_anchor_k, csr_offset, csr_neighbour,
                      csr_spring, spring_dir, spring_ha, spring_hb, partial, scal, table_z,
                      table_x_max, contact_k, damp)


@ti.func
def _precond(precond: ti.template(), i, r):
    """Block i of the block-Jacobi preconditioner times r (f64 whatever the storage)."""
    return ti.cast(precond[i], ti.f64) @ r


@ti.func
def _cg_row(i, alpha, u: ti.template(), p: ti.template(), r: ti.template(), q: ti.template(),
            precond: ti.template(), z: ti.template()):
    """Node i of a PCG update: u += alpha p; r -= alpha q; z = P r; returns r . z there."""
    u[i] += alpha * p[i]
    ri = r[i] - alpha * q[i]
    r[i] = ri
    zi = _precond(precond, i, ri)
    z[i] = zi
    return ri.dot(zi)


@ti.func
def _update_pass_dev(u: ti.template(), p: ti.template(), r: ti.template(), q: ti.template(),
                     precond: ti.template(), z: ti.template(), partial: ti.template(),
                     scal: ti.template()):
    """``cg_update`` of a running device-scalar PCG, alpha = r.z / p.q taken on the device;
    stops the solve (state 1) once r.z reaches its target."""
    n = r.shape[0]
    nb = (n + BLOCK - 1) // BLOCK
    for blk in range(nb):
        if scal[CG_STATE] == 0.0:
            alpha = scal[CG_RZ] / scal[CG_PQ]
            acc = 0.0
            for i in range(blk * BLOCK, ti.min(n, blk * BLOCK + BLOCK)):
                acc += _cg_row(i, alpha, u, p, r, q, precond, z)
            partial[blk, 0] = acc
    if scal[CG_STATE] == 0.0:
        rz = _block_sum(partial, nb, 0)
        partial[nb, 1] = rz / scal[CG_RZ]
        scal[CG_RZ] = rz
        scal[CG_ITERS] += 1.0
        if rz <= scal[CG_TARGET]:
            scal[CG_STATE] = 1.0
            partial[nb, 1] = 0.0  # converged: p is not used again
    for i in z:
        if scal[CG_STATE] == 0.0:
            p[i] = z[i] + partial[nb, 1] * p[i]


@ti.kernel
def cg_start(r: nd, precond: nd, z: nd, p: nd, u: nd, partial: nd) -> ti.f64:
    """u = 0, z = P r, p = z; returns r . z."""
    n = r.shape[0]
    nb = (n + BLOCK - 1) // BLOCK
    for blk in range(nb):
        acc = 0.0
        for i in range(blk * BLOCK, ti.min(n, blk * BLOCK + BLOCK)):
            zi = _precond(precond, i, r[i])
            z[i] = zi
            p[i] = zi
            u[i] = ti.Vector([0.0, 0.0, 0.0])
            acc += r[i].dot(zi)
        partial[blk, 0] = acc
    return _block_sum(partial, nb, 0)


@ti.func
def _dot_blocks(a: ti.template(), b: ti.template(), partial: ti.template()):
    """a . b per block of BLOCK nodes into partial[:, 0]; returns the block count."""
    n = a.shape[0]
    nb = (n + BLOCK - 1) // BLOCK
    for blk in range(nb):
        acc = 0.0
        for i in range(blk * BLOCK, ti.min(n, blk * BLOCK + BLOCK)):
            acc += a[i].dot(b[i])
        partial[blk, 0] = acc
    return nb


@ti.kernel
def cg_start_dev(rhs: nd, r: nd, precond: nd, z: nd, p: nd, u: nd, partial: nd, scal: nd,
                 eta2: ti.f64) -> ti.f64:
    """``cg_start`` for the device-scalar PCG, with what the host did around it in one
    launch: r = rhs, u = 0, z = P r, p = z, and the device scalars set running (r.z, the
    target eta2 r.z, the rest 0). Returns r . z (the same sum as ``cg_start``)."""
    n = r.shape[0]
    nb = (n + BLOCK - 1) // BLOCK
    for blk in range(nb):
        acc = 0.0
        for i in range(blk * BLOCK, ti.min(n, blk * BLOCK + BLOCK)):
            ri = rhs[i]
            r[i] = ri
            zi = _precond(precond, i, ri)
            z[i] = zi
            p[i] = zi
            u[i] = ti.Vector([0.0, 0.0, 0.0])
            acc += ri.dot(zi)
        partial[blk, 0] = acc
    rz = _block_sum(partial, nb, 0)
    for k in range(scal.shape[0]):
        scal[k] = 0.0
    scal[CG_RZ] = rz
    scal[CG_TARGET] = eta2 * rz
    return rz


@ti.kernel
def pcg_reset(rhs: nd, r: nd, u: nd, scal: nd):
    """A PCG solve's start before its first preconditioner application, one launch:
    r = rhs, u = 0, the device scalars 0 (running). (u is zeroed in a kernel: ``Ndarray.fill``
    on a vector ndarray compiles a new kernel at every call in Taichi 1.7.)"""
    for i in r:
        r[i] = rhs[i]
        u[i] = ti.Vector([0.0, 0.0, 0.0])
    for k in range(scal.shape[0]):
        scal[k] = 0.0


@ti.kernel
def pcg_begin(r: nd, z: nd, p: nd, partial: nd, scal: nd, eta2: ti.f64) -> ti.f64:
    """After z = B r: p = z and the device scalars' r.z and target eta2 r.z (the others left
    as ``pcg_reset`` set them), one launch. Returns r . z (the sum of ``dot_vec``)."""
    nb = _dot_blocks(r, z, partial)
    for i in p:
        p[i] = z[i]
    rz = _block_sum(partial, nb, 0)
    scal[CG_RZ] = rz
    scal[CG_TARGET] = eta2 * rz
    return rz


@ti.kernel
def cg_update(alpha: ti.f64, rz_old: ti.f64, u: nd, p: nd, r: nd, q: nd, precond: nd, z: nd,
              partial: nd) -> ti.f64:
    """One fused PCG update: u += alpha p; r -= alpha q; z = P r; p = z + (r.z / rz_old) p.
    Returns r . z (one kernel launch instead of an update and a direction kernel)."""
    n = r.shape[0]
    nb = (n + BLOCK - 1) // BLOCK
    for blk in range(nb):
        acc = 0.0
        for i in range(blk * BLOCK, ti.min(n, blk * BLOCK + BLOCK)):
            acc += _cg_row(i, alpha, u, p, r, q, precond, z)
        partial[blk, 0] = acc
    rz = _block_sum(partial, nb, 0)
    partial[nb, 1] = rz / rz_old
    for i in z:
        p[i] = z[i] + partial[nb, 1] * p[i]
    return rz


@ti.kernel
def axpy_to(out: nd, x: nd, alpha: ti.f64, u: nd):
    """out = x + alpha u."""
    for i in x:
        out[i] = x[i] + alpha * u[i]


@ti.kernel
def dot_vec(a: nd, b: nd, partial: nd) -> ti.f64:
    """a . b over nodes (deterministic)."""
    nb = _dot_blocks(a, b, partial)
    return _block_sum(partial, nb, 0)


@ti.kernel
def explicit_step(x: nd, v: nd, force: nd, node_mass: nd, node_fixed: nd, dt: ti.f64,
                  damping: ti.f64, partial: nd) -> vec2:
    """Symplectic Euler with linear (mass-proportional) damping, implicit in the
    damping term: v <- (v + dt f/m) / (1 + c dt), x <- x + dt v. Returns (kinetic
    energy after the step [erg], largest node speed [cm/s]) (deterministic)."""
    n = x.shape[0]
    nb = (n + BLOCK - 1) // BLOCK
    for blk in range(nb):
        acc = 0.0
        vmax = 0.0
        for i in range(blk * BLOCK, ti.min(n, blk * BLOCK + BLOCK)):
            if node_fixed[i] != 7:
                vi = _mask((v[i] + dt * force[i] / node_mass[i]) / (1.0 + damping * dt), node_fixed[i])
                v[i] = vi
                x[i] += dt * vi
                v2 = vi.dot(vi)
                acc += 0.5 * node_mass[i] * v2
                vmax = ti.max(vmax, v2)
            else:
                v[i] = ti.Vector([0.0, 0.0, 0.0])
        partial[blk, 0] = acc
        partial[blk, 1] = vmax
    out = ti.Vector([_block_sum(partial, nb, 0), _block_max(partial, nb, 1)])
    out[1] = ti.sqrt(out[1])
    return out


@ti.kernel
def gershgorin_omega2(node_mass: nd, node_fixed: nd, node_anchor_k: nd, csr_offset: nd,
                      csr_spring: nd, spring_k: nd, spring_alive: nd, contact_k: ti.f64,
                      partial: nd, x: nd, table_z: ti.f64, table_x_max: ti.f64,
                      contact_reach: ti.f64) -> ti.f64:
    """Upper bound of omega_max^2 = lambda_max(M^-1 K): max over nodes of
    (2 sum_s k_s + max(contact, anchor_k)) / m_i (Gershgorin's circle theorem on
    the mass-scaled stiffness, with the tangent at its rest-state form k d d^T); contact is
    contact_k for a node over the table and below ``contact_reach`` above its top (one
    that may touch it before the bound is taken again), 0 for the others."""
    n = node_mass.shape[0]
    nb = (n + BLOCK - 1) // BLOCK
    for blk in range(nb):
        best = 0.0
        for i in range(blk * BLOCK, ti.min(n, blk * BLOCK + BLOCK)):
            if node_fixed[i] != 7:
                kc = 0.0
                if x[i][0] <= table_x_max and x[i][2] < table_z + contact_reach:
                    kc = contact_k
                acc = ti.max(kc, node_anchor_k[i])
                for e in range(csr_offset[i], csr_offset[i + 1]):
                    s = csr_spring[e]
                    if spring_alive[s] != 0:
                        acc += 2.0 * spring_k[s]
                best = ti.max(best, acc / node_mass[i])
        partial[blk, 0] = best
    return _block_max(partial, nb, 0)


@ti.kernel
def max_ratio(spring_ratio: nd, partial: nd) -> ti.f64:
    """Largest stretch/threshold ratio over the springs."""
    ns = spring_ratio.shape[0]
    nbs = (ns + BLOCK - 1) // BLOCK
    for blk in range(nbs):
        best = 0.0
        for s in range(blk * BLOCK, ti.min(ns, blk * BLOCK + BLOCK)):
            best = ti.max(best, spring_ratio[s])
        partial[blk, 0] = best
    return _block_max(partial, nbs, 0)


def _make_cg_iterations(k: int):
    """A kernel running ``k`` iterations of the device-scalar PCG in one launch: each is
    the tangent pass then the update pass, the same loops in the same order (so the same
    iterates bit for bit), unrolled at compile time; every top-level loop of the unrolled
    body is still a parallel task of its own, run in order."""

    @ti.kernel
    def cg_iterations(p: nd, q: nd, x: nd, node_mass: nd, node_fixed: nd, node_anchor_k: nd,
                      csr_offset: nd, csr_neighbour: nd, csr_spring: nd, spring_dir: nd,
                      spring_ha: nd, spring_hb: nd, u: nd, r: nd, precond: nd, z: nd,
                      partial: nd, scal: nd, table_z: ti.f64, table_x_max: ti.f64,
                      contact_k: ti.f64, damp: ti.f64):
        for _ in ti.static(range(k)):
            _tangent_pass_dev(p, q, x, node_mass, node_fixed, node_anchor_k, csr_offset,
                              csr_neighbour, csr_spring, spring_dir, spring_ha, spring_hb,
                              partial, scal, table_z, table_x_max, contact_k, damp)
            _update_pass_dev(u, p, r, q, precond, z, partial, scal)

    return cg_iterations


CG_UNROLL = 4
"""PCG iterations per launch of ``cg_iterations_dev`` (the device-scalar PCG)"""
cg_iteration_dev = _make_cg_iterations(1)
cg_iterations_dev = _make_cg_iterations(CG_UNROLL)
