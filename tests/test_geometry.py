"""Geometry in scene files (tacrack.physics.geometry): shapes, voxel files, meshes, the
checks (on the table, one piece), the copy in the run's folder, and runs of non-box bodies."""
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from tacrack import api
from tacrack.config import ConfigError, SceneConfig, lattice_counts
from tacrack.physics import geometry as G
from tacrack.physics.lattice import build_box, build_voxels
from tacrack.scenes import get_scene, local_cube, with_changes

TINY = local_cube("tiny")  # 4 cm, h = 0.5 cm: 8 cells a side


@pytest.fixture(autouse=True)
def _own_search_dirs(monkeypatch):
    """Each test starts with no extra folders to look for geometry files in."""
    monkeypatch.setattr(G, "_SEARCH", [])

SHAPES = [
    ("box", {}),
    ("cylinder", {}),
    ("bowl", {}),
    ("bowl", {"geometry.wall": 1.0, "geometry.floor": 1.0}),
    ("brick_with_hole", {}),
    ("brick_with_hole", {"geometry.hole_axis": "x", "geometry.hole": 1.0}),
    ("l_shape", {}),
    ("l_shape", {"geometry.cut": [2.0, 4.0, 2.0]}),
]


def _shape(kind, **ch):
    return with_changes(TINY, **{"geometry.kind": kind, **ch})


