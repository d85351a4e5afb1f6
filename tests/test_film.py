"""The film: compact frames, even drying time, cracks at the hour they broke, the MP4's
length, the deepest-crack metric."""
from __future__ import annotations

import numpy as np
import pytest

from tacrack import recorder
from tacrack.film import Timeline, even_times
from tacrack.scenes import get_scene, local_cube, with_changes
from tacrack.simulation import Simulation


@pytest.fixture(scope="module")
def cube_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("film") / "cube"
    sim = Simulation(local_cube("tiny"), out_dir=out)
    res = sim.run()
    return out, sim, res


def _snaps(out):
    return sorted((out / "snapshots").glob("frame_*.npz"))


def test_only_the_newest_frames_keep_the_state(cube_run):
    out, _, _ = cube_run
    snaps = _snaps(out)
    kinds = []
    for p in snaps:
        with np.load(p) as z:
            kinds.append("compact" in z.files)
    assert len(snaps) > recorder.FULL_FRAMES
    assert kinds == [True] * (len(snaps) - recorder.FULL_FRAMES) + [False] * recorder.FULL_FRAMES
    full = sum(p.stat().st_size for p, c in zip(snaps, kinds) if not c) / recorder.FULL_FRAMES
    small = np.mean([p.stat().st_size for p, c in zip(snaps, kinds) if c])
    print(f"\nfull frame {full / 1e3:.1f} kB, compact {small / 1e3:.1f} kB")
    assert small < full


def test_a_compact_frame_keeps_what_the_film_needs(cube_run):
    """Reference: the full snapshot itself. float32 positions round to within half an
    ulp, |dx| <= 2^-24 max|x|; float16 dryness in [0, 1] to within 2^-11 (half an ulp of
    a 10-bit mantissa at values below 1); masks and counts exact."""
    out, _, _ = cube_run
    full = recorder.read_frame(_snaps(out)[-1])
    back = recorder.expand_snapshot(recorder.compact_snapshot(full))
    x = full["node_position"]
    assert np.abs(back["node_position"] - x).max() <= 2.0 ** -24 * np.abs(x).max()
    assert np.abs(back["spring_dryness"] - full["spring_dryness"]).max() <= 2.0 ** -11
    for k in recorder.PACKED:
        assert np.array_equal(back[k], full[k]), k
    for k in ("time_h", "broken_springs", "fragments", "released_springs"):
        assert back[k] == full[k], k
    ratio = recorder.stretch_over_threshold(full["spring_nodes"], x, full["spring_rest_length"],
                                            full["spring_ratio_a"], full["spring_threshold"],
                                            full["spring_breakable"], full["spring_alive"])
    # float16 rounding: relative 2^-11 of each value
    assert np.all(np.abs(back["spring_ratio"] - ratio) <= 2.0 ** -11 * np.abs(ratio) + 1e-12)
    # compacting twice changes nothing
    again = recorder.compact_snapshot(recorder.compact_snapshot(full))
    assert all(np.array_equal(again[k], v) for k, v in recorder.compact_snapshot(full).items())


def test_even_times():
    t = even_times(0.0, 25.0, 240)
    assert len(t) == 240 and t[0] == 0.0 and t[-1] == 25.0
    assert np.allclose(np.diff(t), 25.0 / 239, rtol=0, atol=1e-12)


def _timeline(out, sim):
    snaps = _snaps(out)
    times = [float(recorder.read_frame(p)["time_h"]) for p in snaps]
    return Timeline(snaps, times, sim.lattice.tet_springs, sim.lattice.spring_count), snaps, times


