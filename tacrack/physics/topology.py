"""Lattice connectivity read off the tets, built once per lattice and cached on it.

``lattice.topology`` (a cached property) holds every lookup the surface
bookkeeping, the fragment counter and the renderer need: the two tets of each
face, the tets of each spring, the tets of each node. Plain numpy.

Also here: the one fragment counter (connected components of alive springs), the
face-connected pieces of intact tets, and the exposed faces of an intact-tet set.
"""
from __future__ import annotations

import numpy as np


def _csr(keys: np.ndarray, values: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    order = np.argsort(keys, kind="stable")
    offsets = np.zeros(count + 1, dtype=np.int64)
    np.cumsum(np.bincount(keys, minlength=count), out=offsets[1:])
    return offsets, values[order]


class Topology:
    """Per-lattice lookups (about 0.3 s for 0.5 M tets)."""

    def __init__(self, lattice):
        tet_faces = np.asarray(lattice.tet_faces)
        t = tet_faces.shape[0]
        f = len(lattice.face_nodes)
        s = len(lattice.spring_nodes)
        n = len(lattice.node_position)
        self.tet_count = t
        tet_of_face = np.repeat(np.arange(t, dtype=np.int64), 4)
        off, tets = _csr(tet_faces.ravel().astype(np.int64), tet_of_face, f)
        count = np.diff(off)
        if count.max(initial=0) > 2:
            raise ValueError("a face is shared by more than two tets")
        self.face_tets = np.full((f, 2), -1, dtype=np.int64)
        """the tet(s) of each face; -1 where a boundary face has no second tet"""
        has = count > 0
        self.face_tets[has, 0] = tets[off[:-1][has]]
        two = count == 2
        self.face_tets[two, 1] = tets[off[:-1][two] + 1]
        self.face_pairs = self.face_tets[two]
        """(interior faces, 2): the two tets that share each interior face"""
        self.spring_tet_offset, self.spring_tet = _csr(
            np.asarray(lattice.tet_springs).ravel().astype(np.int64),
            np.repeat(np.arange(t, dtype=np.int64), 6), s)
        """CSR: the tets that contain spring s are spring_tet[offset[s]:offset[s+1]]"""
        self.node_tet_offset, self.node_tet = _csr(
            np.asarray(lattice.tet_nodes).ravel().astype(np.int64),
            np.repeat(np.arange(t, dtype=np.int64), 4), n)

    def tets_of_springs(self, springs: np.ndarray) -> np.ndarray:
        """Every tet that holds one of ``springs`` (with repeats), O(len(springs))."""
        return _gather(self.spring_tet_offset, self.spring_tet, springs)

    def tets_of_nodes(self, nodes: np.ndarray) -> np.ndarray:
        return _gather(self.node_tet_offset, self.node_tet, nodes)


def _gather(offset, values, keys) -> np.ndarray:
    keys = np.asarray(keys, dtype=np.int64)
    lo, hi = offset[keys], offset[keys + 1]
    n = hi - lo
    if n.sum() == 0:
        return np.zeros(0, dtype=values.dtype)
    idx = np.repeat(lo - np.cumsum(np.r_[0, n[:-1]]), n) + np.arange(n.sum())
    return values[idx]


def topology(lattice) -> Topology:
    """The lattice's cached topology (also for lattice-like objects read from a file)."""
    topo = getattr(lattice, "_topology_cache", None)
    if topo is None:
        topo = Topology(lattice)
        object.__setattr__(lattice, "_topology_cache", topo)
    return topo


def intact_from_springs(lattice, spring_alive) -> np.ndarray:
    """(tet_count,) bool: all 6 springs alive. The simulation's own intact set (saved in
    every snapshot as ``tet_intact``) is smaller: it also drops crumbled tets; this rule is
    only the fallback for snapshots written before that key existed."""
    topo = topology(lattice)
    intact = np.ones(topo.tet_count, dtype=bool)
    dead = np.flatnonzero(~np.asarray(spring_alive, dtype=bool))
    intact[topo.tets_of_springs(dead)] = False
    return intact


def exposed_faces(lattice, tet_intact) -> tuple[np.ndarray, np.ndarray]:
    """(face index, owning intact tet) of every exposed face (a face of an intact tet that
    no other intact tet shares), sorted by face index."""
    topo = topology(lattice)
    intact = np.asarray(tet_intact, dtype=bool)
    t0, t1 = topo.face_tets[:, 0], topo.face_tets[:, 1]
    in0 = intact[t0]
    in1 = (t1 >= 0) & intact[np.maximum(t1, 0)]
    faces = np.flatnonzero(in0 != in1)
    owner = np.where(in0[faces], t0[faces], t1[faces])
    return faces, owner


def tet_pieces(lattice, tet_intact) -> np.ndarray:
    """Label per tet of the face-connected components of intact tets (-1 for tets that
    are not intact). Tets joined through a shared face move as one body; two such bodies
    that share only an edge or a vertex are hinged to each other."""
    pair = topology(lattice).face_pairs
    intact = np.asarray(tet_intact, dtype=bool)
    both = intact[pair[:, 0]] & intact[pair[:, 1]]
    lab = fragments(len(intact), pair, both)
    return np.where(intact, lab, -1)


def fragments(node_count: int, spring_nodes: np.ndarray, spring_alive: np.ndarray) -> np.ndarray:
    """Component label (smallest node index in it) of every node, joined by alive
    springs. Minimum-label propagation with pointer jumping (numpy)."""
    e = spring_nodes[np.asarray(spring_alive, dtype=bool)]
    label = np.arange(node_count, dtype=np.int64)
    if len(e) == 0:
        return label
    a, b = e[:, 0].astype(np.int64), e[:, 1].astype(np.int64)
    while True:
        la, lb = label[a], label[b]
        m = np.minimum(la, lb)
        new = label.copy()
        np.minimum.at(new, la, m)
        np.minimum.at(new, lb, m)
        new = new[new]
        while True:
            nn = new[new]
            if np.array_equal(nn, new):
                break
            new = nn
        if np.array_equal(new, label):
            return label
        label = new


def fragment_count(node_count: int, spring_nodes: np.ndarray, spring_alive: np.ndarray) -> int:
    """Number of pieces with at least one alive spring (isolated nodes do not count)."""
    label = fragments(node_count, spring_nodes, spring_alive)
    used = np.unique(spring_nodes[np.asarray(spring_alive, dtype=bool)].ravel())
    return int(len(np.unique(label[used])))


def node_depth(x_rest: np.ndarray, cell_size: float, source: np.ndarray) -> np.ndarray:
    """Distance [cm] of every node from the nearest ``source`` node (the drying surface),
    through the lattice's node grid: a chamfer distance with steps to the 26 grid
    neighbours weighted by their lengths (h, h sqrt 2, h sqrt 3), relaxed until nothing
    changes. Along an axis or a diagonal it is exact (so is the depth below a flat face);
    in other directions it exceeds the straight line by up to 12 % (direction (2, 1, 1):
    sqrt 3 + 1 against sqrt 6). ``inf`` where no source is reachable."""
    x = np.asarray(x_rest, dtype=np.float64)
    n = len(x)
    depth = np.full(n, np.inf)
    if n == 0 or not np.any(source):
        return depth
    ijk = np.rint((x - x.min(axis=0)) / cell_size).astype(np.int64)
    shape = tuple(ijk.max(axis=0) + 3)  # a layer of padding on each side
    ijk += 1
    grid = np.full(shape, np.inf)
    inside = np.zeros(shape, dtype=bool)
    inside[tuple(ijk.T)] = True
    grid[tuple(ijk[np.asarray(source, bool)].T)] = 0.0
    steps = [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0)]
    core = tuple(slice(1, s - 1) for s in shape)
    while True:
        best = grid[core].copy()
        for a, b, c in steps:
            w = cell_size * np.sqrt(a * a + b * b + c * c)
            nb = grid[1 + a:shape[0] - 1 + a, 1 + b:shape[1] - 1 + b, 1 + c:shape[2] - 1 + c]
            np.minimum(best, nb + w, out=best)
        best[~inside[core]] = np.inf
        if np.array_equal(best, grid[core]):
            break
        grid[core] = best
    return grid[tuple(ijk.T)]


