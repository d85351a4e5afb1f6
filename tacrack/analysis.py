"""Crack features read off a run, so that scene tests assert them through numbers
(MODEL.md section 7: cracks across free faces, cracks rising from the bottom of the
side faces, cracks across the plate's long axis near the table edge)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CubeCracks:
    top_face_breaks: int
    """broken springs lying in the top face"""
    side_face_breaks: int
    """broken springs lying in a side face"""
    side_breaks_above_foot: int
    """side-face breaks wholly above the lowest quarter of the height"""
    rise_fraction: float
    """height reached by the tallest side crack that starts at the bottom row of cells, over the height"""
    rising_cracks: int
    """side cracks that start at the bottom row and reach a quarter of the height"""
    top_middle_breaks: int = 0
    """top-face breaks in the face's middle: farther than a quarter of its side from every
    edge (the central square, a quarter of its area). Cracks that run across the face pass
    through it; cracks that only cut in from the edges do not reach it"""


def _on_plane(x, axis, value, tol):
    return np.abs(x[:, axis] - value) < tol


def _components_8(mask: np.ndarray) -> list[np.ndarray]:
    """8-connected components of a 2-D boolean array, as arrays of (row, col)."""
    seen = np.zeros_like(mask, dtype=bool)
    out = []
    rows, cols = mask.shape
    for r0, c0 in zip(*np.nonzero(mask)):
        if seen[r0, c0]:
            continue
        stack, comp = [(r0, c0)], []
        seen[r0, c0] = True
        while stack:
            r, c = stack.pop()
            comp.append((r, c))
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    rr, cc = r + dr, c + dc
                    if 0 <= rr < rows and 0 <= cc < cols and mask[rr, cc] and not seen[rr, cc]:
                        seen[rr, cc] = True
                        stack.append((rr, cc))
        out.append(np.array(comp))
    return out


def side_crack_map(x_rest: np.ndarray, spring_nodes: np.ndarray, broken: np.ndarray,
                   cell_size: float, axis: int, value: float) -> np.ndarray:
    """Cracked cells of one vertical side face (the plane x[axis] = value): a boolean
    (height cells, width cells) map, a cell being cracked when a broken spring lies in
    it (a face diagonal, or an edge on its border)."""
    tol = 1e-6 * cell_size
    lo = x_rest.min(axis=0)
    other = 1 - axis
    on = np.abs(x_rest[:, axis] - value) < tol
    a, b = spring_nodes[broken, 0], spring_nodes[broken, 1]
    sel = on[a] & on[b]
    nu = int(round((x_rest[:, other].max() - lo[other]) / cell_size))
    nz = int(round((x_rest[:, 2].max() - lo[2]) / cell_size))
    grid = np.zeros((nz, nu), dtype=bool)
    for i, j in zip(a[sel], b[sel]):
        u = (np.array([x_rest[i, other], x_rest[j, other]]) - lo[other]) / cell_size
        z = (np.array([x_rest[i, 2], x_rest[j, 2]]) - lo[2]) / cell_size
        u0, u1 = int(round(u.min())), int(round(u.max()))
        z0, z1 = int(round(z.min())), int(round(z.max()))
        us = [u0] if u1 > u0 else [u0 - 1, u0]
        zs = [z0] if z1 > z0 else [z0 - 1, z0]
        for zz in zs:
            for uu in us:
                if 0 <= zz < nz and 0 <= uu < nu:
                    grid[zz, uu] = True
    return grid


def cube_cracks(x_rest: np.ndarray, spring_nodes: np.ndarray, broken: np.ndarray,
                cell_size: float) -> CubeCracks:
    """Classify broken springs of a box by the face they lie in (rest positions).
    Side cracks are read off each side face's crack map (``side_crack_map``): a crack
    rising from the bottom is an 8-connected group of cracked cells that touches the
    bottom row."""
    tol = 1e-6 * cell_size
    lo, hi = x_rest.min(axis=0), x_rest.max(axis=0)
    height = hi[2] - lo[2]
    a, b = spring_nodes[broken, 0], spring_nodes[broken, 1]
    top = _on_plane(x_rest, 2, hi[2], tol)
    on_top = top[a] & top[b]
    n_top = int(on_top.sum())
    mid = 0.5 * (x_rest[a[on_top], :2] + x_rest[b[on_top], :2])
    quarter = 0.25 * (hi[:2] - lo[:2])
    n_middle = int(np.all((mid > lo[:2] + quarter) & (mid < hi[:2] - quarter), axis=1).sum())
    side_total = 0
    above = 0
    best_rise = 0.0
    rising = 0
    for ax in (0, 1):
        for v in (lo[ax], hi[ax]):
            mask = _on_plane(x_rest, ax, v, tol)
            on = mask[a] & mask[b]
            side_total += int(on.sum())
            za, zb = x_rest[a[on], 2], x_rest[b[on], 2]
            above += int((np.minimum(za, zb) > lo[2] + 0.25 * height + tol).sum())
            grid = side_crack_map(x_rest, spring_nodes, broken, cell_size, ax, v)
            for comp in _components_8(grid):
                if comp[:, 0].min() == 0:
                    rise = (comp[:, 0].max() + 1) * cell_size / height
                    best_rise = max(best_rise, rise)
                    if rise >= 0.25:
                        rising += 1
    return CubeCracks(n_top, side_total, above, float(best_rise), rising, n_middle)


@dataclass(frozen=True)
class PlateCracks:
    breaks_near_edge: int
    """broken springs within ``band`` of the table edge (along x)"""
    breaks_elsewhere: int
    across_fraction: float
    """fraction of the plate's width (y) spanned by broken springs near the edge"""


