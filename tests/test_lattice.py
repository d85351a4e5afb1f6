"""Lattice builder counts (MODEL.md section 2). Reference: combinatorics of an
nx x ny x nz box of cubes, 5 tets each."""
import numpy as np
import pytest

from tacrack.physics.lattice import LatticeError, build_box, build_voxels, tet_signed_volume

RHO = 1.27


@pytest.mark.parametrize("n", [(1, 1, 1), (3, 2, 1), (4, 4, 4), (5, 3, 2)])
def test_box_counts(n):
    nx, ny, nz = n
    h = 0.5
    lat = build_box((nx * h, ny * h, nz * h), h, density=RHO)
    assert lat.node_count == (nx + 1) * (ny + 1) * (nz + 1)
    assert lat.tet_count == 5 * nx * ny * nz
    edges = nx * (ny + 1) * (nz + 1) + (nx + 1) * ny * (nz + 1) + (nx + 1) * (ny + 1) * nz
    grid_faces = nx * ny * (nz + 1) + nx * (ny + 1) * nz + (nx + 1) * ny * nz
    assert lat.spring_count == edges + grid_faces  # 12 edges + one diagonal per cube face, shared
    # no duplicate springs, no zero-length springs, no body diagonal
    assert len(np.unique(lat.spring_nodes, axis=0)) == lat.spring_count
    L = lat.spring_rest_length
    assert np.all(np.isclose(L, h) | np.isclose(L, h * np.sqrt(2)))
    # every face is shared by one (boundary) or two (interior) tets; the boundary is
    # two triangles per cube face on the box surface
    assert set(np.unique(lat.face_tet_count)) <= {1, 2}
    assert (lat.face_tet_count == 1).sum() == 4 * (nx * ny + ny * nz + nx * nz)
    counts = np.bincount(lat.tet_faces.ravel(), minlength=lat.face_count)
    assert np.array_equal(counts, lat.face_tet_count)
    # positive volumes summing to the box; mass = density x volume
    vol = tet_signed_volume(lat.node_position, lat.tet_nodes)
    assert np.all(vol > 0)
    assert vol.sum() == pytest.approx(nx * ny * nz * h ** 3, rel=1e-12)
    assert lat.node_mass.sum() == pytest.approx(RHO * nx * ny * nz * h ** 3, rel=1e-12)


def test_tet_springs_match_tet_edges():
    lat = build_box((1.0, 1.0, 1.0), 0.5, density=RHO)
    for t in range(lat.tet_count):
        nodes = set(lat.tet_nodes[t])
        for s in lat.tet_springs[t]:
            assert set(lat.spring_nodes[s]) <= nodes


def test_csr_lists_each_spring_twice_in_order():
    lat = build_box((1.5, 1.0, 1.0), 0.5, density=RHO)
    off, nbr, spr = lat.node_springs_csr()
    assert off[-1] == 2 * lat.spring_count
    for i in range(lat.node_count):
        seg = nbr[off[i]:off[i + 1]]
        assert np.all(np.diff(seg) > 0)
        for j, s in zip(seg, spr[off[i]:off[i + 1]]):
            assert set(lat.spring_nodes[s]) == {i, j}


def test_voxel_shape_l_block():
    vox = np.zeros((2, 2, 1), dtype=bool)
    vox[0, 0, 0] = vox[1, 0, 0] = vox[0, 1, 0] = True
    lat = build_voxels(vox, 1.0, density=RHO)
    assert lat.tet_count == 15
    assert lat.node_mass.sum() == pytest.approx(3 * RHO)


@pytest.mark.parametrize("args, msg", [
    (((0.0, 1, 1), 0.5), "positive"),
    (((-1, 1, 1), 0.5), "positive"),
    (((1, 1, 1), -0.5), "positive"),
    (((1, 1, 1), 0.0), "positive"),
    (((1, 1, 0.2), 0.5), "larger than the body"),
    (((1, 1, 1.3), 0.5), "whole number"),
])
def test_bad_boxes_are_refused(args, msg):
    with pytest.raises(LatticeError, match=msg):
        build_box(*args, density=RHO)


def test_empty_shape_refused():
    with pytest.raises(LatticeError, match="empty"):
        build_voxels(np.zeros((2, 2, 2), dtype=bool), 0.5, density=RHO)


