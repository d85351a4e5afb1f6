"""Renderer (render/) and the output pipeline (tacrack.animate)."""
import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import render
from render import Camera, Ground, render_mesh, visibility
from fake_run import write_fake_run

DATA = Path(__file__).parent / "data"
GOLDEN = DATA / "golden_cube_96x64.png"


def _tri_area_perimeter(xy):
    a, b, c = xy
    area = 0.5 * abs((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))
    per = np.linalg.norm(b - a) + np.linalg.norm(c - b) + np.linalg.norm(a - c)
    return area, per


def test_projection_matches_closed_form_pinhole():
    # eye on -y looking at the origin with z up: camera axes right = +x, up = +z,
    # forward = +y, so x_px = W/2 + f X/(Y+d), y_px = H/2 - f Z/(Y+d), f = (H/2)/tan(fov/2).
    d, W, H, fov = 10.0, 200, 100, 40.0
    cam = Camera((0.0, -d, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), fov, W, H)
    rng = np.random.default_rng(1)
    p = rng.uniform(-3, 3, size=(50, 3))
    xy, depth = cam.project(p)
    f = (H / 2) / np.tan(np.radians(fov / 2))
    np.testing.assert_allclose(xy[:, 0], W / 2 + f * p[:, 0] / (p[:, 1] + d), rtol=0, atol=1e-9)
    np.testing.assert_allclose(xy[:, 1], H / 2 - f * p[:, 2] / (p[:, 1] + d), rtol=0, atol=1e-9)
    np.testing.assert_allclose(depth, p[:, 1] + d, rtol=0, atol=1e-12)
    # the supersampled image scales pixel coordinates by the factor
    xy2, _ = cam.project(p, scale=2)
    np.testing.assert_allclose(xy2, 2 * xy, rtol=1e-12)