def plate_cracks(x_rest: np.ndarray, spring_nodes: np.ndarray, broken: np.ndarray,
                 edge_x: float, band: float) -> PlateCracks:
    mid = 0.5 * (x_rest[spring_nodes[broken, 0]] + x_rest[spring_nodes[broken, 1]])
    near = np.abs(mid[:, 0] - edge_x) <= band
    width = x_rest[:, 1].max() - x_rest[:, 1].min()
    if near.any():
        ys = mid[near, 1]
        across = (ys.max() - ys.min()) / width
    else:
        across = 0.0
    return PlateCracks(int(near.sum()), int((~near).sum()), float(across))



def ligament(spring_nodes: np.ndarray, intact: np.ndarray, ends_a: np.ndarray,
             ends_b: np.ndarray) -> int:
    """The fewest intact springs whose breaking would cut the body in two between the node
    sets ``ends_a`` and ``ends_b`` (boolean masks): the weakest section's intact springs,
    wherever it lies and however a crack wanders through it (by the max-flow min-cut
    theorem: the most spring-disjoint paths from one end to the other, found one at a time
    by breadth-first search, each spring carrying one unit either way). 0 once the ends are
    apart. For a plate that breaks at the table edge, its value over its value at 0 h is how
    much of the section is left."""
    n = len(ends_a)
    src, dst = n, n + 1
    # residual arcs in pairs: arc a's reverse is a ^ 1. A spring carries one unit either way
    # (two arcs of capacity 1, each the other's reverse); an end link as much as its springs
    # let through, and nothing back
    cap, to, adj = [], [], [[] for _ in range(n + 2)]
    big = 2 * int(intact.sum()) + 1

    def link(u, v, forward, back):
        adj[u].append(len(cap))
        cap.append(forward)
        to.append(v)
        adj[v].append(len(cap))
        cap.append(back)
        to.append(u)

    for i, j in spring_nodes[intact].tolist():
        link(i, j, 1, 1)
    for i in np.nonzero(ends_a)[0].tolist():
        link(src, i, big, 0)
    for i in np.nonzero(ends_b)[0].tolist():
        link(i, dst, big, 0)
    flow = 0
    while True:
        parent = [-1] * (n + 2)
        parent[src] = -2
        queue = [src]
        for u in queue:
            if u == dst:
                break
            for a in adj[u]:
                v = to[a]
                if cap[a] > 0 and parent[v] == -1:
                    parent[v] = a
                    queue.append(v)
        if parent[dst] == -1:
            return flow
        v = dst
        while v != src:
            a = parent[v]
            cap[a] -= 1
            cap[a ^ 1] += 1
            v = to[a ^ 1]
        flow += 1


@dataclass(frozen=True)
class FaceStats:
    cracked_fraction: float
    """broken springs lying in the face over the face's springs"""
    spacing_cm: float
    """mean crack spacing along the face's grid lines: line length over crack crossings
    (a run of neighbouring cut edges on a line is one crossing); inf without a crack"""
    crossings: int


def broken_by(breaks, spring_count: int, time_h: float) -> np.ndarray:
    """Bool mask (spring_count,) of the springs broken at or before ``time_h``, from a run's
    break events (``RunResult.breaks``: objects with ``time_h`` and ``springs``)."""
    broken = np.zeros(spring_count, dtype=bool)
    for ev in breaks:
        if ev.time_h <= time_h + 1e-9:
            broken[ev.springs] = True
    return broken