def csr_rows(offsets: np.ndarray, values: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """The entries of ``rows`` of a CSR array (``values[offsets[r]:offsets[r + 1]]`` for each
    r in ``rows``, concatenated): e.g. the neighbours or springs of some nodes through the
    node -> (neighbour, spring) adjacency."""
    start, stop = offsets[rows], offsets[rows + 1]
    lens = stop - start
    if lens.sum() == 0:
        return np.zeros(0, dtype=np.int64)
    first = np.repeat(start - np.cumsum(lens) + lens, lens)
    return values[first + np.arange(lens.sum())]


def still_joined(csr, spring_nodes: np.ndarray, spring_alive: np.ndarray, dead) -> bool:
    """Whether the ends of every spring in ``dead`` (springs no longer alive) are still
    joined by two alive springs through a common neighbour. If so, removing them split no
    component: any path that used one of them has a detour, so ``fragments`` is what it
    was before they went. (False does not mean a split: only that this cheap test cannot
    tell.) ``csr``: the node -> (neighbour, spring) adjacency (offsets, neighbour, spring)."""
    off, nbr, spr = csr
    for s in np.asarray(dead, dtype=np.int64):
        a, b = int(spring_nodes[s, 0]), int(spring_nodes[s, 1])
        na = nbr[off[a]:off[a + 1]][spring_alive[spr[off[a]:off[a + 1]]]]
        nb = nbr[off[b]:off[b + 1]][spring_alive[spr[off[b]:off[b + 1]]]]
        if not np.intersect1d(na, nb, assume_unique=True).size:
            return False
    return True