def _box_mesh(lo, hi):
    """12 outward triangles of an axis-aligned box."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[lo[0] if b & 1 == 0 else hi[0], lo[1] if b & 2 == 0 else hi[1],
                   lo[2] if b & 4 == 0 else hi[2]] for b in range(8)])
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    tri = [(a, b, c) for a, b, c, d in quads] + [(a, c, d) for a, b, c, d in quads]
    return v, np.array(tri)


@pytest.mark.parametrize("kind, ch", SHAPES, ids=[f"{k}{'-' + str(i) if c else ''}"
                                                  for i, (k, c) in enumerate(SHAPES)])
def test_shapes_are_one_piece_on_the_table_and_counted_exactly(kind, ch):
    cfg = _shape(kind, **ch)
    v = G.body_voxels(cfg)
    assert v.shape == (8, 8, 8) and v[:, :, 0].any() and G.face_pieces(v) == 1
    lat = build_voxels(v, cfg.cell_size, density=cfg.clay.density)
    assert lattice_counts(cfg) == {"nodes": lat.node_count, "springs": lat.spring_count,
                                   "tets": lat.tet_count}
    assert np.isclose(lat.tet_volume.sum(), v.sum() * cfg.cell_size ** 3)


def test_shape_facts():
    n = 8
    cyl = G.body_voxels(_shape("cylinder"))
    # the disc of radius 2 cm sampled at 0.5 cm cell centres: within a ring of cells
    assert abs(cyl[:, :, 0].sum() * 0.25 - math.pi * 4) < 2 * math.pi * 2 * 0.5
    assert (cyl == cyl[:, :, :1]).all()  # upright: the same disc on every layer
    bowl = G.body_voxels(_shape("bowl", **{"geometry.wall": 1.0, "geometry.floor": 1.0}))
    assert bowl[:, :, :2][cyl[:, :, :2]].all()  # a full floor, 2 cells
    assert not bowl[n // 2, n // 2, 2:].any()  # open above the floor in the middle
    assert (bowl[:, :, 2:] <= cyl[:, :, 2:]).all() and bowl[0, n // 2, -1]  # walls up to the rim
    brick = G.body_voxels(_shape("brick_with_hole"))
    assert not brick[n // 2, n // 2, :].any() and brick[0, 0, :].all()  # a vertical hole, 2 cm
    across = G.body_voxels(_shape("brick_with_hole", **{"geometry.hole_axis": "y"}))
    assert not across[n // 2, :, n // 2].any() and across[:, :, 0].all()  # under it: clay
    l_plan = G.body_voxels(_shape("l_shape"))
    assert l_plan.sum() == n ** 3 - (n // 2) ** 2 * n and not l_plan[-1, -1, 0]
    step = G.body_voxels(_shape("l_shape", **{"geometry.cut": [2.0, 4.0, 2.0]}))
    assert step.sum() == n ** 3 - 4 * 8 * 4 and step[-1, :, :4].all() and not step[-1, :, 4:].any()


def test_a_box_body_is_the_box_lattice():
    from tacrack.physics.geometry import build_body
    for cfg in (TINY, get_scene("plate", "tiny"), get_scene("layer", "tiny")):
        lat, run_cfg = build_body(cfg)
        ref = build_box(cfg.size, cfg.cell_size, density=cfg.clay.density)
        assert run_cfg is cfg
        for name in ("node_position", "tet_nodes", "spring_nodes", "face_nodes", "node_mass"):
            assert np.array_equal(getattr(lat, name), getattr(ref, name)), name


@pytest.mark.parametrize("changes, words", [
    ({"geometry.kind": "cylinder", "drying.hold_sides": True}, "hold_sides"),
    ({"geometry.kind": "voxels"}, "needs geometry.file"),
    ({"geometry.kind": "voxels", "geometry.file": "body.stl"}, "reads .npy"),
    ({"geometry.kind": "mesh", "geometry.file": "body.npy"}, "reads .stl, .obj, .ply"),
    ({"geometry.kind": "box", "geometry.file": "body.npy"}, "is for kinds"),
    ({"geometry.kind": "bowl", "geometry.wall": 0.25}, "thinner than one cell"),
    ({"geometry.kind": "bowl", "geometry.wall": 2.0}, "no cavity"),
    ({"geometry.kind": "bowl", "geometry.floor": 4.0}, "no cavity"),
    ({"geometry.kind": "bowl", "geometry.floor": 0.7}, "whole number of cells"),
    ({"geometry.kind": "brick_with_hole", "geometry.hole": 3.5}, "less than one cell"),
    ({"geometry.kind": "brick_with_hole", "geometry.hole": 0.2}, "narrower than one cell"),
    ({"geometry.kind": "l_shape", "geometry.cut": [4, 4, 2]}, "not an L"),
    ({"geometry.kind": "l_shape", "geometry.cut": [5, 1, 1]}, "larger than the body"),
    ({"geometry.kind": "l_shape", "geometry.cut": [1.2, 1, 1]}, "whole number of cells"),
    ({"geometry.kind": "sphere"}, "geometry.kind must be one of"),
    ({"geometry.file": "../body.npy", "geometry.kind": "voxels"}, "plain name"),
])
def test_bad_geometry_is_one_line(changes, words):
    with pytest.raises(ConfigError) as e:
        with_changes(TINY, **changes)
    assert words in str(e.value) and "\n" not in str(e.value)


def test_saved_geometry_scenes_load_back_equal():
    for kind, ch in SHAPES + [("voxels", {"geometry.file": "a body.npy"}),
                              ("mesh", {"geometry.file": "cup.stl", "geometry.scale": 0.1})]:
        cfg = _shape(kind, **ch)
        back = SceneConfig.from_dict(json.loads(cfg.to_json()))
        assert back == cfg and back.to_json() == cfg.to_json()
    assert json.loads(TINY.to_json())["geometry"]["kind"] == "box"


# --- voxel files -----------------------------------------------------------------------------

def _scene_file(folder, body, name="body.npy", **more):
    np.save(folder / name, body)
    path = folder / "scene.json"
    path.write_text(json.dumps({"scene": "cube", "preset": "tiny", "hours": 2.0,
                                "frame_every_h": 1.0,
                                "geometry": {"kind": "voxels", "file": name}, **more}))
    return path


@pytest.mark.parametrize("body, words", [
    (np.pad(np.ones((3, 3, 2), bool), ((0, 0), (0, 0), (1, 0))), "does not touch the table"),
    (np.array([[[1, 1]], [[0, 0]], [[1, 1]]], bool), "falls apart into 2 pieces"),
    (np.zeros((3, 3, 3), bool), "empty"),
    (np.ones((3, 3), bool), "3-D array"),
    (np.full((2, 2, 2), 2, np.int8), "only 0 and 1"),
    (np.ones((2, 2, 2), np.float64), "boolean array"),
    # corner-to-corner only: not face-connected
    (np.array([[[1], [0]], [[0], [1]]], bool), "falls apart"),
])
def test_bad_voxel_files_exit_2_with_one_line(tmp_path, body, words):
    scene = _scene_file(tmp_path, body)
    r = subprocess.run([sys.executable, "-m", "tacrack.demo", str(scene), "--out",
                        str(tmp_path / "out"), "--no-render"], capture_output=True, text=True,
                       cwd=tmp_path, timeout=300)
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert r.returncode == 2 and len(lines) == 1 and words in lines[0], r.stderr
    assert not (tmp_path / "out" / "lattice.npz").exists()


def test_missing_or_unreadable_voxel_file_is_a_config_error(tmp_path):
    cfg = with_changes(TINY, **{"geometry.kind": "voxels", "geometry.file": "nowhere.npy"})
    with pytest.raises(ConfigError, match="not found"):
        lattice_counts(cfg)
    (tmp_path / "junk.npy").write_bytes(b"not numpy")
    G.add_search_dir(tmp_path)
    with pytest.raises(ConfigError, match="not a numpy .npy array"):
        G.body_voxels(with_changes(cfg, **{"geometry.file": "junk.npy"}))


def test_voxel_body_runs_and_its_folder_alone_reproduces_it(tmp_path):
    """An L of voxels with an empty margin along x (trimmed): the run copies the file into
    its folder and saves the real size; the folder, moved elsewhere with the original file
    gone, runs again to the same frames."""
    body = np.zeros((7, 4, 2), bool)
    body[1:, :2, :] = True
    body[1:3, :, :] = True
    src = tmp_path / "src"
    src.mkdir()
    first = api.run(api.load_scene(_scene_file(src, body)), tmp_path / "run1")
    folder = tmp_path / "run1"
    assert (folder / "body.npy").is_file()
    assert np.array_equal(np.load(folder / "body.npy"), body)
    with np.load(folder / "lattice.npz") as z:
        saved = json.loads(str(z["scene"]))
        x = z["node_rest_position"]
    assert saved["geometry"] == dict(saved["geometry"], kind="voxels", file="body.npy")
    assert saved["size"] == [3.0, 2.0, 1.0]  # 6 x 4 x 2 cells of 0.5 cm, the margin cut
    assert np.allclose(x.min(axis=0), 0) and np.allclose(x.max(axis=0), [3.0, 2.0, 1.0])
    assert first.scene.size == (3.0, 2.0, 1.0)

    moved = tmp_path / "elsewhere" / "run1"
    os.renames(folder, moved)
    for f in src.iterdir():
        f.unlink()
    G._SEARCH.clear()
    again = api.run(api.load_scene(moved), tmp_path / "run2")
    assert again.scene == first.scene
    a, b = first.metrics, again.metrics
    for key in ("time_h", "broken_springs", "surface_springs", "max_stretch_ratio"):
        np.testing.assert_allclose(a[key], b[key], rtol=1e-12, err_msg=key)


def test_non_box_bodies_run(tmp_path):
    for kind in ("l_shape", "bowl"):
        cfg = with_changes(TINY, hours=1.0, **{"geometry.kind": kind})
        r = api.run(cfg, tmp_path / kind)
        assert len(r.frames) == 2 and np.isfinite(r.snapshot(-1)["node_position"]).all()
        with np.load(tmp_path / kind / "lattice.npz") as z:
            assert json.loads(str(z["scene"]))["geometry"]["kind"] == kind
            assert len(z["tet_nodes"]) == lattice_counts(cfg)["tets"]


# --- meshes --------------------------------------------------------------------------------

def test_voxelise_a_box_mesh_on_the_grid_exactly():
    """Faces on cell boundaries and diagonals through cell centres: the tie offset keeps
    every centre strictly inside or outside."""
    v, t = _box_mesh((1.0, -2.0, 5.0), (3.0, -0.5, 6.0))  # placed anywhere: moved to the origin
    vox = G.voxelise(v, t, 0.5)
    assert vox.shape == (4, 3, 2) and vox.all()
    # reversed orientation and shuffled triangles: the same cells (parity needs no normals)
    vox2 = G.voxelise(v, t[::-1, ::-1], 0.5)
    assert np.array_equal(vox, vox2)


def test_voxelise_a_stepped_mesh_and_two_boxes():
    a, ta = _box_mesh((0, 0, 0), (2, 1, 1))
    b, tb = _box_mesh((0, 0, 1), (1, 1, 2))  # on top of the left half: an L in elevation
    step = G.voxelise(np.r_[a, b], np.r_[ta, tb + 8], 0.5)
    assert step.shape == (4, 2, 4) and step.sum() == 16 + 8
    assert step[:2, :, 2:].all() and not step[2:, :, 2:].any()
    c, tc = _box_mesh((3, 0, 0), (4, 1, 1))  # a second box beside: two pieces
    two = G.voxelise(np.r_[a, c], np.r_[ta, tc + 8], 0.5)
    with pytest.raises(ConfigError, match="falls apart into 2 pieces"):
        G.check_body(two, "geometry.file two.stl")


def test_voxelise_a_raised_mesh_rests_on_the_table():
    a, ta = _box_mesh((0, 0, 3.2), (1, 1, 4.2))
    vox = G.voxelise(a, ta, 0.25)
    assert vox.shape == (4, 4, 4) and vox[:, :, 0].all()


def test_mesh_kind_without_trimesh_says_how_to_get_it(tmp_path, monkeypatch):
    (tmp_path / "body.stl").write_text("solid x\nendsolid x\n")
    monkeypatch.setitem(sys.modules, "trimesh", None)  # import trimesh -> ImportError
    G.add_search_dir(tmp_path)
    cfg = with_changes(TINY, **{"geometry.kind": "mesh", "geometry.file": "body.stl"})
    with pytest.raises(ConfigError, match=r"pip install 'tacrack\[mesh\]'"):
        G.body_voxels(cfg)


def _trimesh():
    return pytest.importorskip("trimesh", reason="the 'mesh' extra (trimesh) is not installed")


@pytest.mark.parametrize("suffix", ["stl", "obj", "ply"])
def test_mesh_files_are_read_and_voxelised(tmp_path, suffix):
    trimesh = _trimesh()
    cyl = trimesh.creation.cylinder(radius=20.0, height=30.0, sections=128)  # mm
    cyl.export(tmp_path / f"cyl.{suffix}")
    G.add_search_dir(tmp_path)
    cfg = with_changes(TINY, **{"geometry.kind": "mesh", "geometry.file": f"cyl.{suffix}",
                                "geometry.scale": 0.1})
    v = G.body_voxels(cfg)
    ref = G.body_voxels(with_changes(TINY, size=(4.0, 4.0, 3.0), **{"geometry.kind": "cylinder"}))
    assert v.shape == ref.shape == (8, 8, 6)
    assert (v != ref).sum() <= 4 * 6  # the same disc up to cells whose centre is on the rim


def test_a_mesh_run_copies_the_mesh_and_saves_its_size(tmp_path):
    trimesh = _trimesh()
    box = trimesh.creation.box(extents=(3.0, 2.0, 1.0))
    box.export(tmp_path / "slab.stl")
    G.add_search_dir(tmp_path)
    cfg = with_changes(TINY, hours=1.0, **{"geometry.kind": "mesh", "geometry.file": "slab.stl"})
    r = api.run(cfg, tmp_path / "run")
    assert (tmp_path / "run" / "slab.stl").read_bytes() == (tmp_path / "slab.stl").read_bytes()
    assert r.scene.size == (3.0, 2.0, 1.0)
    with np.load(tmp_path / "run" / "lattice.npz") as z:
        assert json.loads(str(z["scene"]))["size"] == [3.0, 2.0, 1.0]


def test_an_open_mesh_is_refused(tmp_path):
    trimesh = _trimesh()
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    open_box = trimesh.Trimesh(box.vertices, box.faces[:-2], process=False)
    open_box.export(tmp_path / "open.stl")
    G.add_search_dir(tmp_path)
    cfg = with_changes(TINY, **{"geometry.kind": "mesh", "geometry.file": "open.stl"})
    with pytest.raises(ConfigError, match="not closed"):
        G.body_voxels(cfg)