def face_stats(x_rest: np.ndarray, spring_nodes: np.ndarray, broken: np.ndarray,
               cell_size: float, axis: int, value: float, merge_cm: float = 0.0) -> FaceStats:
    """Crack statistics of one plane face (x[axis] = value) of a box body. A crack that
    crosses a grid line of the face cuts the cube edge on that line there. Cut edges on a
    line closer than ``merge_cm`` (and neighbouring ones, always) count as one crossing: a
    physical width under which parallel cuts are one crack band, the same at every h."""
    tol = 1e-6 * cell_size
    on = np.abs(x_rest[:, axis] - value) < tol
    in_face = on[spring_nodes[:, 0]] & on[spring_nodes[:, 1]]
    n_face = int(in_face.sum())
    frac = float((broken & in_face).sum()) / max(1, n_face)
    grid = np.round(x_rest / cell_size).astype(np.int64)
    length, crossings = 0.0, 0
    for u in (a for a in range(3) if a != axis):
        v = 3 - axis - u
        # by the grid, so a jittered lattice's edges count too (geometry.jitter)
        d = grid[spring_nodes[:, 1]] - grid[spring_nodes[:, 0]]
        along = in_face & (np.abs(d[:, u]) == 1) & (d[:, v] == 0)
        g0 = np.minimum(grid[spring_nodes[:, 0], u], grid[spring_nodes[:, 1], u])
        rows = grid[spring_nodes[:, 0], v]
        for r in np.unique(rows[along]):
            sel = along & (rows == r)
            pos = np.sort(g0[sel & broken])
            length += sel.sum() * cell_size
            if len(pos):
                gap = np.diff(pos)
                crossings += 1 + int(((gap > 1) & (gap * cell_size > merge_cm + tol)).sum())
    return FaceStats(frac, length / crossings if crossings else math.inf, crossings)


def box_face_stats(x_rest: np.ndarray, spring_nodes: np.ndarray, broken: np.ndarray,
                   cell_size: float) -> dict:
    """The crack statistics of a box body's top face (z = max) and of the mean of its four
    sides: cracked fraction and spacing (``face_stats``; sides without a crack left out of
    the mean spacing, inf when none has one)."""
    lo, hi = x_rest.min(0), x_rest.max(0)
    top = face_stats(x_rest, spring_nodes, broken, cell_size, 2, hi[2])
    sides = [face_stats(x_rest, spring_nodes, broken, cell_size, ax, v)
             for ax in (0, 1) for v in (lo[ax], hi[ax])]
    finite = [f.spacing_cm for f in sides if math.isfinite(f.spacing_cm)]
    return {"top_frac": top.cracked_fraction, "top_spacing": top.spacing_cm,
            "side_frac": float(np.mean([f.cracked_fraction for f in sides])),
            "side_spacing": float(np.mean(finite)) if finite else math.inf}


def open_fraction(x_rest: np.ndarray, x: np.ndarray, spring_nodes: np.ndarray,
                  broken: np.ndarray, natural: np.ndarray, cell_size: float, axis: int,
                  value: float) -> float:
    """How much of the face is open crack, measured along its grid lines: the openings of
    the broken edges on them (current length less natural length, never below 0) over the
    lines' rest length. The crack intensity of desiccation studies read along lines; it
    is the cracks' opening, a physical length, so it does not grow with the number of
    springs a crack cuts."""
    tol = 1e-6 * cell_size
    on = np.abs(x_rest[:, axis] - value) < tol
    a, b = spring_nodes[:, 0], spring_nodes[:, 1]
    grid = np.round(x_rest / cell_size).astype(np.int64)  # a jittered lattice's too
    along = on[a] & on[b] & (np.abs(grid[b] - grid[a]).sum(axis=1) == 1)
    if not along.any():
        return 0.0
    cut = along & broken
    opening = np.maximum(0.0, np.linalg.norm(x[b[cut]] - x[a[cut]], axis=1) - natural[cut])
    rest = np.linalg.norm(x_rest[b[along]] - x_rest[a[along]], axis=1)
    return float(opening.sum() / rest.sum())