# --- the jittered lattice (geometry.jitter) -------------------------------------------------

def test_jitter_keeps_the_body_and_moves_the_inside():
    """Reference: geometry. The box's nodes move only within the faces they lie on (a face
    node keeps its normal coordinate exactly, an edge node moves only along the edge, a
    corner not at all), so the boundary is the same box and the tets' volumes still sum to
    its volume (to rounding), the mass to density x volume; no node moves more than the
    jitter along an axis, every tet stays positive; the same seed gives the same lattice, the
    topology and the springs' shares are unchanged."""
    from tacrack.physics.lattice import jittered
    size, h, f = (2.0, 1.5, 1.0), 0.25, 0.15
    lat = build_box(size, h, density=RHO)
    jit = jittered(lat, f, seed=3)
    move = jit.node_position - lat.node_position
    assert np.abs(move).max() <= f * h * (1 + 1e-12)
    x = lat.node_position
    for axis, top in zip(range(3), size):
        on = (np.abs(x[:, axis]) < 1e-12) | (np.abs(x[:, axis] - top) < 1e-12)
        assert (move[on, axis] == 0).all()          # the faces stay flat
        assert np.abs(move[~on, axis]).max() > 0.5 * f * h  # the rest moves
    corners = np.all([(np.abs(x[:, a]) < 1e-12) | (np.abs(x[:, a] - size[a]) < 1e-12)
                      for a in range(3)], axis=0)
    assert (move[corners] == 0).all()
    vol = tet_signed_volume(jit.node_position, jit.tet_nodes)
    assert (vol > 0).all() and np.allclose(vol, jit.tet_volume)
    assert jit.tet_volume.sum() == pytest.approx(np.prod(size), rel=1e-12)
    assert jit.node_mass.sum() == pytest.approx(RHO * np.prod(size), rel=1e-12)
    assert not np.allclose(jit.spring_rest_length, lat.spring_rest_length)
    assert np.array_equal(jit.spring_nodes, lat.spring_nodes)
    assert np.array_equal(jit.spring_share(), lat.spring_share())
    assert np.array_equal(jittered(lat, f, seed=3).node_position, jit.node_position)
    assert not np.array_equal(jittered(lat, f, seed=4).node_position, jit.node_position)
    assert jittered(lat, 0.0, seed=3) is lat


def test_jitter_past_its_bound_is_refused():
    from tacrack.config import ConfigError
    from tacrack.physics.lattice import jittered
    from tacrack.scenes import get_scene, with_changes
    lat = build_box((1.0, 1.0, 1.0), 0.25, density=RHO)
    with pytest.raises(LatticeError, match="jitter"):
        jittered(lat, 0.2, seed=0)
    with pytest.raises(ConfigError, match="jitter"):
        with_changes(get_scene("cube", "tiny"), **{"geometry.jitter": 0.2})


def test_no_tet_can_invert_within_the_jitters_bound():
    """Reference: a tet's signed volume is affine in each of its nodes' positions (a 3 x 3
    determinant of edge vectors from one node), so over boxes of half-side d about the nodes
    its smallest value is at the boxes' corners: all 8^4 corner choices, for the ten tets of
    two neighbouring cubes (corner and central tets, both parities), give the exact minimum.
    Positive at the bound 0.15 (0.10 of the rest volume), negative at 0.2: the bound is tight
    to that step."""
    import itertools
    from tacrack.physics.lattice import JITTER_MAX
    lat = build_box((2.0, 1.0, 1.0), 1.0, density=RHO)
    corners = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))
    pick = np.array(list(itertools.product(range(8), repeat=4)))  # (4096, 4)

    def smallest(d):
        out = np.inf
        for t in lat.tet_nodes:
            x = lat.node_position[t][None] + d * corners[pick]  # (4096, 4, 3)
            e = x[:, 1:] - x[:, :1]
            v = np.linalg.det(e) / 6.0
            rest = tet_signed_volume(lat.node_position, t[None])[0]
            out = min(out, float(v.min() / rest))
        return out

    assert lat.tet_count == 10
    assert smallest(JITTER_MAX) == pytest.approx(0.1, abs=1e-9)
    assert smallest(0.2) < 0
