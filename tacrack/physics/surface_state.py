"""Which springs are surface, and how breaks expose new surface (MODEL.md section 4).

Our definition (the paper gives none for a tet lattice): a tet is intact while
all 6 of its springs are alive; an exposed triangle is a face of an intact tet
that no other intact tet shares; a surface spring is an edge of an exposed
triangle. Springs that no intact tet holds any more are released (see
``SurfaceState.break_springs``). Surface is
for good: a spring once exposed keeps drying. Faces lying on the table are
exposed but dry only if the scene says the base dries.

Also here: fragments (connected components of alive springs). Plain numpy.
"""
from __future__ import annotations

import numpy as np

from tacrack.physics.lattice import Lattice


class SurfaceState:
    """Tracks intact tets and exposed faces as springs break."""

    def __init__(self, lattice: Lattice, *, face_dries: np.ndarray | None = None):
        """``face_dries``: bool per face, False for faces that do not dry even when
        exposed (faces on the table when the base does not dry)."""
        self.lattice = lattice
        self.tet_intact = np.ones(lattice.tet_count, dtype=bool)
        self.face_intact_tets = lattice.face_tet_count.astype(np.int32).copy()
        self.face_dries = (np.ones(lattice.face_count, dtype=bool) if face_dries is None
                           else np.asarray(face_dries, dtype=bool))
        self.spring_alive = np.ones(lattice.spring_count, dtype=bool)
        self.spring_surface = np.zeros(lattice.spring_count, dtype=bool)
        self.spring_released = np.zeros(lattice.spring_count, dtype=bool)
        # the two tets of every interior face
        order = np.argsort(lattice.tet_faces.ravel(), kind="stable")
        face_sorted = lattice.tet_faces.ravel()[order]
        tet_sorted = np.repeat(np.arange(lattice.tet_count), 4)[order]
        twin = np.nonzero(face_sorted[1:] == face_sorted[:-1])[0]
        self._face_pairs = np.stack([tet_sorted[twin], tet_sorted[twin + 1]], axis=1)
        self._spring_tet_offset, self._spring_tet = lattice.spring_tets_csr()
        node = lattice.tet_nodes.ravel()
        order = np.argsort(node, kind="stable")
        self._node_tet = np.repeat(np.arange(lattice.tet_count), 4)[order]
        self._node_tet_offset = np.zeros(lattice.node_count + 1, dtype=np.int64)
        np.cumsum(np.bincount(node, minlength=lattice.node_count), out=self._node_tet_offset[1:])
        exposed = np.nonzero((self.face_intact_tets == 1) & self.face_dries)[0]
        self.spring_surface[lattice.face_springs[exposed].ravel()] = True

    def break_springs(self, springs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Break ``springs`` for good. Returns (springs that have just become surface,
        springs released as debris).

        Debris (our choice, so that no mechanism is left for the solver): an intact
        tet that no longer shares a face with another intact tet hangs by an edge or
        a vertex and can swing freely; it crumbles (stops being intact). A spring
        that no intact tet holds any more is a loose strand of nothing and is
        released: it stops carrying load, like a broken one, but is counted apart."""
        springs = np.unique(np.asarray(springs, dtype=np.int64))
        springs = springs[self.spring_alive[springs]]
        empty = np.zeros(0, dtype=np.int64)
        if len(springs) == 0:
            return empty, empty
        lat = self.lattice
        self.spring_alive[springs] = False
        off, tet = self._spring_tet_offset, self._spring_tet
        idx = np.concatenate([np.arange(off[s], off[s + 1]) for s in springs])
        tets = np.unique(tet[idx])
        tets = tets[self.tet_intact[tets]]
        changed = []
        while len(tets):
            self.tet_intact[tets] = False
            changed.append(tets)
            faces = lat.tet_faces[tets].ravel()
            np.subtract.at(self.face_intact_tets, faces, 1)
            # intact neighbours (through any node of the changed tets) left without an intact
            # face neighbour crumble too
            near = self._tets_near(lat.tet_nodes[tets].ravel())
            near = near[self.tet_intact[near]]
            lonely = (self.face_intact_tets[lat.tet_faces[near]] == 1).all(axis=1)
            tets = near[lonely]
        changed = np.unique(np.concatenate(changed))
        cand = np.unique(lat.tet_springs[changed].ravel())
        cand = cand[self.spring_alive[cand]]
        held = self._held_by_intact_tet(cand)
        released = cand[~held]
        self.spring_alive[released] = False
        faces = np.unique(lat.tet_faces[changed].ravel())
        exposed = faces[(self.face_intact_tets[faces] == 1) & self.face_dries[faces]]
        fs = np.unique(lat.face_springs[exposed].ravel())
        new = fs[self.spring_alive[fs] & ~self.spring_surface[fs]]
        self.spring_surface[new] = True
        self.spring_released[released] = True
        return new, released

    def _tets_near(self, nodes: np.ndarray) -> np.ndarray:
        nodes = np.unique(nodes)
        off, tet = self._node_tet_offset, self._node_tet
        return np.unique(np.concatenate([tet[off[n]:off[n + 1]] for n in nodes]))

    def _held_by_intact_tet(self, springs: np.ndarray) -> np.ndarray:
        off, tet = self._spring_tet_offset, self._spring_tet
        counts = off[springs + 1] - off[springs]
        idx = np.concatenate([np.arange(off[s], off[s + 1]) for s in springs]) if len(springs) else np.zeros(0, int)
        flags = self.tet_intact[tet[idx]].astype(np.int64)
        seg = np.repeat(np.arange(len(springs)), counts)
        held = np.zeros(len(springs), dtype=np.int64)
        np.add.at(held, seg, flags)
        return held > 0

    def tet_pieces(self) -> np.ndarray:
        """Label per tet of the face-connected components of intact tets (-1 for broken
        tets). Tets joined through a shared face move as one body; two such bodies that
        share only an edge or a vertex are hinged to each other."""
        lat = self.lattice
        pair = self._face_pairs
        both = self.tet_intact[pair[:, 0]] & self.tet_intact[pair[:, 1]]
        lab = fragments(lat.tet_count, pair, both)
        return np.where(self.tet_intact, lab, -1)

    def exposed_faces(self) -> np.ndarray:
        return np.nonzero(self.face_intact_tets == 1)[0]


def fragments(node_count: int, spring_nodes: np.ndarray, spring_alive: np.ndarray,
              *, ignore: np.ndarray | None = None) -> np.ndarray:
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