def _face_pixels(x_rest: np.ndarray, spring_nodes: np.ndarray, broken: np.ndarray,
                 cell_size: float, axis: int, value: float, pixel_cm: float):
    """The pixel map of ``cracked_area_fraction``: (marked, ext, (u, v)), ``marked[i, j]``
    true where the middle of a broken spring lying in the plane face x[axis] = value falls in
    pixel (i, j) along the face's axes (u, v) (u < v), counted from the face's lower corner;
    ``ext`` the face's extent along (u, v). None where no spring lies in the face."""
    tol = 1e-6 * cell_size
    on = np.abs(x_rest[:, axis] - value) < tol
    a, b = spring_nodes[:, 0], spring_nodes[:, 1]
    in_face = on[a] & on[b]
    if not in_face.any():
        return None
    u, v = (ax for ax in range(3) if ax != axis)
    face = x_rest[on]
    lo = face[:, [u, v]].min(0)
    ext = face[:, [u, v]].max(0) - lo
    counts = np.maximum(1, np.ceil(ext / pixel_cm - 1e-9).astype(np.int64))
    cut = in_face & broken
    mid = 0.5 * (x_rest[a[cut]] + x_rest[b[cut]])[:, [u, v]] - lo
    idx = np.minimum(np.floor(mid / pixel_cm + 1e-9).astype(np.int64), counts - 1)
    marked = np.zeros(counts, dtype=bool)
    marked[idx[:, 0], idx[:, 1]] = True
    return marked, ext, (u, v)


def cracked_area_fraction(x_rest: np.ndarray, spring_nodes: np.ndarray, broken: np.ndarray,
                          cell_size: float, axis: int, value: float,
                          pixel_cm: float = 0.25) -> float:
    """The cracked fraction of a plane face (x[axis] = value) read at a fixed physical
    resolution: the face is cut into square pixels of side ``pixel_cm`` from its lower corner
    (the last row and column cut short where the face is not a whole number of pixels), and
    a pixel counts as cracked when the middle of a broken spring lying in the face falls in
    it (ties go to the pixel above: floor). The fraction of cracked pixels, weighted by their
    area. Unlike ``FaceStats.cracked_fraction`` (broken springs over the face's springs,
    which for one fixed crack line scales as h: the line cuts ~L / h of ~A / h^2 springs), it
    does not change with the lattice for a crack pattern that does not: a band of parallel
    cuts narrower than a pixel is one cracked strip, as a photograph at that resolution
    shows it. The pixels cover the face's bounding rectangle (a rectangular face: the face
    itself; any other shape counts its rectangle's corners as uncracked area)."""
    found = _face_pixels(x_rest, spring_nodes, broken, cell_size, axis, value, pixel_cm)
    if found is None:
        return 0.0
    marked, ext, _ = found
    # pixel sides along each axis (the last one cut short to the face's edge)
    sides = [np.minimum(pixel_cm, e - pixel_cm * np.arange(c)) for e, c in zip(ext, marked.shape)]
    area = np.outer(sides[0], sides[1])
    return float(area[marked].sum() / area.sum())


@dataclass(frozen=True)
class SurfaceCracks:
    """The crack network on a box's free faces (the top and the four sides), read on pixel
    maps of a fixed physical side (``_face_pixels``, as ``cracked_area_fraction``): the
    paper's "cracks run across faces, over the edges from one face to the next" (MODEL.md
    section 7) as counts that do not change with the lattice for a pattern that does not."""
    top_edge_crossings: int
    """cracks that run over one of the four top edges, from the top face onto a side"""
    vertical_edge_crossings: int
    """cracks that run over one of the four vertical edges, from one side onto the next"""
    top_edge_spacing_cm: float
    """the four top edges' length over their crossings (inf without one): the mean spacing
    of the cracks that run over them"""
    top_spans: int
    """cracks across the top face: its 8-connected groups of cracked pixels that touch two
    opposite edges of it and pass through its middle (the central square, farther than a
    quarter of the side from every edge; a band along one edge touches the two edges
    across its ends, but not the middle)"""
    side_spans: int
    """the same on the four sides together (either pair of opposite edges: a crack from the
    foot to the top edge, or from one vertical edge to the other, through the middle)"""
    top_edge_crossed: float
    """the fraction of the top edges' pixels at which a crack crosses them: where cracks are
    dense, neighbouring crossings merge into one run, and this keeps their extent"""
    per_edge: tuple
    """crossings per edge: the four top edges (x-, x+, y-, y+ side), then the vertical edges
    at (x-, y-), (x-, y+), (x+, y-), (x+, y+)"""
    top_gap_mean_cm: float = math.nan
    """the mean gap between neighbouring cracks along the top face's pixel rows and columns
    (a run of cracked pixels is one crack, at its middle; gaps to the face's edges left out;
    nan with fewer than two gaps)"""
    top_gap_cv: float = math.nan
    """those gaps' coefficient of variation (standard deviation over mean): 0 for evenly
    spaced cracks, 1 for cracks placed at random (exponential gaps; 0.85 on pixels, where
    cracks in neighbouring pixels merge: 200 random columns of 4000); the paper's "roughly
    equally spaced" as a number"""


