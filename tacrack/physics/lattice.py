"""Lattice builder: a union of cubes, each split into 5 tetrahedra (MODEL.md section 2).

Plain numpy, no Taichi. Coordinates are in cm, x and y horizontal, z up; the
body's lowest face lies at z = 0 (the table top).

Cube corners are numbered ``b = dx + 2*dy + 4*dz`` for ``dx, dy, dz`` in {0, 1}.
A cube whose index parity ``(i + j + k) % 2`` is 0 has the central tet on the
corners {0, 3, 5, 6}; an odd cube on {1, 2, 4, 7}. The remaining four corners
each make a corner tet with their three edge neighbours. With the parity
alternating, the face diagonals of neighbouring cubes coincide, so the lattice
is conforming. Springs are the unique tet edges: the 12 cube edges and 6 face
diagonals of each cube (no body diagonal).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

_CENTRAL = {0: (0, 3, 5, 6), 1: (1, 2, 4, 7)}
# corner tet = (apex, three edge neighbours of the apex)
_CORNERS = {
    0: ((1, 0, 3, 5), (2, 0, 3, 6), (4, 0, 5, 6), (7, 3, 5, 6)),
    1: ((0, 1, 2, 4), (3, 1, 2, 7), (5, 1, 4, 7), (6, 2, 4, 7)),
}
_CORNER_OFFSETS = np.array([[b & 1, (b >> 1) & 1, (b >> 2) & 1] for b in range(8)])
_TET_FACE_LOCAL = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])
_TET_EDGE_LOCAL = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])


class LatticeError(ValueError):
    """A shape or cell size that cannot make a lattice."""


@dataclass(frozen=True)
class Lattice:
    """Topology and rest geometry of a 5-tet cube lattice.

    All arrays are numpy; index arrays are int32 (int64 for CSR offsets).
    """

    cell_size: float
    """cube side h [cm]"""
    node_position: np.ndarray
    """rest positions [cm], shape (node_count, 3), float64"""
    node_grid: np.ndarray
    """integer grid coordinates of each node, shape (node_count, 3)"""
    node_mass: np.ndarray
    """lumped mass [g], shape (node_count,): a quarter of each tet's mass per node"""
    tet_nodes: np.ndarray
    """shape (tet_count, 4), positively oriented"""
    tet_volume: np.ndarray
    """rest volume [cm^3], shape (tet_count,)"""
    tet_springs: np.ndarray
    """spring index of each of the 6 tet edges, shape (tet_count, 6)"""
    tet_faces: np.ndarray
    """unique-face index of each of the 4 tet faces, shape (tet_count, 4)"""
    face_nodes: np.ndarray
    """unique triangles, shape (face_count, 3)"""
    face_springs: np.ndarray
    """spring index of each triangle edge, shape (face_count, 3)"""
    face_tet_count: np.ndarray
    """number of tets sharing each face (1 = boundary, 2 = interior), shape (face_count,)"""
    spring_nodes: np.ndarray
    """shape (spring_count, 2), first index < second"""
    spring_rest_length: np.ndarray
    """original length L0 [cm], shape (spring_count,)"""
    density: float
    """[g/cm^3]"""

    @property
    def node_count(self) -> int:
        return len(self.node_position)

    @property
    def spring_count(self) -> int:
        return len(self.spring_nodes)

    @property
    def tet_count(self) -> int:
        return len(self.tet_nodes)

    @property
    def face_count(self) -> int:
        return len(self.face_nodes)

    def spring_share(self) -> np.ndarray:
        """Each spring's share of a bulk spring: the cubes that hold it over the cubes
        that hold such a spring in the bulk (4 for a cube edge, 2 for a face diagonal).
        1 inside, 1/2 on a face, 1/4 on an edge of a box (cube edges)."""
        per_cube = np.sort(self.tet_springs.reshape(-1, 30), axis=1)
        first = np.ones_like(per_cube, dtype=bool)
        first[:, 1:] = per_cube[:, 1:] != per_cube[:, :-1]
        count = np.bincount(per_cube[first], minlength=self.spring_count)
        g = self.node_grid[self.spring_nodes[:, 1]].astype(np.int64) \
            - self.node_grid[self.spring_nodes[:, 0]]
        diagonal = np.abs(g).sum(axis=1) > 1  # by the grid: a jittered lattice's lengths vary
        return count / np.where(diagonal, 2.0, 4.0)

    def boundary_faces(self) -> np.ndarray:
        """Indices of faces that belong to exactly one tet."""
        return np.nonzero(self.face_tet_count == 1)[0]

    def node_springs_csr(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Gather adjacency: (offsets, neighbour, spring) with node i's entries in
        ``offsets[i]:offsets[i+1]``. Entries are sorted by node then neighbour, so a
        gather sums in a fixed order (deterministic forces)."""
        a, b = self.spring_nodes[:, 0], self.spring_nodes[:, 1]
        s = np.arange(self.spring_count, dtype=np.int32)
        owner = np.concatenate([a, b])
        other = np.concatenate([b, a])
        spring = np.concatenate([s, s])
        order = np.lexsort((other, owner))
        counts = np.bincount(owner, minlength=self.node_count)
        offsets = np.zeros(self.node_count + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets[1:])
        return offsets, other[order].astype(np.int32), spring[order].astype(np.int32)

    def spring_tets_csr(self) -> tuple[np.ndarray, np.ndarray]:
        """(offsets, tet): the tets that contain each spring."""
        spring = self.tet_springs.ravel()
        tet = np.repeat(np.arange(self.tet_count, dtype=np.int32), 6)
        order = np.argsort(spring, kind="stable")
        counts = np.bincount(spring, minlength=self.spring_count)
        offsets = np.zeros(self.spring_count + 1, dtype=np.int64)
        np.cumsum(counts, out=offsets[1:])
        return offsets, tet[order]


def box_voxels(size: tuple[float, float, float], cell_size: float) -> np.ndarray:
    """Boolean voxel array for a box of ``size`` [cm] with cubes of side ``cell_size``.

    The cube count per axis is ``round(size / cell_size)``; the box must be at
    least one cell thick on every axis and a whole number of cells (to 1 %)."""
    size = tuple(float(s) for s in size)
    if len(size) != 3:
        raise LatticeError(f"box size needs 3 values, got {len(size)}")
    if not np.isfinite(cell_size) or cell_size <= 0:
        raise LatticeError(f"cell size must be positive, got {cell_size}")
    counts = []
    for axis, s in zip("xyz", size):
        if not np.isfinite(s) or s <= 0:
            raise LatticeError(f"box size along {axis} must be positive, got {s}")
        n = s / cell_size
        if n < 1 - 1e-9:
            raise LatticeError(
                f"cell size {cell_size} cm is larger than the body along {axis} ({s} cm)")
        if abs(n - round(n)) > 0.01 * max(1.0, n) and abs(n - round(n)) > 0.01:
            raise LatticeError(
                f"box size {s} cm along {axis} is not a whole number of {cell_size} cm cells")
        counts.append(int(round(n)))
    return np.ones(counts, dtype=bool)


def build_box(size: tuple[float, float, float], cell_size: float, *, density: float) -> Lattice:
    """Lattice of a box [cm] made of cubes of side ``cell_size`` [cm]."""
    return build_voxels(box_voxels(size, cell_size), cell_size, density=density)


def build_voxels(voxels: np.ndarray, cell_size: float, *, density: float) -> Lattice:
    """Lattice of the filled voxels of a boolean array (nx, ny, nz); voxel (i,j,k)
    spans [i, i+1] * h along x and so on."""
    voxels = np.asarray(voxels)
    if voxels.ndim != 3:
        raise LatticeError(f"voxel array must be 3-D, got shape {voxels.shape}")
    voxels = voxels.astype(bool)
    if not voxels.any():
        raise LatticeError("the shape is empty: no voxel is filled")
    if not np.isfinite(cell_size) or cell_size <= 0:
        raise LatticeError(f"cell size must be positive, got {cell_size}")
    if not np.isfinite(density) or density <= 0:
        raise LatticeError(f"density must be positive, got {density}")
    h = float(cell_size)
    cubes = np.argwhere(voxels).astype(np.int64)  # (C, 3), sorted lexicographically
    gx, gy, gz = (np.array(voxels.shape) + 1).tolist()

    # global corner ids on the (nx+1)(ny+1)(nz+1) grid, then compact
    corner_grid = cubes[:, None, :] + _CORNER_OFFSETS[None, :, :]  # (C, 8, 3)
    corner_key = (corner_grid[..., 0] * gy + corner_grid[..., 1]) * gz + corner_grid[..., 2]
    used, corner_node = np.unique(corner_key.ravel(), return_inverse=True)
    corner_node = corner_node.reshape(-1, 8).astype(np.int32)
    node_grid = np.stack([used // (gy * gz), (used // gz) % gy, used % gz], axis=1).astype(np.int32)
    node_position = node_grid.astype(np.float64) * h

    parity = (cubes.sum(axis=1) % 2).astype(np.int64)
    local = np.empty((len(cubes), 5, 4), dtype=np.int64)
    for p in (0, 1):
        sel = parity == p
        local[sel] = np.array(list(_CORNERS[p]) + [_CENTRAL[p]])
    tet_nodes = np.take_along_axis(corner_node[:, None, :].repeat(5, axis=1), local, axis=2)
    tet_nodes = tet_nodes.reshape(-1, 4).astype(np.int32)

    # orient positively
    vol = _signed_volume(node_position, tet_nodes)
    neg = vol < 0
    tet_nodes[neg, 2], tet_nodes[neg, 3] = tet_nodes[neg, 3].copy(), tet_nodes[neg, 2].copy()
    tet_volume = np.abs(vol)

    # springs: unique tet edges
    edges = tet_nodes[:, _TET_EDGE_LOCAL].reshape(-1, 2)
    edges = np.sort(edges, axis=1)
    n = np.int64(len(node_position))
    ekey = edges[:, 0].astype(np.int64) * n + edges[:, 1]
    ukey, einv = np.unique(ekey, return_inverse=True)
    spring_nodes = np.stack([ukey // n, ukey % n], axis=1).astype(np.int32)
    tet_springs = einv.reshape(-1, 6).astype(np.int32)
    d = node_position[spring_nodes[:, 1]] - node_position[spring_nodes[:, 0]]
    spring_rest_length = np.linalg.norm(d, axis=1)

    # faces: unique triangles (keep the orientation of the first tet that has it)
    faces = tet_nodes[:, _TET_FACE_LOCAL].reshape(-1, 3)
    fs = np.sort(faces, axis=1).astype(np.int64)
    fkey = (fs[:, 0] * n + fs[:, 1]) * n + fs[:, 2]
    _, first, finv, fcount = np.unique(fkey, return_index=True, return_inverse=True,
                                       return_counts=True)
    face_nodes = faces[first].astype(np.int32)
    tet_faces = finv.reshape(-1, 4).astype(np.int32)
    # face edge springs via lookup of sorted pairs
    fe = np.stack([face_nodes[:, [0, 1]], face_nodes[:, [1, 2]], face_nodes[:, [2, 0]]], axis=1)
    fe = np.sort(fe, axis=2)
    fekey = fe[..., 0].astype(np.int64) * n + fe[..., 1]
    face_springs = np.searchsorted(ukey, fekey).astype(np.int32)

    node_mass = np.zeros(len(node_position))
    np.add.at(node_mass, tet_nodes.ravel(), np.repeat(density * tet_volume / 4.0, 4))

    return Lattice(
        cell_size=h, node_position=node_position, node_grid=node_grid, node_mass=node_mass,
        tet_nodes=tet_nodes, tet_volume=tet_volume, tet_springs=tet_springs,
        tet_faces=tet_faces, face_nodes=face_nodes, face_springs=face_springs,
        face_tet_count=fcount.astype(np.int32), spring_nodes=spring_nodes,
        spring_rest_length=spring_rest_length, density=float(density),
    )


def _signed_volume(x: np.ndarray, tets: np.ndarray) -> np.ndarray:
    a, b, c, d = (x[tets[:, i]] for i in range(4))
    return np.einsum("ij,ij->i", b - a, np.cross(c - a, d - a)) / 6.0


def tet_signed_volume(x: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Signed volumes [cm^3] of tets at positions x; negative means inverted."""
    return _signed_volume(np.asarray(x, dtype=np.float64), tets)


JITTER_MAX = 0.15
"""the largest node jitter, as a fraction of the cell, at which no tet can turn inside out:
a tet's volume is affine in each of its four nodes' positions, so its smallest value over
the boxes the nodes may move in is at the boxes' corners; over all 8^4 choices of corners,
for the lattice's corner and central tets of both parities, it is 0.10 of the rest volume at
0.15 of the cell, and negative from 0.2 (tests/test_lattice.py)"""


def jittered(lattice: Lattice, fraction: float, seed: int) -> Lattice:
    """The same lattice with its nodes' rest positions moved at random, so that its springs
    no longer all run along the grid's few directions (``geometry.jitter``): each node by a
    uniform draw in [-fraction h, fraction h] along each axis, except along the normal of any
    boundary face it lies on, so the body's flat faces stay flat (a node on an edge moves
    only along the edge; a corner does not move). Rest lengths, tet volumes and masses follow
    the new positions; the topology (nodes, springs, tets, the grid coordinates) is the
    same. ``fraction`` 0 returns the lattice itself."""
    if not 0.0 <= fraction <= JITTER_MAX:
        raise LatticeError(f"jitter must be within [0, {JITTER_MAX}] of the cell, got {fraction}")
    if fraction == 0.0:
        return lattice
    h = lattice.cell_size
    grid = lattice.node_grid.astype(np.int64)
    free = np.ones((lattice.node_count, 3), dtype=bool)
    tri = lattice.face_nodes[lattice.boundary_faces()]
    for axis in range(3):  # a boundary triangle normal to axis: its nodes share that coordinate
        g = grid[tri, axis]
        flat = (g[:, 0] == g[:, 1]) & (g[:, 1] == g[:, 2])
        free[tri[flat].ravel(), axis] = False
    rng = np.random.default_rng([int(seed), 0x6A17])
    move = rng.uniform(-fraction * h, fraction * h, size=(lattice.node_count, 3)) * free
    x = lattice.node_position + move
    vol = _signed_volume(x, lattice.tet_nodes)
    if (vol <= 0).any():
        raise LatticeError("the jitter turned a tet inside out")
    d = x[lattice.spring_nodes[:, 1]] - x[lattice.spring_nodes[:, 0]]
    mass = np.zeros(lattice.node_count)
    np.add.at(mass, lattice.tet_nodes.ravel(), np.repeat(lattice.density * vol / 4.0, 4))
    return dataclasses.replace(lattice, node_position=x, tet_volume=vol, node_mass=mass,
                               spring_rest_length=np.linalg.norm(d, axis=1))