def test_cracks_appear_at_the_hour_they_broke(cube_run):
    """Reference: the run's own break log. Between two snapshots the film's broken set at
    hour t is the earlier snapshot's plus the rounds at or before t; at each snapshot it
    is the snapshot's own."""
    out, sim, res = cube_run
    tl, snaps, times = _timeline(out, sim)
    assert tl.has_log
    hour = np.full(sim.lattice.spring_count, np.inf)
    for ev in res.breaks:
        hour[ev.springs] = np.minimum(hour[ev.springs], ev.time_h)
    assert np.array_equal(tl.break_hour, hour)
    for p, t in zip(snaps, times):
        z = recorder.read_frame(p)
        body = tl.at(t)
        assert np.array_equal(body.spring_alive, z["spring_alive"])
        assert np.array_equal(body.node_position, z["node_position"])
    # inside an interval with breaks: they appear one round at a time, not all at once
    rounds = sorted({ev.time_h for ev in res.breaks})
    k = next(i for i in range(len(times) - 1)
             if sum(times[i] < r < times[i + 1] for r in rounds) >= 1)
    inner = [r for r in rounds if times[k] < r < times[k + 1]]
    a = recorder.read_frame(snaps[k])
    for r in inner:
        body = tl.at(r)
        want = a["spring_alive"] & ~((hour > times[k]) & (hour <= r))
        assert np.array_equal(body.spring_alive, want)
    before = tl.at(inner[0] - 1e-3).spring_alive.sum()
    after = tl.at(inner[0]).spring_alive.sum()
    assert after < before, "the first round between the snapshots shows at its hour"
    # positions halfway are the mean of the two snapshots'
    b = recorder.read_frame(snaps[k + 1])
    mid = tl.at(0.5 * (times[k] + times[k + 1])).node_position
    assert np.allclose(mid, 0.5 * (a["node_position"] + b["node_position"]), rtol=0, atol=1e-12)
    # over the whole film the broken set only grows
    counts = [(~tl.at(t).spring_alive).sum() for t in even_times(times[0], times[-1], 60)]
    assert all(np.diff(counts) >= 0)


def test_the_mp4_has_the_asked_frames_and_length(cube_run, tmp_path):
    """duration x fps frames, at fps: read back from the file (ffmpeg's own count)."""
    import shutil

    import imageio.v3 as iio

    import taichi as ti  # noqa: F401 - initialised by conftest
    from tacrack.animate import render_run
    out, _, _ = cube_run
    folder = tmp_path / "copy"
    shutil.copytree(out, folder)
    res = render_run(folder, width=96, height=64, fps=24, duration_s=2.0, stills=False, panel=False)
    assert res["frame_count"] == 48
    meta = iio.immeta(folder / "animation.mp4")
    frames = sum(1 for _ in iio.imiter(folder / "animation.mp4"))
    assert frames == 48 and meta["fps"] == 24.0
    assert abs(meta["duration"] - 2.0) <= 1 / 24


def test_deepest_crack_metric(tmp_path):
    """Reference: for a box the depth below its drying faces is the distance to the
    nearest of those planes (the chamfer distance is exact along an axis); the metric is
    the largest such depth over the broken springs' ends."""
    cfg = with_changes(local_cube("tiny"), hours=25.0)
    sim = Simulation(cfg, out_dir=tmp_path)
    res = sim.run()
    x = sim.model.x_rest
    lo, hi = x.min(axis=0), x.max(axis=0)
    planes = np.stack([x[:, 0] - lo[0], hi[0] - x[:, 0], x[:, 1] - lo[1], hi[1] - x[:, 1],
                       hi[2] - x[:, 2]], axis=1).min(axis=1)
    assert np.allclose(sim.model.node_depth, planes, rtol=0, atol=1e-12)
    broken = sim.state.spring_broken
    assert broken.any()
    want = planes[sim.lattice.spring_nodes[broken]].max()
    assert res.frames[-1].deepest_crack_cm == pytest.approx(want, abs=1e-12)
    assert all(f.deepest_crack_cm == 0.0 for f in res.frames if f.broken_springs == 0)


@pytest.fixture(scope="module")
def cut_plate(tmp_path_factory):
    """The tiny plate with every spring that crosses a plane just past the table edge cut
    at 1 h: its overhang has no support left and falls."""
    out = tmp_path_factory.mktemp("fall") / "plate"
    cfg = with_changes(get_scene("plate", "tiny"), hours=3.0, frame_every_h=1.0)
    sim = Simulation(cfg, out_dir=out)
    sim.run(hours=1.0)
    x, ends = sim.model.x_rest, sim.lattice.spring_nodes
    cut_x = cfg.support.table_x_max + 0.5 * cfg.cell_size
    across = (x[ends[:, 0], 0] < cut_x) != (x[ends[:, 1], 0] < cut_x)
    sim.break_springs(np.nonzero(across & sim.state.spring_alive)[0])
    sim.record()
    sim.run()
    return out, sim, cfg