def _runs(flags: np.ndarray) -> int:
    """Runs of consecutive true values."""
    f = np.asarray(flags, dtype=bool)
    return int(f[0]) + int((f[1:] & ~f[:-1]).sum()) if len(f) else 0


def _run_gaps(marked: np.ndarray) -> np.ndarray:
    """Gaps, in pixels, between the middles of neighbouring runs of true values along each
    row and each column of a 2-D map."""
    gaps = []
    for lines in (marked, marked.T):
        for line in lines:
            f = np.concatenate(([False], line, [False]))
            starts = np.nonzero(f[1:] & ~f[:-1])[0]
            ends = np.nonzero(~f[1:] & f[:-1])[0]
            mids = 0.5 * (starts + ends - 1)
            gaps.extend(np.diff(mids))
    return np.asarray(gaps, dtype=float)


def _reaches(grid: np.ndarray, s: int, depth: int) -> bool:
    """Whether cracked pixels lead from the edge row's pixel ``grid[s, 0]`` to row ``depth``
    (8-connected) inside the window of columns s - depth .. s + depth: a crack that leaves
    the edge at s and goes at least ``depth`` rows into the face there, not a band along the
    edge that some crack elsewhere joins."""
    if not grid[s, 0]:
        return False
    n = grid.shape[0]
    lo, hi = max(0, s - depth), min(n, s + depth + 1)
    seen = {(s, 0)}
    stack = [(s, 0)]
    while stack:
        i, r = stack.pop()
        if r == depth:
            return True
        for di in (-1, 0, 1):
            for dr in (-1, 0, 1):
                ii, rr = i + di, r + dr
                if lo <= ii < hi and 0 <= rr <= depth and (ii, rr) not in seen and grid[ii, rr]:
                    seen.add((ii, rr))
                    stack.append((ii, rr))
    return False


def surface_cracks(x_rest: np.ndarray, spring_nodes: np.ndarray, broken: np.ndarray,
                   cell_size: float, pixel_cm: float = 0.25,
                   reach_cm: float = 0.5) -> SurfaceCracks:
    """Cracks over the edges and across the faces of a box body (``SurfaceCracks``).

    Each free face is read as a pixel map (side ``pixel_cm``; a pixel is cracked when the
    middle of a broken spring lying in the face falls in it; a spring on an edge lies in
    both faces). A crack crosses the edge between two faces at a pixel s along it when, on
    each face, cracked pixels lead from the edge's pixel at s (on the second face: at s - 1,
    s or s + 1, for a crack that crosses the edge aslant) to the pixel whose centre is at
    least ``reach_cm`` from the edge, inside a window of that depth either side of s (so a
    notch in the edge, or a band along it, is not a crossing); neighbouring crossing pixels
    are one crack. The pixels must not be finer than the cell (``pixel_cm >= cell_size``):
    the middles of the springs a crack cuts lie up to a cell apart, and finer pixels would
    break one crack into dots."""
    if pixel_cm < cell_size * (1 - 1e-9):
        raise ValueError(f"pixel_cm ({pixel_cm:g}) must be at least the cell size "
                         f"({cell_size:g}): finer pixels break a crack into dots")
    lo, hi = x_rest.min(axis=0), x_rest.max(axis=0)
    depth = max(1, int(math.ceil(reach_cm / pixel_cm - 0.5 - 1e-9)))
    faces = {(2, 1): hi[2], (0, 0): lo[0], (0, 1): hi[0], (1, 0): lo[1], (1, 1): hi[1]}
    maps = {}
    for key, value in faces.items():
        found = _face_pixels(x_rest, spring_nodes, broken, cell_size, key[0], value, pixel_cm)
        if found is None:
            raise ValueError("surface_cracks needs a box body: a face has no springs")
        maps[key] = found

    def oriented(face, other):
        """The face's map as grid[s, r]: s along the edge it shares with ``other`` (the
        axis neither face is normal to), r the row counted from that edge."""
        marked, _, (u, v) = maps[face]
        axis, side = other
        g = marked if u != axis else marked.T  # now rows run along the edge axis
        return g[:, ::-1] if side == 1 else g

    def crossed(f1, f2):
        """Per pixel along the edge of f1 and f2: whether a crack crosses it there."""
        g1, g2 = oriented(f1, f2), oriented(f2, f1)
        n = min(g1.shape[0], g2.shape[0])
        if g1.shape[1] <= depth or g2.shape[1] <= depth:
            return np.zeros(n, dtype=bool)
        c1 = np.array([_reaches(g1, s, depth) for s in range(n)])
        c2 = np.array([_reaches(g2, s, depth) for s in range(n)])
        near2 = c2.copy()
        near2[1:] |= c2[:-1]
        near2[:-1] |= c2[1:]
        return c1 & near2

    sides = [(0, 0), (0, 1), (1, 0), (1, 1)]
    top_cut = [crossed((2, 1), f) for f in sides]
    top = [_runs(c) for c in top_cut]
    vertical = [_runs(crossed((0, i), (1, j))) for i in (0, 1) for j in (0, 1)]

    def spans(face):
        marked, ext, _ = maps[face]
        count = 0
        for comp in _components_8(marked):
            r, c = comp[:, 0], comp[:, 1]
            centre = (comp + 0.5) * pixel_cm
            middle = np.all((centre > 0.25 * ext) & (centre < 0.75 * ext), axis=1).any()
            if middle and ((r.min() == 0 and r.max() == marked.shape[0] - 1)
                           or (c.min() == 0 and c.max() == marked.shape[1] - 1)):
                count += 1
        return count

    edge_length = 2 * ((hi[0] - lo[0]) + (hi[1] - lo[1]))
    n_top = sum(top)
    gaps = _run_gaps(maps[(2, 1)][0]) * pixel_cm
    mean = float(gaps.mean()) if len(gaps) >= 2 else math.nan
    cv = float(gaps.std() / mean) if len(gaps) >= 2 else math.nan
    return SurfaceCracks(n_top, sum(vertical),
                         float(edge_length / n_top) if n_top else math.inf,
                         spans((2, 1)), sum(spans(f) for f in sides),
                         float(np.concatenate(top_cut).mean()), tuple(top + vertical),
                         mean, cv)


