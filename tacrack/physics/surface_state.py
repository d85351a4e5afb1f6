"""Which springs are surface, and how breaks expose new surface (MODEL.md section 4).

Our definition (the paper gives none for a tet lattice): a tet is intact while
all 6 of its springs are alive and it shares a face with another intact tet; an
exposed triangle is a face of an intact tet that no other intact tet shares; a
surface spring is an edge of an exposed triangle. Springs that no intact tet
holds any more are released (see ``break_springs``). Surface is for good: a
spring once exposed keeps drying. Faces lying on the table are exposed but dry
only if the scene says the base dries.

Functions over the state's host arrays (``tet_intact``, ``face_intact_tets``,
``spring_alive``, ``spring_surface``, ``spring_released``); plain numpy. The
lattice lookups come from ``lattice.topology`` (tacrack.physics.topology).
"""
from __future__ import annotations

import numpy as np

from tacrack.physics.topology import fragments, topology


def initial_surface(lattice, face_dries: np.ndarray):
    """(tet_intact, face_intact_tets, spring_surface) of the whole, unbroken body."""
    tet_intact = np.ones(lattice.tet_count, dtype=bool)
    face_intact = lattice.face_tet_count.astype(np.int32).copy()
    surface = np.zeros(lattice.spring_count, dtype=bool)
    exposed = np.nonzero((face_intact == 1) & face_dries)[0]
    surface[lattice.face_springs[exposed].ravel()] = True
    return tet_intact, face_intact, surface


