"""tacrack.plot: the metrics plot of a run, its command, and the animation's inset.

Two tiny runs (cube and plate, no render) are made once for the module; the plot's
content is checked through its helpers and its matplotlib figure (panels, stage
lines at data x), its pixels only for size and for not being blank.
"""
from __future__ import annotations

import csv
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest
from PIL import Image

from tacrack import plot
from tacrack.recorder import TMP_PREFIX

CURVE_RGB = tuple(int(plot.CURVE_COLOR[i:i + 2], 16) for i in (1, 3, 5))


def _demo(*args):
    return subprocess.run([sys.executable, "-m", "tacrack.demo", *args], capture_output=True,
                          text=True, timeout=600)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("plot_runs")
    out = {}
    for scene in ("cube", "plate"):
        folder = base / scene
        r = _demo(scene, "--preset", "tiny", "--no-render", "-q", "--out", str(folder))
        assert r.returncode == 0, r.stderr
        out[scene] = folder
    return out


def _png(path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def _curve_pixels(img: np.ndarray, tol: int = 24) -> int:
    return int((np.abs(img.astype(int) - CURVE_RGB) <= tol).all(axis=2).sum())


@pytest.mark.parametrize("scene", ["cube", "plate"])
@pytest.mark.parametrize("size", [(1280, 720), (640, 400)])
def test_plot_is_the_asked_size_and_not_blank(runs, scene, size, tmp_path):
    w, h = size
    path = plot.plot_run(runs[scene], tmp_path / "p.png", width=w, height=h)
    assert path == tmp_path / "p.png" and path.is_file()
    img = _png(path)
    assert img.shape == (h, w, 3)
    assert img.std() > 20.0
    assert _curve_pixels(img) > 0.004 * w * h, _curve_pixels(img)  # the curves are drawn
    assert [p.name for p in tmp_path.iterdir()] == ["p.png"]  # no temporary left


def test_default_path_is_out_plot_png(runs):
    path = plot.plot_run(runs["cube"])
    assert path == runs["cube"] / "plot.png"
    assert _png(path).shape == (720, 1280, 3)
    assert not [p for p in runs["cube"].iterdir() if p.name.startswith(TMP_PREFIX)]


def test_panels_sag_only_for_the_plate(runs):
    cube_rows, cube_scene = plot.read_rows(runs["cube"]), plot.read_scene(runs["cube"])
    plate_rows, plate_scene = plot.read_rows(runs["plate"]), plot.read_scene(runs["plate"])
    assert cube_scene["name"] == "cube" and plate_scene["name"] == "plate"
    base = ["broken_springs", "cracked_surface", "fragments"]
    if _has_depth(cube_rows):  # metrics.csv of this version records the deepest crack
        base.append("deepest_crack_cm")
    assert plot.panels_for(cube_rows, cube_scene) == base  # cube metrics have a tip_sag_cm too
    assert plot.panels_for(plate_rows, plate_scene) == base + ["tip_sag_cm"]
    # any scene on a finite table has the sag panel; a name alone does not decide it
    other = dict(cube_scene, name="layer", support={"table_x_max": 1.5})
    assert plot.panels_for(cube_rows, other)[-1] == "tip_sag_cm"
    assert "tip_sag_cm" not in plot.panels_for(cube_rows, dict(other, support={"table_x_max": "inf"}))
    # the figure has exactly those panels, in that order
    for rows, scene in ((cube_rows, cube_scene), (plate_rows, plate_scene)):
        fig = plot.figure_for(rows, scene)
        assert [ax.get_gid() for ax in fig.axes] == plot.panels_for(rows, scene)


def test_cracked_surface_counts_from_the_first_row(runs):
    rows = plot.read_rows(runs["cube"])
    y = plot.panel_values(rows, "cracked_surface")
    s = np.array([r["surface_springs"] for r in rows])
    assert y[0] == 0 and np.array_equal(y, s - s[0])
    assert y[-1] > 0  # the tiny cube cracks


def _has_depth(rows) -> bool:
    return all("deepest_crack_cm" in r for r in rows) and \
        np.isfinite([r["deepest_crack_cm"] for r in rows]).any()


def _stage_x(fig) -> list[set]:
    return [{float(x) for line in ax.get_lines() if line.get_gid() == "stage"
             for x in line.get_xdata()} for ax in fig.axes]


def test_stage_lines_at_the_papers_times(runs):
    cube_rows, cube_scene = plot.read_rows(runs["cube"]), plot.read_scene(runs["cube"])
    plate_rows, plate_scene = plot.read_rows(runs["plate"]), plot.read_scene(runs["plate"])
    assert [m.hour for m in plot.stage_marks(cube_scene)] == [13.0, 17.0, 25.0]
    plate = plot.stage_marks(plate_scene)
    assert [(m.hour, m.label) for m in plate] == [
        (10.0, "bent"), (20.0, "cracks across"), (55.0, "broken at the table edge")]
    assert plot.stage_marks({"name": "dish"}) == [] and plot.stage_marks({}) == []
    n_cube = len(plot.panels_for(cube_rows, cube_scene))
    n_plate = len(plot.panels_for(plate_rows, plate_scene))
    assert _stage_x(plot.figure_for(cube_rows, cube_scene)) == [{13.0, 17.0, 25.0}] * n_cube
    assert _stage_x(plot.figure_for(plate_rows, plate_scene)) == [{10.0, 20.0, 55.0}] * n_plate
    labels = [t.get_text() for t in plot.figure_for(plate_rows, plate_scene).axes[0].texts
              if t.get_gid() == "stage-label"]
    assert labels == ["bent (10 h)", "cracks across (20 h)", "broken at the table edge (55 h)"]
    # marks past the end of a short run are left out, not drawn off the data
    short = [r for r in plate_rows if r["time_h"] <= 15.0]
    assert [m.hour for m in plot.visible_stage_marks(short, plate_scene)] == [10.0]
    assert _stage_x(plot.figure_for(short, plate_scene))[0] == {10.0}
    assert _stage_x(plot.figure_for(cube_rows, {"name": "cup"})) == [set()] * n_cube


def _copy_with_column(src, dst, name, values):
    """A copy of the run folder whose metrics.csv has column ``name`` set to ``values``
    (replaced where the run recorded it, appended otherwise)."""
    shutil.copytree(src, dst)
    with open(src / "metrics.csv", newline="") as f:
        rows = list(csv.reader(f))
    if name not in rows[0]:
        rows[0].append(name)
        for row in rows[1:]:
            row.append("")
    col = rows[0].index(name)
    for row, v in zip(rows[1:], values):
        row[col] = v
    with open(dst / "metrics.csv", "w", newline="") as f:
        csv.writer(f).writerows(rows)
    return dst


def _drop_column(src, dst, name):
    shutil.copytree(src, dst)
    with open(src / "metrics.csv", newline="") as f:
        rows = list(csv.reader(f))
    if name in rows[0]:
        col = rows[0].index(name)
        rows = [r[:col] + r[col + 1:] for r in rows]
    with open(dst / "metrics.csv", "w", newline="") as f:
        csv.writer(f).writerows(rows)
    return dst


def test_deepest_crack_panel_when_present_and_finite(runs, tmp_path):
    n = len(plot.read_rows(runs["cube"]))
    depth = [f"{0.1 * i:g}" for i in range(n)]
    with_depth = _copy_with_column(runs["cube"], tmp_path / "depth", "deepest_crack_cm", depth)
    rows, scene = plot.read_rows(with_depth), plot.read_scene(with_depth)
    assert plot.panels_for(rows, scene)[-1] == "deepest_crack_cm"
    fig = plot.figure_for(rows, scene)
    assert fig.axes[-1].get_gid() == "deepest_crack_cm"
    assert np.allclose(fig.axes[-1].get_lines()[0].get_ydata(), [0.1 * i for i in range(n)])
    assert _png(plot.plot_run(with_depth, width=900, height=700)).shape == (700, 900, 3)
    nan = _copy_with_column(runs["cube"], tmp_path / "nan", "deepest_crack_cm", ["nan"] * n)
    assert "deepest_crack_cm" not in plot.panels_for(plot.read_rows(nan), scene)
    older = _drop_column(runs["cube"], tmp_path / "older", "deepest_crack_cm")  # an older run
    rows = plot.read_rows(older)
    assert "deepest_crack_cm" not in rows[0]
    assert plot.panels_for(rows, scene) == ["broken_springs", "cracked_surface", "fragments"]
    assert _png(plot.plot_run(older)).shape == (720, 1280, 3)


def test_unusable_folders_raise_one_line(runs, tmp_path):
    with pytest.raises(plot.PlotInputError, match="is not a folder"):
        plot.plot_run(tmp_path / "nowhere")
    with pytest.raises(plot.PlotInputError, match="no metrics.csv"):
        plot.plot_run(tmp_path)
    (tmp_path / "metrics.csv").write_text("")
    with pytest.raises(plot.PlotInputError, match="empty"):
        plot.plot_run(tmp_path)
    header = (runs["cube"] / "metrics.csv").read_text().splitlines()[0]
    (tmp_path / "metrics.csv").write_text(header + "\n")
    with pytest.raises(plot.PlotInputError, match="no rows"):
        plot.plot_run(tmp_path)
    good = (runs["cube"] / "metrics.csv").read_text().splitlines()
    (tmp_path / "metrics.csv").write_text("\n".join(good[:3] + ["5.0,0,97"]) + "\n")
    with pytest.raises(plot.PlotInputError, match="line 4") as exc:
        plot.plot_run(tmp_path)
    assert "\n" not in str(exc.value)
    (tmp_path / "metrics.csv").write_text("\n".join([good[0], "x" + good[1]]) + "\n")
    with pytest.raises(plot.PlotInputError, match="time_h is not a number"):
        plot.plot_run(tmp_path)
    (tmp_path / "metrics.csv").write_bytes(b"time_h,broken\xff\n")
    with pytest.raises(plot.PlotInputError):
        plot.plot_run(tmp_path)
    with pytest.raises(plot.PlotInputError, match="width"):
        plot.plot_run(runs["cube"], tmp_path / "x.png", width=10)
    assert not list(tmp_path.glob("*.png"))


def test_command_writes_the_plot(runs, tmp_path):
    target = tmp_path / "cube.png"
    r = _demo("plot", str(runs["cube"]), "--width", "800", "--height", "450", "--path", str(target))
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str(target)
    assert _png(target).shape == (450, 800, 3)


@pytest.mark.parametrize("case", ["missing folder", "no metrics.csv", "bad width"])
def test_command_errors_are_one_line_exit_2(tmp_path, case):
    args = {"missing folder": [str(tmp_path / "nowhere")],
            "no metrics.csv": [str(tmp_path)],
            "bad width": [str(tmp_path), "--width", "abc"]}[case]
    r = _demo("plot", *args)
    assert r.returncode == 2
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("python -m tacrack.demo plot: error:"), r.stderr
    assert "Traceback" not in r.stderr


@pytest.fixture(scope="module")
def inset(runs):
    return plot.InsetPlot.from_run(runs["cube"], size=(320, 180))


def test_inset_size_and_static_image(inset, runs):
    img = inset.frame(14.0)
    assert img.shape == (180, 320, 4) and img.dtype == np.uint8
    assert inset.base.shape == (180, 320, 4) and not inset.base.flags.writeable
    assert _curve_pixels(inset.base[:, :, :3]) > 150
    assert (inset.base[:, :, 3] > 0).all()  # a translucent card, no holes
    other = plot.InsetPlot(plot.read_rows(runs["plate"]), plot.read_scene(runs["plate"]),
                           size=(400, 240))
    assert (other.width, other.height) == (400, 240)
    assert other.frame(30.0).shape == (240, 400, 4)


def test_inset_marker_moves_right_with_the_hour(inset, runs):
    rows = plot.read_rows(runs["cube"])
    hours = np.linspace(rows[0]["time_h"], rows[-1]["time_h"], 9)
    cols = []
    for hour in hours:
        changed = (inset.frame(hour) != inset.base).any(axis=2)
        assert changed.any()
        col = int(np.argmax(changed.sum(axis=0)))  # the vertical line, taller than the dot
        assert col == inset.marker_column(hour)
        cols.append(col)
    assert all(b > a for a, b in zip(cols, cols[1:])), cols
    left, top, right, bottom = inset.plot_box
    assert left - 1 <= cols[0] and cols[-1] <= right + 1
    # the dot is on the curve: value interpolated between frames (0 at 10 h, 15 at 15 h)
    t = [r["time_h"] for r in rows]
    b = [r["broken_springs"] for r in rows]
    assert inset.value_at(12.5) == pytest.approx(np.interp(12.5, t, b))
    changed = (inset.frame(12.5) != inset.base).any(axis=2)
    cy = inset.y_pixel(inset.value_at(12.5))
    x = inset.marker_column(12.5)
    rows_changed = np.nonzero(changed[:, x - 3] | changed[:, x + 3])[0]
    assert rows_changed.size and abs(rows_changed.mean() - cy) < 2.0
    # outside the run: held at the ends
    assert inset.marker_column(-5) == inset.marker_column(t[0])
    assert inset.marker_column(99) == inset.marker_column(t[-1])


def test_inset_frame_cost(inset):
    inset.frame(1.0)
    n = 200
    t0 = time.perf_counter()
    for i in range(n):
        inset.frame(0.1 * i)
    ms = (time.perf_counter() - t0) / n * 1e3
    print(f"\nInsetPlot.frame at 320 x 180: {ms:.3f} ms per call")  # measured, not asserted


@pytest.mark.parametrize("corner", plot.CORNERS)
def test_composite_changes_only_the_corner(inset, corner):
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (360, 640, 3), dtype=np.uint8)
    keep = frame.copy()
    out = inset.composite(frame, 14.0, corner=corner, margin=12)
    assert out.shape == frame.shape and out.dtype == np.uint8
    assert np.array_equal(frame, keep)  # the input is left alone
    changed = (out != frame).any(axis=2)
    rows, cols = np.nonzero(changed)
    top = 12 if corner.startswith("top") else 360 - 12 - 180
    left = 12 if corner.endswith("left") else 640 - 12 - 320
    assert rows.min() >= top and rows.max() < top + 180
    assert cols.min() >= left and cols.max() < left + 320
    assert changed.sum() > 0.9 * 180 * 320  # the card covers its box
    same = plot.composite(frame, inset.frame(14.0), corner=corner)
    assert np.array_equal(same, out)


def test_composite_blends_by_alpha():
    frame = np.full((20, 30, 3), 100, np.uint8)
    rgba = np.zeros((4, 5, 4), np.uint8)
    rgba[..., :3] = 200
    rgba[0, 0, 3] = 255
    rgba[1, 1, 3] = 128
    out = plot.composite(frame, rgba, corner="top-left", margin=2)
    assert (out[2, 2] == 200).all() and (out[3, 3] == 150).all()
    assert (out[4:6, 4:7] == 100).all()  # alpha 0 leaves the frame
    assert (out[0:2] == 100).all() and (out[:, 0:2] == 100).all()
    big = np.full((40, 50, 4), 255, np.uint8)  # larger than the frame: clipped
    assert plot.composite(frame, big, margin=0).shape == frame.shape
    with pytest.raises(ValueError):
        plot.composite(frame, rgba, corner="middle")
