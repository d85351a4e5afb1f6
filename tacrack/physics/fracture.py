"""Fracture policies: which of the springs past their threshold break in one round.

Each policy is a function (ratio, over, lattice, csr) -> springs to break, where
``ratio`` is every spring's stretch over its threshold and ``over`` the springs with
ratio > 1 in index order. Plain numpy.
- ``sequential``: the one furthest past (ties: the lowest index); the reference.
- ``batch``: all of them at once.
- ``local``: the one furthest past in each neighbourhood (greedy by ratio, ties by
  index): a spring is taken unless a node of it is within ``radius`` springs
  (``solver.local_radius``, default 1) of a spring already taken this round. Far-apart cracks advance together, as in batch; near
  ones one at a time, as in sequential, so a break can unload its neighbours.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np


def sequential(ratio, over, lattice, csr, radius=1):
    if len(over) <= 1:
        return over
    return np.array([over[np.argmax(ratio[over])]])


def batch(ratio, over, lattice, csr, radius=1):
    return over


def local(ratio, over, lattice, csr, radius=1):
    if len(over) <= 1:
        return over
    order = over[np.lexsort((over, -ratio[over]))]
    off, nbr = csr[0], csr[1]
    blocked = np.zeros(lattice.node_count, dtype=bool)
    taken = []
    sn = lattice.spring_nodes
    for s in order:
        a, b = sn[s]
        if blocked[a] or blocked[b]:
            continue
        taken.append(s)
        ring = [a, b]
        blocked[a] = blocked[b] = True
        for _ in range(radius):  # nodes within ``radius`` springs of the taken one
            if len(ring) == 0:  # every neighbour already blocked: nothing further out
                break
            nxt = np.concatenate([nbr[off[n]:off[n + 1]] for n in ring])
            ring = nxt[~blocked[nxt]]
            blocked[ring] = True
    return np.array(taken, dtype=np.int64)


POLICIES = {"sequential": sequential, "batch": batch, "local": local}


def select(policy: str, ratio: np.ndarray, lattice, csr, radius: int = 1) -> np.ndarray:
    """The springs the named policy breaks this round (empty: none past threshold)."""
    over = np.nonzero(ratio > 1.0)[0]
    return POLICIES[policy](ratio, over, lattice, csr, radius)


CROSSING_PER_CELL = ((1.0, 1), (2.0 ** 0.5, 2))
"""(length / h, count) of the springs that cross a lattice plane normal to an axis, per
cell of area h^2: one cube edge and two face diagonals (tests/test_fracture.py counts
them on a built lattice)"""


def fracture_energy_per_area(clay, h: float, a: float, gain: float = 1.0) -> float:
    """Energy per unit crack area [erg/cm^2] the lattice spends on a planar crack normal
    to an axis: the elastic energy the crossing springs hold at their thresholds,
    sum 1/2 k (eps_c L)^2 over the springs of one cell, over h^2, with k = K(A) h / h_ref,
    eps_c = (C(A) - 1) * gain (the spread averaged out). At a fixed threshold (gain 1)
    it grows as h: a finer lattice is a more brittle clay; with gain = sqrt(h_ref / h)
    (drying.threshold_scaling = 'energy') it is the paper's cell's at any h."""
    k = float(clay.stiffness(a, h))
    eps = (float(clay.critical_elongation(a)) - 1.0) * gain
    per_cell = sum(n * 0.5 * k * (eps * r * h) ** 2 for r, n in CROSSING_PER_CELL)
    return per_cell / (h * h)


class GaugeChains(NamedTuple):
    """Every spring's gauge (``gauge_chains``): the chain of spring s runs from node a[s] to
    b[s] (whole springs) and on, by the fractions wa[s] and wb[s], along the next springs to
    the nodes a2[s] and b2[s]; its rest length is rest[s]; it holds the springs
    members[offsets[s]:offsets[s+1]] (s itself and any counted in part). With whole springs
    only (``fit = 'nearest'``) wa = wb = 0 and a2 = a, b2 = b. ``weight`` (aligned with
    ``members``): how much of each member the chain holds, 1 for a whole spring, wa or wb for
    a part spring (``drying.break_stretch``: the chain's rest drift)."""
    a: np.ndarray
    b: np.ndarray
    rest: np.ndarray
    offsets: np.ndarray
    members: np.ndarray
    a2: np.ndarray
    b2: np.ndarray
    wa: np.ndarray
    wb: np.ndarray
    weight: np.ndarray


def gauge_points(x, a, b, a2, b2, wa, wb):
    """(pa, pb): the end points of every gauge at positions x, the nodes a and b moved the
    fractions wa and wb towards a2 and b2 (``GaugeChains``; w = 0: the nodes themselves).
    ``kernels.spring_geometry`` does the same per spring."""
    pa, pb = x[a], x[b]
    return pa + wa[:, None] * (x[a2] - pa), pb + wb[:, None] * (x[b2] - pb)


BREAK_STRETCHES = ("natural", "elastic", "either")
"""``drying.break_stretch``, in the order the geometry kernel numbers them: the stretch over
the natural length, the stretch that loads the spring, or the larger of the two"""

GAUGE_FITS = ("nearest", "exact")
"""``drying.gauge_fit``: how a gauge chain meets the gauge length"""


def gauge_chains(lattice, gauge_length: float, fit: str = "nearest") -> GaugeChains:
    """The gauge of every spring for ``drying.threshold_scaling = 'gauge'``: the straight
    chain of collinear springs centred on it, cut short where the body ends. The paper
    measured C over such a gauge: the widest interval between equally spaced marks on a
    stretched sample.

    - ``fit = 'nearest'``: k whole springs on each side, k = round((gauge_length / L0 - 1)
      / 2) >= 0, so the chain's length is the closest odd multiple of L0 to the gauge
      length (ties to the longer). That length moves with h: for the edges of a 4 cm
      cube's lattice 0.5 / 0.333 / 0.417 cm at 24 / 36 / 48 cells, for its face diagonals
      0.236 / 0.471 / 0.354 cm.
    - ``fit = 'exact'``: k = floor((gauge_length / L0 - 1) / 2) whole springs on each side
      and then the next spring on each side counted in part, by w = (gauge_length / L0 - 1)
      / 2 - k: the chain's ends are the points that fraction along those springs, so its
      rest length is the gauge length at any h where the body allows (a uniform strain
      reads the same as with whole springs; an opening delta inside it reads delta /
      gauge_length). A spring longer than the gauge is its own gauge (w = 0), as with
      'nearest'; where the body ends before the part spring, that end has none (w = 0)."""
    if fit not in GAUGE_FITS:
        raise ValueError(f"unknown gauge fit {fit!r}; expected one of {GAUGE_FITS}")
    grid = np.asarray(lattice.node_grid, dtype=np.int64)
    n = lattice.node_count
    sn = lattice.spring_nodes.astype(np.int64)
    ns = len(sn)
    lut = np.full(tuple(grid.max(axis=0) + 3), -1, dtype=np.int64)
    lut[tuple((grid + 1).T)] = np.arange(n)
    keys = sn[:, 0] * n + sn[:, 1]
    order = np.argsort(keys)
    skeys = keys[order]

    def spring_between(u, v):
        lo, hi = np.minimum(u, v), np.maximum(u, v)
        k = lo * n + hi
        i = np.clip(np.searchsorted(skeys, k), 0, ns - 1)
        return np.where((u >= 0) & (v >= 0) & (skeys[i] == k), order[i], -1)

    e = grid[sn[:, 1]] - grid[sn[:, 0]]
    half = (gauge_length / lattice.spring_rest_length - 1.0) / 2.0  # springs on each side
    if fit == "nearest":
        # ties (g = 4 L0: chains of 3 and 5 equally far) go to the longer chain, robust to
        # the last bit of L0
        k = np.maximum(0, np.floor(half + 0.5 + 1e-9))
        frac = np.zeros(ns)
    else:
        k = np.maximum(0, np.floor(half + 1e-9))
        frac = np.where(half > 0.0, half - k, 0.0)
        frac[frac < 1e-9] = 0.0
    k = k.astype(np.int64)
    a, b = sn[:, 0].copy(), sn[:, 1].copy()
    a2, b2, wa, wb = a.copy(), b.copy(), np.zeros(ns), np.zeros(ns)
    owners, members, weights = [np.arange(ns)], [np.arange(ns)], [np.ones(ns)]

    def step_from(end, sign):
        g = grid[end] + sign * e + 1
        inside = np.all((g >= 0) & (g < np.array(lut.shape)), axis=1)
        nxt = np.full(ns, -1, dtype=np.int64)
        nxt[inside] = lut[tuple(g[inside].T)]
        return nxt, spring_between(end, nxt)

    for end, far, w, sign in ((a, a2, wa, -1), (b, b2, wb, 1)):
        active = k > 0
        took = np.zeros(ns, dtype=np.int64)  # whole springs this side holds
        for step in range(int(k.max(initial=0))):
            nxt, spr = step_from(end, sign)
            ok = active & (step < k) & (spr >= 0)
            owners.append(np.nonzero(ok)[0])
            members.append(spr[ok])
            weights.append(np.ones(int(ok.sum())))
            end[ok] = nxt[ok]
            took[ok] += 1
            active &= ok
        # the part spring beyond the whole ones, where this side holds all k of them
        want = (frac > 0.0) & (took == k)
        if want.any():
            nxt, spr = step_from(end, sign)
            ok = want & (spr >= 0)
            owners.append(np.nonzero(ok)[0])
            members.append(spr[ok])
            weights.append(frac[ok])
            far[ok] = nxt[ok]
            w[ok] = frac[ok]
        far[w == 0.0] = end[w == 0.0]
    pa, pb = gauge_points(lattice.node_position, a, b, a2, b2, wa, wb)
    rest = np.linalg.norm(pb - pa, axis=1)
    owner, member = np.concatenate(owners), np.concatenate(members)
    weight = np.concatenate(weights)
    srt = np.lexsort((member, owner))
    offsets = np.zeros(ns + 1, dtype=np.int64)
    np.cumsum(np.bincount(owner, minlength=ns), out=offsets[1:])
    return GaugeChains(a, b, rest, offsets, member[srt], a2, b2, wa, wb, weight[srt])


def chains_through(offsets, members, springs) -> np.ndarray:
    """The springs whose gauge chain holds any of ``springs`` (each once, sorted)."""
    owner = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    return np.unique(owner[np.isin(members, springs)])


# --- the band across a gauge (drying.gauge_band) -------------------------------------------

def band_companions(x_rest: np.ndarray, spring_nodes: np.ndarray, node_depth: np.ndarray,
                    cell_size: float, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The springs whose gauge stretches a spring's criterion averages (``drying.gauge_band``):
    for spring s, every spring parallel to it whose middle lies in s's cross-section (the
    plane through s's middle across it), within ``radius`` of s's middle, at the same depth
    below the drying faces (the mean of its nodes' ``node_depth``, to 1e-6 h) -- s itself
    included. On a lattice whose springs' middles lie on the half-cell grid (every lattice
    ``build_box`` and the shape builders make), found by looking the grid offsets up, not
    by pairs. Returns (offsets (S + 1,), members) as int32 CSR, each row sorted."""
    x = np.asarray(x_rest, np.float64)
    sn = np.asarray(spring_nodes, np.int64)
    ns = len(sn)
    h = float(cell_size)
    e = x[sn[:, 1]] - x[sn[:, 0]]
    d = e / np.linalg.norm(e, axis=1)[:, None]
    # direction classes, sign-free: the first clearly non-zero component made positive
    first = np.argmax(np.abs(d) > 1e-6, axis=1)
    sign = np.sign(d[np.arange(ns), first])
    dc = np.rint(d * sign[:, None] * 1e6).astype(np.int64)
    _, cls = np.unique(dc, axis=0, return_inverse=True)
    cls = cls.ravel()
    mid = 0.5 * (x[sn[:, 0]] + x[sn[:, 1]])
    q = np.rint(2.0 * (mid - mid.min(axis=0)) / h).astype(np.int64)  # half cells
    if np.abs(q * 0.5 * h + mid.min(axis=0) - mid).max() > 1e-6 * h:
        raise ValueError("band_companions needs springs whose middles lie on the half-cell grid")
    depth = np.asarray(node_depth, np.float64)
    sd = 0.5 * (depth[sn[:, 0]] + depth[sn[:, 1]])
    r = int(np.floor(2.0 * radius / h + 1e-9))
    span = q.max(axis=0) + 2 * r + 3

    def key(c, qq):  # one int64 per (class, half-cell position), offsets of -r..r kept positive
        qq = qq + r + 1
        return ((c * span[0] + qq[:, 0]) * span[1] + qq[:, 1]) * span[2] + qq[:, 2]

    keys = key(cls, q)
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    grid = np.arange(-r, r + 1)
    offs = np.stack(np.meshgrid(grid, grid, grid, indexing="ij"), axis=-1).reshape(-1, 3)
    offs = offs[(offs * offs).sum(axis=1) * (0.5 * h) ** 2 <= radius * radius + 1e-12 * h * h]
    rows, cols = [np.arange(ns)], [np.arange(ns)]
    for c in range(cls.max() + 1):
        mine = np.nonzero(cls == c)[0]
        dirc = d[mine[0]]
        for o in offs:
            if not o.any() or abs(float(o @ dirc)) > 1e-9:  # s itself; out of the cross-section
                continue
            k = key(np.full(len(mine), c), q[mine] + o)
            at = np.minimum(np.searchsorted(sorted_keys, k), ns - 1)
            hit = sorted_keys[at] == k
            other = order[at[hit]]
            same = mine[hit]
            deep = np.abs(sd[other] - sd[same]) <= 1e-6 * h
            both_inf = np.isinf(sd[other]) & np.isinf(sd[same])
            keep = deep | both_inf
            rows.append(same[keep])
            cols.append(other[keep])
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    srt = np.lexsort((cols, rows))
    rows, cols = rows[srt], cols[srt]
    offsets = np.zeros(ns + 1, np.int64)
    np.add.at(offsets, rows + 1, 1)
    return np.cumsum(offsets).astype(np.int32), cols.astype(np.int32)


# --- the cohesive spring (drying.threshold_scaling = 'cohesive') --------------------------

def teeth_tables(ductility: float, teeth: int) -> tuple[np.ndarray, np.ndarray]:
    """The saw-tooth of a linearly softening spring (sequentially linear analysis: Rots et
    al., 2008, and the lattice models built on it). Strains are in units of the spring's
    peak strain eps_c = C(A) - 1; the force envelope falls linearly from the peak (1, 1)
    to zero at ``ductility`` g = eps_f / eps_c. Tooth i (0 .. teeth - 1) reaches the
    envelope at strain rho_i = 1 + (g - 1) i / teeth with the secant stiffness factor
    s_i = (g - rho_i) / ((g - 1) rho_i) (s_0 = 1: the intact spring); a spring past tooth
    i's strain moves to tooth i + 1, past the last one it breaks. Returns (rho, s); g = 1
    (or one tooth) is the brittle spring of the paper: ([1], [1])."""
    if ductility <= 1.0 + 1e-12 or teeth <= 1:
        return np.ones(1), np.ones(1)
    g = float(ductility)
    rho = 1.0 + (g - 1.0) * np.arange(teeth) / teeth
    s = (g - rho) / ((g - 1.0) * rho)
    return rho, s


def teeth_work(ductility: float, teeth: int) -> float:
    """The work a saw-tooth spring dissipates from intact to broken, over the brittle
    spring's 1/2 k eps_c^2: sum_i (s_i - s_{i+1}) rho_i^2 with s_teeth = 0 (each jump
    frees the energy the lost stiffness held; the last frees all that is left). 1 for
    the brittle spring; it tends to g (the triangle under the envelope) as teeth grow."""
    rho, s = teeth_tables(ductility, teeth)
    drop = s - np.append(s[1:], 0.0)
    return float(np.sum(drop * rho * rho))


def crack_band_ductility(h: float, h_ref: float, teeth: int) -> float:
    """The ductility g whose saw-tooth dissipates h_ref / h times the brittle spring's
    work, so a crack costs the same energy per area as at the reference cell h_ref (the
    crack band argument, Bazant and Oh, 1983: a crack is one cell wide, so the energy a
    cell dissipates per area, ~ h x work per volume, must not fall with h). 1 (brittle)
    where h >= h_ref: a coarser lattice cannot be made more brittle than the paper's by
    softening. Bisection: teeth_work rises monotonically with g."""
    want = h_ref / h
    if want <= 1.0 + 1e-12 or teeth <= 1:
        return 1.0
    lo, hi = 1.0, 2.0
    while teeth_work(hi, teeth) < want:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if teeth_work(mid, teeth) < want:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
