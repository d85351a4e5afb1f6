"""Surface extraction (tacrack.surface) and what a crack does to the image."""
import numpy as np
import pytest

from tacrack.physics.lattice import build_box
from tacrack.surface import (DRY_CLAY, KIND_CRACK, KIND_OUTER, WET_CLAY, dryness_color,
                             intact_tets, lattice_arrays_from_npz, surface_mesh, table_mesh)


def _enclosed_volume(mesh):
    """Divergence theorem: sum over outward triangles of det(a, b, c) / 6."""
    v = mesh.vertices[mesh.triangles]
    return np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0


def _intact(lat):
    return surface_mesh(lat, lat.node_position, np.ones(lat.spring_count, bool),
                        np.zeros(lat.spring_count))


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_intact_cube_exposes_12_n2_triangles_outward(n):
    # Reference: a cube of n^3 cells has 6 n^2 boundary squares, 2 triangles each.
    # Outward orientation: the divergence theorem gives the body's volume (n h)^3
    # with a positive sign; rounding only (rel. 1e-12).
    h = 0.4
    lat = build_box((n * h,) * 3, h, density=1.27)
    m = _intact(lat)
    assert m.triangle_count == 12 * n * n
    assert np.all(m.face_kind == KIND_OUTER)
    assert _enclosed_volume(m) == pytest.approx((n * h) ** 3, rel=1e-12)


def test_breaking_an_interior_spring_exposes_crack_walls():
    # Kill one spring of the centre cube of a 3x3x3 cube: every tet holding it
    # dies, so their faces shared with intact tets become crack walls (kind 1).
    # Reference: the surface stays closed and outward, so the enclosed volume is
    # the volume of the intact tets (exact up to rounding).
    lat = build_box((3.0, 3.0, 3.0), 1.0, density=1.27)
    alive = np.ones(lat.spring_count, bool)
    centre = lat.node_position[lat.spring_nodes].mean(axis=1)
    inner = np.nonzero(np.all(np.abs(centre - 1.5) < 0.5 + 1e-9, axis=1))[0]
    alive[inner[0]] = False
    m = surface_mesh(lat, lat.node_position, alive, np.zeros(lat.spring_count))
    assert m.triangle_count > 12 * 9
    assert np.count_nonzero(m.face_kind == KIND_CRACK) == m.triangle_count - 12 * 9
    intact = intact_tets(lat, alive)
    assert intact.sum() < lat.tet_count
    assert _enclosed_volume(m) == pytest.approx(lat.tet_volume[intact].sum(), rel=1e-12)


def test_deformed_positions_are_used_and_orientation_from_rest():
    # Translating every node moves the mesh rigidly; triangles and orientation
    # (taken from the rest geometry) do not change.
    lat = build_box((2.0, 2.0, 2.0), 1.0, density=1.27)
    alive = np.ones(lat.spring_count, bool)
    a = surface_mesh(lat, lat.node_position, alive, np.zeros(lat.spring_count))
    b = surface_mesh(lat, lat.node_position + [1.0, 2.0, 3.0], alive, np.zeros(lat.spring_count))
    np.testing.assert_array_equal(a.triangles, b.triangles)
    np.testing.assert_allclose(b.vertices - a.vertices, np.tile([1.0, 2.0, 3.0], (len(a.vertices), 1)))


def test_colour_ramp_follows_face_dryness():
    # face dryness = mean of its 3 edge springs; colour = wet + (dry - wet) * dryness
    lat = build_box((1.0, 1.0, 1.0), 1.0, density=1.27)
    dry = np.linspace(0.0, 1.0, lat.spring_count)
    m = surface_mesh(lat, lat.node_position, np.ones(lat.spring_count, bool), dry)
    # every face's dryness is the mean over its springs (looked up independently)
    nodes = m.node_index[m.triangles]
    key = {tuple(sorted(p)): s for s, p in enumerate(lat.spring_nodes.tolist())}
    expect = [np.mean([dry[key[tuple(sorted((t[i], t[(i + 1) % 3])))]] for i in range(3)])
              for t in nodes.tolist()]
    np.testing.assert_allclose(m.face_dryness, expect, rtol=0, atol=1e-15)
    np.testing.assert_allclose(m.face_color, WET_CLAY + (DRY_CLAY - WET_CLAY) * m.face_dryness[:, None],
                               atol=1e-15)
    np.testing.assert_allclose(dryness_color([0.0, 1.0]), [WET_CLAY, DRY_CLAY])
    # crack walls are drawn darker than outer surface at the same dryness
    c = dryness_color([0.5, 0.5], [KIND_OUTER, KIND_CRACK])
    assert np.all(c[1] < c[0])