def break_springs(lattice, state, face_dries: np.ndarray, springs,
                  fixed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Break ``springs`` for good in the state's host arrays. Returns (springs that have
    just become surface, springs released as debris); the caller marks them changed.

    Debris (our choice, so that no mechanism is left for the solver): an intact tet
    that no longer shares a face with another intact tet hangs by an edge or a vertex
    and can swing freely; it crumbles (stops being intact). A spring that no intact
    tet holds any more is a loose strand of nothing and is released: it stops
    carrying load, like a broken one, but is counted apart.

    ``fixed`` (nodes that hold a piece: fully held, anchored or frozen), when given, extends
    the rule from a lone tet to a crumb: a face-connected piece of at most ``CRUMB_TETS``
    intact tets with no fixed node that meets the rest of the body only along a line (an
    edge or a vertex), or not at all, swings on it as a lone tet does, and crumbles too
    (``hanging_crumbs``)."""
    alive, surface = state.host["spring_alive"], state.host["spring_surface"]
    tet_intact, face_intact = state.host["tet_intact"], state.host["face_intact_tets"]
    springs = np.unique(np.asarray(springs, dtype=np.int64))
    springs = springs[alive[springs]]
    empty = np.zeros(0, dtype=np.int64)
    if len(springs) == 0:
        return empty, empty
    topo = topology(lattice)
    alive[springs] = False
    tets = np.unique(topo.tets_of_springs(springs))
    tets = tets[tet_intact[tets]]
    changed = []
    while len(tets):
        tet_intact[tets] = False
        changed.append(tets)
        np.subtract.at(face_intact, lattice.tet_faces[tets].ravel(), 1)
        # intact neighbours (through any node of the changed tets) left without an intact
        # face neighbour crumble too
        near = np.unique(topo.tets_of_nodes(np.unique(lattice.tet_nodes[tets].ravel())))
        near = near[tet_intact[near]]
        lonely = (face_intact[lattice.tet_faces[near]] == 1).all(axis=1)
        tets = near[lonely]
        if not len(tets) and fixed is not None:  # no lone tet left: a crumb near any change?
            done = np.unique(np.concatenate(changed))
            near = topo.tets_of_nodes(np.unique(lattice.tet_nodes[done].ravel()))
            tets = hanging_crumbs(lattice, topo, tet_intact, near, fixed)
    changed = np.unique(np.concatenate(changed))
    cand = np.unique(lattice.tet_springs[changed].ravel())
    cand = cand[alive[cand]]
    held = _held_by_intact_tet(topo, tet_intact, cand)
    released = cand[~held]
    alive[released] = False
    faces = np.unique(lattice.tet_faces[changed].ravel())
    exposed = faces[(face_intact[faces] == 1) & face_dries[faces]]
    fs = np.unique(lattice.face_springs[exposed].ravel())
    new = fs[alive[fs] & ~surface[fs]]
    surface[new] = True
    state.host["spring_released"][released] = True
    return new, released


CRUMB_TETS = 5
"""the largest crumb (``hanging_crumbs``): a lattice cell's worth of tets. A larger piece
hanging by a hinge stays until a relaxation stalls on it, then freezes
(``QuasiStatic.relax``)"""


def hanging_crumbs(lattice, topo, tet_intact, start, fixed, max_tets: int = CRUMB_TETS):
    """The tets of the crumbs near the intact tets ``start``. Intact tets joined through
    shared faces make pieces; a piece of at most ``max_tets`` tets is small, a larger one is
    taken as held. A small piece is held when one of its nodes is ``fixed``, or when it
    shares three nodes off one line with what is held (the large pieces, and small pieces
    held before it, to the fixpoint); the small pieces that are not held are crumbs. Springs
    have no bending stiffness, so a crumb turns freely about the line it hangs by, alone or
    in a chain of crumbs hinged to each other: the relaxation has no stiffness to find its
    rest by, and Newton's steps swing it to and fro (measured on the 2 cm layer at 102 h: 99 %
    of the residual on the three free nodes of two tets hanging by an edge, 23-37 Newton
    iterations a relaxation; 59 on a chain of six two-tet pieces). A small piece that
    shares no node (a crumb come off whole) is a crumb too, as a lone tet come off is. Taking
    tets away never makes a crumb stop being one, so the result does not depend on the order
    the rules are applied in. (N,) tet indices, possibly empty.

    The pieces near ``start`` are found in the region ``max_tets - 1`` face steps around it
    (a piece of ``max_tets`` tets is that wide at most): its face-connected parts with no
    intact face neighbour outside it are whole pieces. The small pieces that share nodes
    with them are found in turn, each by a walk of at most ``max_tets`` tets."""
    empty = np.zeros(0, dtype=np.int64)
    start = np.unique(np.asarray(start, dtype=np.int64))
    start = start[tet_intact[start]]
    if not len(start):
        return empty
    seen = np.zeros(len(tet_intact), dtype=bool)
    seen[start] = True
    frontier = start
    for _ in range(max_tets - 1):
        nb = _face_neighbours(lattice, topo, tet_intact, frontier).ravel()
        nb = np.unique(nb[nb >= 0])
        nb = nb[~seen[nb]]
        if not len(nb):
            break
        seen[nb] = True
        frontier = nb
    region = np.nonzero(seen)[0]
    local = np.full(len(tet_intact), -2, dtype=np.int64)
    local[region] = np.arange(len(region))
    other = _face_neighbours(lattice, topo, tet_intact, region)
    inside = (other >= 0) & (local[np.maximum(other, 0)] >= 0)
    rows = np.repeat(np.arange(len(region)), 4).reshape(-1, 4)
    pairs = np.stack([rows[inside], local[other[inside]]], axis=1)
    lab = fragments(len(region), pairs, np.ones(len(pairs), dtype=bool))
    open_ = np.zeros(len(region), dtype=bool)
    open_[np.unique(lab[((other >= 0) & ~inside).any(axis=1)])] = True
    size = np.bincount(lab, minlength=len(region))
    small = ~open_[lab] & (size[lab] <= max_tets)
    if not small.any():
        return empty
    # piece of each tet looked at: >= 0 a small piece's number, -1 large, -2 not looked at
    piece_of = local  # reused: outside the region it is -2 already
    piece_of[region] = -1
    pieces = []
    for c in np.unique(lab[small]):
        tets = region[lab == c]
        piece_of[tets] = len(pieces)
        pieces.append(tets)
    nodes, arounds = [], []  # per small piece: its nodes, the intact tets at them
    k = 0
    while k < len(pieces):  # the small pieces that share nodes with these, in turn
        nd = np.unique(lattice.tet_nodes[pieces[k]].ravel())
        around = np.unique(topo.tets_of_nodes(nd))
        around = around[tet_intact[around]]
        nodes.append(nd)
        arounds.append(around)
        for t in around[piece_of[around] == -2]:
            if piece_of[t] != -2:
                continue  # met by an earlier walk
            tets = _small_piece(lattice, topo, tet_intact, t, max_tets)
            if tets is None:
                piece_of[t] = -1
            else:
                piece_of[tets] = len(pieces)
                pieces.append(tets)
        k += 1
    held = np.array([bool(fixed[nd].any()) for nd in nodes])
    h = float(lattice.cell_size)
    changed = True
    while changed:
        changed = False
        for i in np.nonzero(~held)[0]:
            p = piece_of[arounds[i]]
            by = (p < 0) | ((p >= 0) & held[np.maximum(p, 0)])  # a large piece or a held one
            t = arounds[i][by & (p != i)]
            pts = np.intersect1d(nodes[i], lattice.tet_nodes[t].ravel())
            if len(pts) > 2:
                q = lattice.node_position[pts]
                if np.linalg.svd(q - q.mean(axis=0), compute_uv=False)[1] > 1e-6 * h:
                    held[i] = changed = True
    out = [pieces[i] for i in np.nonzero(~held)[0]]
    return np.concatenate(out) if out else empty


def _face_neighbours(lattice, topo, tet_intact, tets) -> np.ndarray:
    """(len(tets), 4) the intact tet across each face of ``tets``, -1 where none."""
    ft = topo.face_tets[lattice.tet_faces[tets]]  # (R, 4, 2)
    other = np.where(ft[..., 0] == np.asarray(tets)[:, None], ft[..., 1], ft[..., 0])
    has = other >= 0
    has[has] = tet_intact[other[has]]
    return np.where(has, other, -1)


def _small_piece(lattice, topo, tet_intact, t, max_tets):
    """The piece (face-connected intact tets) of intact tet ``t`` if it has at most
    ``max_tets`` tets, else None."""
    piece = np.array([t], dtype=np.int64)
    frontier = piece
    while len(frontier):
        nb = _face_neighbours(lattice, topo, tet_intact, frontier).ravel()
        nb = np.setdiff1d(nb[nb >= 0], piece)
        piece = np.concatenate([piece, nb])
        if len(piece) > max_tets:
            return None
        frontier = nb
    return piece


def _held_by_intact_tet(topo, tet_intact, springs: np.ndarray) -> np.ndarray:
    off = topo.spring_tet_offset
    counts = off[springs + 1] - off[springs]
    flags = tet_intact[topo.tets_of_springs(springs)].astype(np.int64)
    held = np.zeros(len(springs), dtype=np.int64)
    np.add.at(held, np.repeat(np.arange(len(springs)), counts), flags)
    return held > 0