def test_triangle_covers_its_area_within_its_edge_band():
    # A sample is misclassified only if its centre lies within half a pixel
    # diagonal (sqrt(2)/2) of the outline, so |count - area| <= sqrt(2) * perimeter
    # + 4 (the band's area, plus corner slack).
    cam = Camera((0.0, 0.0, 10.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 50.0, 240, 180)
    rng = np.random.default_rng(7)
    for _ in range(6):
        tri = np.c_[rng.uniform(-3, 3, size=(3, 2)), np.zeros(3)]
        ids = visibility(tri, [[0, 1, 2]], cam)
        xy, _ = cam.project(tri)
        area, per = _tri_area_perimeter(xy)
        count = np.count_nonzero(ids == 0)
        assert abs(count - area) <= np.sqrt(2) * per + 4, (count, area, per)


def test_shared_diagonal_leaves_no_gap():
    # A square split along a diagonal, seen straight on: its projection is an
    # axis-aligned rectangle, and every sample centre inside it must be covered by
    # exactly the union of the two triangles (the shared edge is evaluated
    # bit-identically from both sides, so no sample falls between them).
    cam = Camera((0.13, 0.07, 5.0), (0.13, 0.07, 0.0), (0.0, 1.0, 0.0), 60.0, 97, 83)
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    ids = visibility(v, [[0, 1, 2], [0, 2, 3]], cam)
    xy, _ = cam.project(v)
    yy, xx = np.mgrid[0:83, 0:97] + 0.5
    inside = ((xx > xy[:, 0].min()) & (xx < xy[:, 0].max())
              & (yy > xy[:, 1].min()) & (yy < xy[:, 1].max()))
    assert np.all(ids[inside] >= 0)
    assert np.all(ids[~inside] == -1)
    assert np.count_nonzero(ids == 0) > 100 and np.count_nonzero(ids == 1) > 100


@pytest.mark.parametrize("order", [0, 1])
def test_nearer_of_two_overlapping_triangles_wins(order):
    # Two parallel triangles covering the image centre, at depths 4 and 6; the
    # nearer one (red) must own the centre pixel whatever their order in the list.
    cam = Camera((0.0, 0.0, 10.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 40.0, 64, 48)
    near = np.array([[-2, -2, 6], [2, -2, 6], [0, 2, 6]], float)
    far = np.array([[-3, -3, 4], [3, -3, 4], [0, 3, 4]], float)
    parts = [(near, [1.0, 0.0, 0.0]), (far, [0.0, 0.0, 1.0])]
    if order:
        parts = parts[::-1]
    v = np.concatenate([p[0] for p in parts])
    colors = np.array([p[1] for p in parts])
    tris = [[0, 1, 2], [3, 4, 5]]
    ids = visibility(v, tris, cam)
    near_id = 0 if order == 0 else 1
    assert ids[24, 32] == near_id
    rgb, depth = render_mesh(v, tris, colors, cam, shadows=False, cull_backfaces=False, ambient=1.0,
                             key=0.0, fill=0.0)
    assert rgb[24, 32, 0] > 200 and rgb[24, 32, 2] == 0
    # reported depth is the view depth of the near plane z = 6 seen from z = 10
    assert depth[24, 32] == pytest.approx(4.0, rel=1e-6)
    assert np.isinf(depth[0, 0])
    # the visibility buffer is reused between frames: nothing may leak into the next
    empty, empty_depth = render_mesh(np.zeros((0, 3)), np.zeros((0, 3), int), np.zeros((0, 3)), cam,
                                     background=(0.0, 1.0, 0.0))
    assert np.all(empty == [0, 255, 0]) and np.all(np.isinf(empty_depth))


def _golden_scene(tmp_path):
    out = write_fake_run(tmp_path / "run", n=4, times=(0.0, 25.0), burst_at=None)
    from tacrack.animate import RunRenderer
    rr = RunRenderer(out, width=96, height=64)
    snap = sorted((out / "snapshots").glob("*.npz"))[-1]
    return rr, snap


def _unlabelled(rr, snap):
    """The rendered snapshot without its text label (fonts differ between pillow versions)."""
    from tacrack.surface import merge_meshes, surface_mesh
    with np.load(snap) as z:
        body = surface_mesh(rr.lattice, z["node_position"], z["spring_alive"], z["spring_dryness"])
    m = merge_meshes(body, *rr.scenery)
    return render_mesh(m.vertices, m.triangles, m.face_color, rr.camera_for(), ground=rr.ground)[0]


def test_golden_image_within_mse(tmp_path):
    # Rendering is deterministic on one machine; another CPU/LLVM may round an edge
    # function or a float32 depth differently, which can flip single samples that
    # lie (within rounding) on an edge or at equal depth. One flipped sample of 4
    # (ssaa=2) moves a pixel by at most 255/4 per channel; allowing 1 % of pixels
    # to flip gives MSE <= 0.01 * (255/4)^2 ~ 40. A real change (colours, camera,
    # lighting) moves MSE far above that.
    rr, snap = _golden_scene(tmp_path)
    img = _unlabelled(rr, snap)
    if os.environ.get("TACRACK_REGEN_GOLDEN"):
        DATA.mkdir(exist_ok=True)
        render.write_png(GOLDEN, img)
    golden = np.asarray(Image.open(GOLDEN).convert("RGB"), dtype=float)
    assert golden.shape == img.shape == (64, 96, 3)
    mse = np.mean((golden - img.astype(float)) ** 2)
    assert mse <= 0.01 * (255 / 4) ** 2, mse


def test_same_snapshot_gives_identical_png_bytes(tmp_path):
    rr, snap = _golden_scene(tmp_path)
    a = render.write_png(tmp_path / "a.png", rr.render(snap))
    b = render.write_png(tmp_path / "b.png", rr.render(snap))
    assert Path(a).read_bytes() == Path(b).read_bytes()


def test_render_does_not_depend_on_default_fp(tmp_path):
    # Kernels compute in explicit float64 with exactly representable literals, so a
    # CLI's ti.init(default_fp=f32) gives the same pixels as the tests' f64: render
    # the golden scene in a child process initialised with f32 and compare exactly.
    import subprocess
    import sys

    script = (
        "import sys, numpy as np, taichi as ti\n"
        f"sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
        "ti.init(arch=ti.cpu, default_fp=ti.f32, offline_cache=True, log_level=ti.ERROR)\n"
        "from pathlib import Path\n"
        "import test_render as t\n"
        "rr, snap = t._golden_scene(Path(sys.argv[1]))\n"
        "np.save(sys.argv[2], t._unlabelled(rr, snap))\n")
    child = tmp_path / "child"
    child.mkdir()
    subprocess.run([sys.executable, "-c", script, str(child), str(tmp_path / "f32.npy")],
                   check=True, capture_output=True, timeout=600)
    rr, snap = _golden_scene(tmp_path)
    assert np.array_equal(np.load(tmp_path / "f32.npy"), _unlabelled(rr, snap))


def test_label_is_drawn_in_a_corner_only():
    img = np.full((64, 96, 3), 128, np.uint8)
    out = render.draw_label(img, "13.0 h")
    changed = np.any(out != img, axis=2)
    assert changed.any()
    ys, xs = np.nonzero(changed)
    assert ys.max() < 32 and xs.max() < 60  # top-left corner


def test_run_pipeline_writes_decodable_mp4_stills_and_panel(tmp_path):
    import imageio.v3 as iio
    from tacrack.animate import render_run

    out = write_fake_run(tmp_path / "run", n=4, times=(0.0, 12.0, 13.0, 17.0, 25.0), burst_at=17.0)
    res = render_run(out, width=64, height=48, fps=6, orbit_deg=20.0)
    assert res["video_error"] is None
    frames = iio.imread(res["video"], plugin="pyav") if _has_pyav() else _read_ffmpeg(res["video"])
    assert len(frames) == 60 == res["frame_count"]  # duration 10 s x 6 fps, evenly in time
    assert frames[0].shape == (48, 64, 3)
    assert len(res["stills"]) == 3
    panel = np.asarray(Image.open(res["panel"]))
    assert panel.shape[0] == 24 and panel.shape[1] > 3 * 32


def _has_pyav():
    try:
        import av  # noqa: F401
    except ImportError:
        return False
    return True


def _read_ffmpeg(path):
    import imageio.v2 as iio2
    with iio2.get_reader(path, format="FFMPEG") as r:
        return [f for f in r]


def test_without_ffmpeg_frames_are_png_and_error_says_how(tmp_path, monkeypatch):
    from tacrack.animate import render_run

    monkeypatch.setattr(render.io, "ffmpeg_available",
                        lambda: (False, render.io.FFMPEG_HINT + " (test)"))
    out = write_fake_run(tmp_path / "run", n=2, times=(0.0, 25.0), burst_at=None)
    res = render_run(out, width=32, height=24, fps=3, duration_s=1.0, stills=False, panel=False)
    assert res["video"] is None
    assert "pip install imageio-ffmpeg" in res["video_error"]
    assert len(res["frames"]) == 3 and all(Path(f).exists() for f in res["frames"])


def test_cube_stages_pick_snapshot_at_or_before_13_17_25(tmp_path):
    from tacrack.animate import list_snapshots, select_stages

    out = write_fake_run(tmp_path / "run", n=2, times=(0.0, 10.0, 14.0, 18.0, 26.0), burst_at=None)
    snaps = list_snapshots(out)
    stages = select_stages(out, snaps, {"name": "cube"})
    assert [s.time_h for _, s in stages] == [10.0, 14.0, 18.0]


def test_plate_stages_sagging_cracking_broken(tmp_path):
    # fake plate: no break before 13 h (sag grows with t), a crack growing from
    # 13 h, two fragments at the last snapshot
    from tacrack.animate import list_snapshots, select_stages

    out = write_fake_run(tmp_path / "run", n=4, times=(0.0, 6.0, 12.0, 13.0, 20.0, 25.0),
                         scene="plate", burst_at=None)
    snaps = list_snapshots(out)
    stages = dict((name, s.time_h) for name, s in select_stages(out, snaps, {"name": "plate"}))
    assert stages == {"sagging": 12.0, "cracking": 13.0, "broken": 25.0}


def test_a_stopped_video_or_image_write_leaves_no_torn_file(tmp_path):
    """Renders are written to a temporary name and renamed (issue 9): an error while a
    video is being encoded leaves neither a partial animation.mp4 nor the temporary file;
    a finished one is in place under its name."""
    import numpy as np
    import pytest
    import render
    ok, info = render.io.ffmpeg_available()
    assert ok, info  # imageio-ffmpeg is a dependency: MP4 output must work
    frame = np.zeros((16, 16, 3), np.uint8)
    with pytest.raises(RuntimeError):
        with render.io.Mp4Writer(tmp_path / "animation.mp4", fps=2) as w:
            w.append(frame)
            raise RuntimeError("stopped")
    assert sorted(p.name for p in tmp_path.iterdir()) == []
    with render.io.Mp4Writer(tmp_path / "animation.mp4", fps=2) as w:
        w.append(frame)
    render.write_png(tmp_path / "still.png", frame)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["animation.mp4", "still.png"]