def test_npz_lattice_gives_the_same_mesh(tmp_path):
    lat = build_box((2.0, 1.0, 1.0), 0.5, density=1.27)
    np.savez(tmp_path / "lattice.npz", cell_size=0.5, node_rest_position=lat.node_position,
             tet_nodes=lat.tet_nodes, tet_springs=lat.tet_springs, tet_faces=lat.tet_faces,
             face_nodes=lat.face_nodes, face_springs=lat.face_springs,
             face_tet_count=lat.face_tet_count, spring_nodes=lat.spring_nodes,
             table=np.array([-np.inf, 1.0, -np.inf, np.inf, 0.0]), scene='{"name": "plate"}')
    ns = lattice_arrays_from_npz(tmp_path / "lattice.npz")
    assert ns.scene["name"] == "plate" and ns.table[1] == 1.0 and ns.cell_size == 0.5
    alive = np.ones(lat.spring_count, bool)
    alive[::7] = False
    dry = np.full(lat.spring_count, 0.3)
    a = surface_mesh(lat, lat.node_position, alive, dry)
    b = surface_mesh(ns, ns.node_position, alive, dry)
    np.testing.assert_array_equal(a.triangles, b.triangles)
    np.testing.assert_array_equal(a.face_kind, b.face_kind)


def test_table_mesh_top_covers_its_rectangle_facing_up():
    # Reference: the top's triangle areas sum to (x_max-x_min)(y_max-y_min) and all
    # its normals are +z; the slab is closed, so its volume is area * thickness.
    t = table_mesh(-1.0, 3.0, -2.0, 0.5, 0.0, thickness=0.2, divisions=8)
    v = t.vertices[t.triangles]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    top = np.all(np.abs(v[:, :, 2]) < 1e-12, axis=1)
    assert 0.5 * n[top, 2].sum() == pytest.approx(4.0 * 2.5, rel=1e-12)
    assert np.all(n[top, 2] > 0)
    assert _enclosed_volume(t) == pytest.approx(4.0 * 2.5 * 0.2, rel=1e-12)
    sides = table_mesh(-1.0, 3.0, -2.0, 0.5, 0.0, thickness=0.2, top=False)
    assert len(sides.triangles) == 10
    with pytest.raises(ValueError):
        table_mesh(-np.inf, 1.0, 0.0, 1.0)


def test_crack_changes_the_image_where_the_crack_is():
    # A 4x4x4 cube with a slot of dead springs down from the top. The images with
    # and without it may differ only where the slot is seen: inside the slot's
    # projected bounding box grown by 2 pixels (1 px for the ssaa footprint, 1 for
    # rounding). Shadows are off: light through the slot would legitimately change
    # the shadow elsewhere.
    from render import Camera, Ground, render_mesh
    from fake_run import crack_springs

    n, size = 4, 1.0
    h = size / n
    lat = build_box((size,) * 3, h, density=1.27)
    alive = np.ones(lat.spring_count, bool)
    dead = crack_springs(lat, 0.5 * size + 0.5 * h, 0.5 * size)
    cracked = alive & ~dead
    cam = Camera.framing((0, 0, 0), (size,) * 3, width=160, height=120, azimuth_deg=-60,
                         elevation_deg=40)
    ground = Ground(0.0, -1.0, 2.0, -1.0, 2.0)
    imgs = []
    for a in (alive, cracked):
        m = surface_mesh(lat, lat.node_position, a, np.zeros(lat.spring_count))
        imgs.append(render_mesh(m.vertices, m.triangles, m.face_color, cam, ground=ground,
                                shadows=False)[0].astype(int))
    diff = np.abs(imgs[0] - imgs[1]).max(axis=2) > 0
    dead_tets = ~intact_tets(lat, cracked)
    pts = lat.node_position[np.unique(lat.tet_nodes[dead_tets])]
    xy, _ = cam.project(pts)
    x0, y0 = np.floor(xy.min(axis=0)) - 2
    x1, y1 = np.ceil(xy.max(axis=0)) + 2
    yy, xx = np.mgrid[0:120, 0:160]
    inside = (xx >= x0) & (xx <= x1) & (yy >= y0) & (yy <= y1)
    assert diff.sum() > 50  # the slot is about 0.25 x 0.5 of a face: dozens of pixels
    assert not np.any(diff & ~inside)


def test_exposed_faces_match_the_definition_on_random_breaks():
    # Reference: the definition applied literally (count intact tets per face,
    # keep faces counted once), against the cached-lookup implementation.
    from tacrack.surface import exposed_faces

    rng = np.random.default_rng(3)
    lat = build_box((4.0, 3.0, 2.0), 1.0, density=1.27)
    for p_dead in (0.0, 0.02, 0.1, 0.3):
        alive = rng.random(lat.spring_count) >= p_dead
        intact = alive[lat.tet_springs].all(axis=1)
        np.testing.assert_array_equal(intact_tets(lat, alive), intact)
        tets = np.nonzero(intact)[0]
        faces = lat.tet_faces[tets].ravel()
        owner = np.repeat(tets, 4)
        once = np.bincount(faces, minlength=len(lat.face_nodes))[faces] == 1
        order = np.argsort(faces[once])
        got_faces, got_owner = exposed_faces(lat, alive)
        np.testing.assert_array_equal(got_faces, faces[once][order])
        np.testing.assert_array_equal(got_owner, owner[once][order])
        # and every exposed surface stays closed and outward: volume of intact tets
        m = surface_mesh(lat, lat.node_position, alive, np.zeros(lat.spring_count))
        assert _enclosed_volume(m) == pytest.approx(lat.tet_volume[intact].sum(), rel=1e-12, abs=1e-12)
