"""Which springs are surface, and how breaks expose new surface (MODEL.md section 4).

Our definition (the paper gives none for a tet lattice): a tet is intact while
all 6 of its springs are alive; an exposed triangle is a face of an intact tet
that no other intact tet shares; a surface spring is an edge of an exposed
triangle, or an alive spring that no intact tet holds any more. Surface is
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
        self._spring_tet_offset, self._spring_tet = lattice.spring_tets_csr()
        exposed = np.nonzero((self.face_intact_tets == 1) & self.face_dries)[0]
        self.spring_surface[lattice.face_springs[exposed].ravel()] = True

    def break_springs(self, springs: np.ndarray) -> np.ndarray:
        """Break ``springs`` for good; return the springs that have just become surface."""
        springs = np.unique(np.asarray(springs, dtype=np.int64))
        springs = springs[self.spring_alive[springs]]
        if len(springs) == 0:
            return springs
        self.spring_alive[springs] = False
        off, tet = self._spring_tet_offset, self._spring_tet
        starts, ends = off[springs], off[springs + 1]
        idx = np.concatenate([np.arange(a, b) for a, b in zip(starts, ends)])
        tets = np.unique(tet[idx])
        tets = tets[self.tet_intact[tets]]
        self.tet_intact[tets] = False
        faces = self.lattice.tet_faces[tets].ravel()
        np.subtract.at(self.face_intact_tets, faces, 1)
        faces = np.unique(faces)
        newly_exposed = faces[(self.face_intact_tets[faces] == 1) & self.face_dries[faces]]
        cand = np.unique(np.concatenate([
            self.lattice.face_springs[newly_exposed].ravel(),
            self.lattice.tet_springs[tets].ravel(),  # springs that may have lost their last intact tet
        ]))
        held = self._held_by_intact_tet(cand)
        new_surface = np.zeros(len(cand), dtype=bool)
        new_surface |= np.isin(cand, self.lattice.face_springs[newly_exposed].ravel())
        new_surface |= ~held
        new = cand[new_surface & self.spring_alive[cand] & ~self.spring_surface[cand]]
        self.spring_surface[new] = True
        return new

    def _held_by_intact_tet(self, springs: np.ndarray) -> np.ndarray:
        off, tet = self._spring_tet_offset, self._spring_tet
        held = np.zeros(len(springs), dtype=bool)
        for n, s in enumerate(springs):
            held[n] = self.tet_intact[tet[off[s]:off[s + 1]]].any()
        return held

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