def surface_net(x_rest: np.ndarray, spring_nodes: np.ndarray, broken: np.ndarray,
                cell_size: float, pixel_cm: float = 0.25) -> np.ndarray:
    """The pixel maps of a box's free faces (``_face_pixels``) unfolded into its net: the
    top face in the middle, each side folded out from the top edge it shares, so that a crack
    that runs over a top edge runs on in the net without a break. An array [i, j] with i
    along x and j along y (pixels of ``pixel_cm``; the sides' rows count down from the top
    edge): 1 cracked, 0 intact, nan outside the net."""
    lo, hi = x_rest.min(axis=0), x_rest.max(axis=0)

    def face(axis, value):
        found = _face_pixels(x_rest, spring_nodes, broken, cell_size, axis, value, pixel_cm)
        if found is None:
            raise ValueError("surface_net needs a box body: a face has no springs")
        return found[0].astype(float)

    top = face(2, hi[2])                  # [x, y]
    xm, xp = face(0, lo[0]), face(0, hi[0])  # [y, z]
    ym, yp = face(1, lo[1]), face(1, hi[1])  # [x, z]
    nx, ny = top.shape
    nz = xm.shape[1]
    net = np.full((nx + 2 * nz, ny + 2 * nz), np.nan)
    net[nz:nz + nx, nz:nz + ny] = top
    net[:nz, nz:nz + ny] = xm.T             # the x- side, its foot farthest out
    net[nz + nx:, nz:nz + ny] = xp.T[::-1]
    net[nz:nz + nx, :nz] = ym
    net[nz:nz + nx, nz + ny:] = yp[:, ::-1]
    return net


def deepest_crack(x_rest: np.ndarray, spring_nodes: np.ndarray, broken: np.ndarray,
                  faces: list[tuple[int, float]]) -> float:
    """Depth [cm] of the deepest broken spring below the drying faces ``faces`` [(axis,
    value)]: the largest, over broken springs, of the distance from the spring's deeper
    end to the nearest of those faces (0 without a break)."""
    if not broken.any():
        return 0.0
    ends = x_rest[spring_nodes[broken]]  # (B, 2, 3)
    dist = np.stack([np.abs(ends[:, :, ax] - val) for ax, val in faces], axis=-1).min(axis=-1)
    return float(dist.max(axis=1).max())