def test_a_piece_that_breaks_off_falls_to_the_floor_and_rests(cut_plate):
    """Reference: the floor at z = -table_height and the table's edge. The piece ends
    with its lowest node on the floor, beyond the edge, still, and stays there. The
    contact springs of the touching points add up to at least M w_c^2 (falling.py), so
    the rest penetration is at most M g / (M w_c^2) = g / w_c^2 (2.5e-4 cm)."""
    from tacrack.physics.falling import CONTACT_OMEGA_RAD_S
    out, sim, cfg = cut_plate
    falls = sim.result.falls
    assert len(falls) == 1
    f = falls[0]
    assert f.time_h == 1.0 and f.result.at_rest
    x = sim.state.pull("x")
    piece = x[f.nodes]
    floor = -cfg.support.table_height
    assert abs(piece[:, 2].min() - floor) <= sim.model.gravity / CONTACT_OMEGA_RAD_S ** 2
    assert piece[:, 0].mean() > cfg.support.table_x_max
    assert np.array_equal(piece, f.result.final_points)  # frozen where it came to rest
    assert sim.state.node_frozen[f.nodes].all()
    # still: its points move less than rest_speed x keyframe step over the last keyframe
    r = f.result
    last = r.points_at(f.points0, r.times_s[-1]) - r.points_at(f.points0, r.times_s[-2])
    speed = np.linalg.norm(last, axis=1).max() / (r.times_s[-1] - r.times_s[-2])
    assert speed < 0.5  # cm/s, the module's default rest speed
    # part of the following frames and of the fragment count
    assert all(fr.fragments >= 2 for fr in sim.result.frames if fr.time_h > 1.0)
    snap = recorder.read_frame(sorted((out / "snapshots").glob("frame_*.npz"))[-1])
    assert np.array_equal(snap["node_position"][f.nodes], piece)
    back = recorder.falls_from_snapshot(snap)
    assert len(back) == 1 and np.array_equal(back[0].nodes, f.nodes)
    assert np.allclose(back[0].result.final_points, piece, rtol=0, atol=1e-9)


def test_the_film_plays_the_fall(cut_plate):
    """The fall's frames go from where the piece broke off to where it rests, with the
    drying clock stopped at the fall's hour; before it the piece hangs, after it lies."""
    from tacrack.animate import FALL_SLOW, film_bodies
    out, sim, cfg = cut_plate
    snaps = _snaps(out)
    times = [float(recorder.read_frame(p)["time_h"]) for p in snaps]
    tl = Timeline(snaps, times, sim.lattice.tet_springs, sim.lattice.spring_count)
    assert len(tl.falls) == 1
    f = tl.falls[0]
    bodies = list(film_bodies(tl, 13, fps=24))
    falling = [(b, label) for b, label in bodies if "falling" in label]
    duration = f.result.times_s[-1]
    assert len(falling) == int(np.ceil(duration * FALL_SLOW * 24))
    assert all(b.time_h == f.time_h for b, _ in falling)
    assert np.allclose(falling[-1][0].node_position[f.nodes], f.result.final_points, atol=1e-9)
    z_low = [b.node_position[f.nodes, 2].min() for b, _ in falling]
    assert z_low[-1] < z_low[0]
    after = tl.at(times[-1]).node_position[f.nodes]
    assert np.allclose(after, f.result.final_points, atol=1e-9)
    before = tl.at(0.5).node_position[f.nodes]  # hangs over the edge, above the floor
    assert before[:, 2].min() > -cfg.support.table_height + cfg.cell_size


def test_a_stop_before_the_last_compaction_is_finished_by_resume(tmp_path, monkeypatch):
    """A kill after the last frame but before the frame FULL_FRAMES back was compacted
    leaves that one whole; resume finds the run complete and compacts it, so the folder is
    byte for byte the one of a run never stopped."""
    cfg = local_cube("tiny")
    Simulation(cfg, out_dir=tmp_path / "ref").run()
    skipped = []
    real = recorder.Recorder._demote

    def flaky(self, index):
        if index == 2:  # the last one a 6-frame run compacts
            skipped.append(index)
            return
        real(self, index)
    monkeypatch.setattr(recorder.Recorder, "_demote", flaky)
    Simulation(cfg, out_dir=tmp_path / "run").run()
    monkeypatch.setattr(recorder.Recorder, "_demote", real)
    assert skipped
    with np.load(tmp_path / "run" / "snapshots" / "frame_00002.npz") as z:
        assert "compact" not in z.files
    with pytest.raises(recorder.RunComplete):
        Simulation.resume(tmp_path / "run")
    for p in _snaps(tmp_path / "ref"):
        assert (tmp_path / "run" / "snapshots" / p.name).read_bytes() == p.read_bytes(), p.name
