"""Output that is never torn or lost (issue 9, output half): atomic files, a full disk,
replacing a folder that holds an earlier run, checkpoint and resume.

The runs are the tiny cube (seconds). Byte-identical means: every snapshot file and
lattice.npz equal byte for byte, metrics.csv equal with its wall-clock columns
(``recorder.WALL_COLUMNS``) left out.
"""
from __future__ import annotations

import csv
import errno
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import tacrack.demo as demo
import tacrack.recorder as recorder
from tacrack.recorder import WALL_COLUMNS, atomic_write, commit_staging, owned_files, staging_dir
from tacrack.scenes import get_scene, with_changes
from tacrack.simulation import Simulation

TINY = with_changes(get_scene("cube", "tiny"), frame_every_h=1.0)
"""the tiny cube, a frame every hour (26 frames, first break at 11.75 h, 36 broken at 25 h)"""


# --- helpers -------------------------------------------------------------------------------

def _metrics(folder: Path) -> list[dict]:
    rows = list(csv.DictReader(open(folder / "metrics.csv", newline="")))
    for r in rows:
        for c in WALL_COLUMNS:
            r.pop(c)
    return rows


def assert_same_run(a: Path, b: Path):
    """Folders a and b hold the same run: snapshots and lattice byte for byte, metrics
    without the wall clock."""
    sa = sorted(p.name for p in (a / "snapshots").glob("frame_*.npz"))
    sb = sorted(p.name for p in (b / "snapshots").glob("frame_*.npz"))
    assert sa == sb
    for name in sa:
        assert (a / "snapshots" / name).read_bytes() == (b / "snapshots" / name).read_bytes(), name
    assert (a / "lattice.npz").read_bytes() == (b / "lattice.npz").read_bytes()
    assert _metrics(a) == _metrics(b)


def _stop_at(hour):
    def observer(event, frame=None, **info):
        if event == "frame" and frame.time_h >= hour - 1e-9:
            raise KeyboardInterrupt
    return observer


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The tiny cube run once, never stopped."""
    out = tmp_path_factory.mktemp("reference") / "run"
    res = Simulation(TINY, out_dir=out).run()
    return out, res


@pytest.fixture
def no_reinit(monkeypatch):
    monkeypatch.setattr(demo, "init_taichi", lambda arch: None)  # the session's ti.init stays


def _cli(capsys, argv, *, stdout=False):
    """demo.main in-process: (exit status, stderr lines[, stdout])."""
    try:
        code = demo.main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    got = capsys.readouterr()
    err = [l for l in got.err.splitlines() if l.strip() and not l.startswith("[Taichi]")]
    return (code, err, got.out) if stdout else (code, err)


def _render_ok(capsys, folder) -> int:
    code, err = _cli(capsys, ["render", folder, "--width", "32", "--height", "24", "--no-video"])
    assert code == 0, err
    assert (folder / "panel.png").is_file()
    return code


def _whole(path: Path):
    with np.load(path, allow_pickle=False) as z:
        for k in z.files:
            np.asarray(z[k])


# --- atomic files ---------------------------------------------------------------------------

def test_a_failed_write_leaves_the_old_file(tmp_path):
    path = tmp_path / "metrics.csv"
    atomic_write(path, lambda fh: fh.write(b"old\n"))

    def half_then_full_disk(fh):
        fh.write(b"new, but only h")
        raise OSError(errno.ENOSPC, "No space left on device")
    with pytest.raises(OSError):
        atomic_write(path, half_then_full_disk)
    assert path.read_bytes() == b"old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.csv"]  # no temporary file left


class _DiskFull:
    """``open`` for tacrack.recorder: the ``fail_at``-th file opened for writing takes
    ``room`` bytes, then ENOSPC (what a full disk does to a write)."""

    def __init__(self, fail_at: int, room: int = 700):
        self.fail_at, self.room, self.opened = fail_at, room, 0

    def __call__(self, path, mode="r", *a, **kw):
        fh = open(path, mode, *a, **kw)
        if "w" not in mode and "+" not in mode:
            return fh
        self.opened += 1
        return _Limited(fh, self.room) if self.opened >= self.fail_at else fh


class _Limited:
    def __init__(self, fh, room):
        self._fh, self._room = fh, room

    def write(self, data):
        if len(data) > self._room:
            self._fh.write(data[:self._room])  # the start of it reaches the disk: a torn file
            self._room = 0
            raise OSError(errno.ENOSPC, "No space left on device")
        self._room -= len(data)
        return self._fh.write(data)

    def __getattr__(self, name):
        return getattr(self._fh, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._fh.close()


# files opened in order: lattice (1), then per frame k: snapshot (2k + 2), metrics.csv (2k + 3)
DISK_FULL = [(1, "the lattice", None), (8, "frame 3's snapshot", None),
             (9, "metrics.csv after frame 3", None),
             (9, "a row appended to a long metrics.csv", 500)]  # past 500 bytes (3 rows) rows are appended


@pytest.mark.parametrize("fail_at, what, rewrite_limit", DISK_FULL, ids=[w for _, w, _ in DISK_FULL])
def test_a_full_disk_keeps_every_frame_before_it(tmp_path, capsys, monkeypatch, no_reinit, reference,
                                                 fail_at, what, rewrite_limit):
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps({"scene": "cube", "preset": "tiny", "frame_every_h": 1.0}))
    out = tmp_path / "run"
    disk = _DiskFull(fail_at, room=100)
    monkeypatch.setattr(recorder, "open", disk, raising=False)
    if rewrite_limit:
        monkeypatch.setattr(recorder, "METRICS_REWRITE_BYTES", rewrite_limit)
    code, err = _cli(capsys, [scene, "--out", out, "--no-render", "--quiet"])
    monkeypatch.undo()
    monkeypatch.setattr(demo, "init_taichi", lambda arch: None)
    assert code == 1 and len(err) == 1 and "No space left on device" in err[0], err
    snaps = sorted((out / "snapshots").glob("*")) if (out / "snapshots").exists() else []
    assert all(not p.name.startswith(recorder.TMP_PREFIX) for p in out.rglob("*")), "temporary file left"
    if fail_at == 1:
        assert "no frame written" in err[0] and snaps == []
        assert not (out / "lattice.npz").exists()
        return
    frames = (fail_at - 1) // 2  # snapshots written whole before the failure
    # the hour of the frame that failed (frame 3, at 3 h), though the recorder's writer thread
    # reports it when the run is a frame further on
    assert "cannot write the output at 3.00 h" in err[0], err
    assert [p.name for p in snaps] == [f"frame_{k:05d}.npz" for k in range(frames)]
    for p in snaps:
        _whole(p)
    rows = _metrics(out)
    assert len(rows) == (fail_at - 2) // 2  # a row per frame before the failure
    assert f"{len(rows)} frame(s) kept" in err[0] and "resume with" in err[0], err
    _render_ok(capsys, out)
    # space again: the run goes on from its last frame with a row, as if never stopped
    if rewrite_limit:
        monkeypatch.setattr(recorder, "METRICS_REWRITE_BYTES", rewrite_limit)
    code, err = _cli(capsys, ["--resume", out, "--no-render", "--quiet"])
    assert code == 0, err
    assert not (out / "panel.png").exists() and not list(out.glob("still_*.png"))  # stale renders
    assert_same_run(reference[0], out)


def test_frames_written_in_the_background_are_the_ones_written_in_place(tmp_path, monkeypatch,
                                                                        reference):
    """The writer thread (recorder.BACKGROUND, the default) changes when the files are
    written, not what they hold: the same folder byte for byte as with writes in place."""
    monkeypatch.setattr(recorder, "BACKGROUND", False)
    Simulation(TINY, out_dir=tmp_path / "in_place").run()
    assert_same_run(reference[0], tmp_path / "in_place")


# --- replacing a folder that holds an earlier run --------------------------------------------

def _user_files(out: Path) -> dict:
    files = {out / "notes.txt": b"mine", out / "snapshots" / "notes.npz": b"mine too",
             out / "frames" / "cover.png": b"my picture", out / "export" / "ply" / "README": b"x"}
    for p, data in files.items():
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    return files


def _fake_renders(out: Path) -> list[Path]:
    paths = [out / "animation.mp4", out / "panel.png", out / "still_13p0h.png",
             out / "frames" / "frame_00000.png", out / "export" / "ply" / "frame_00000_0.00h.ply",
             out / "export" / "vtu" / "frames.pvd"]
    for p in paths:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"old render")
    return paths


def _tree(out: Path) -> dict:
    return {p: p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def test_the_command_line_refuses_an_earlier_run_without_overwrite(tmp_path, capsys, no_reinit):
    out = tmp_path / "run"
    code, err = _cli(capsys, ["cube", "--preset", "tiny", "--hours", "2", "--out", out, "--no-render",
                              "--quiet"])
    assert code == 0, err
    before = _tree(out)
    code, err = _cli(capsys, ["cube", "--preset", "tiny", "--hours", "3", "--out", out])
    assert code == 2 and len(err) == 1 and "--overwrite" in err[0] and "--resume" in err[0], err
    assert _tree(out) == before
    (tmp_path / "file").write_text("x")
    code, err = _cli(capsys, ["cube", "--preset", "tiny", "--out", tmp_path / "file"])
    assert code == 2 and len(err) == 1 and "not a folder" in err[0], err
    # a folder with only the user's files is written into, and they stay
    mine = tmp_path / "mine"
    files = _user_files(mine)
    code, err = _cli(capsys, ["cube", "--preset", "tiny", "--hours", "2", "--out", mine, "--no-render",
                              "--quiet"])
    assert code == 0, err
    assert all(p.read_bytes() == data for p, data in files.items())


def test_overwrite_replaces_only_tacracks_files(tmp_path, capsys, no_reinit):
    out = tmp_path / "run"
    code, _ = _cli(capsys, ["cube", "--preset", "tiny", "--hours", "6", "--out", out, "--no-render", "--quiet"])
    assert code == 0
    files = _user_files(out)
    renders = _fake_renders(out)
    code, err = _cli(capsys, ["cube", "--preset", "tiny", "--hours", "2", "--out", out, "--no-render",
                              "--quiet", "--overwrite"])
    assert code == 0, err
    assert all(p.read_bytes() == data for p, data in files.items())  # the user's files, untouched
    assert not any(p.exists() for p in renders)  # the old run's renders do not sit beside the new run
    assert sorted(p.name for p in (out / "snapshots").glob("frame_*.npz")) == \
        [f"frame_{k:05d}.npz" for k in range(2)]  # 0 and 2 h (tiny frames every 5 h, plus the end)
    assert [r["time_h"] for r in _metrics(out)] == ["0.0", "2.0"]
    assert not staging_dir(out).exists()


def test_a_replacing_run_stopped_before_its_first_frame_leaves_the_old_run(tmp_path, reference):
    out = tmp_path / "run"
    Simulation(with_changes(TINY, hours=3.0), out_dir=out).run()
    renders = _fake_renders(out)
    before = _tree(out)

    def stop_in_first_relaxation(event, **info):
        if event == "relax":
            raise KeyboardInterrupt
    sim = Simulation(TINY, out_dir=out, observers=[stop_in_first_relaxation])
    assert staging_dir(out).is_dir()  # the new lattice is staged, not in out
    with pytest.raises(KeyboardInterrupt):
        sim.run()
    assert _tree(out) == before and all(p.exists() for p in renders)
    assert not staging_dir(out).exists()


def test_a_kill_while_replacing_loses_nothing(tmp_path, monkeypatch, reference):
    """A kill at each rename of the swap (simulated: the rename raises), then the next run
    in the folder (here: resume) finishes the swap: the new run's frame 0 is whole and the
    old run's files are gone, the user's stay."""
    for stop_at in range(1, 4):
        out = tmp_path / f"run{stop_at}"
        Simulation(with_changes(TINY, hours=3.0, seed=5), out_dir=out).run()
        files = _user_files(out)
        renders = _fake_renders(out)
        calls = {"n": 0}
        real = os.replace

        def flaky(src, dst, st=staging_dir(out)):
            if Path(src).is_relative_to(st) and not Path(dst).is_relative_to(st):  # the swap's renames
                calls["n"] += 1
                if calls["n"] == stop_at:
                    raise KeyboardInterrupt  # "killed" before this rename
            return real(src, dst)
        monkeypatch.setattr(recorder.os, "replace", flaky)
        sim = Simulation(TINY, out_dir=out, observers=[_stop_at(1.0)])
        with pytest.raises(KeyboardInterrupt):
            sim.run()
        monkeypatch.undo()
        assert staging_dir(out).is_dir()  # the swap did not finish
        # nothing of the new run is lost: its first frame is whole, in out or in the staging folder
        sim = Simulation.resume(out)
        assert not staging_dir(out).exists() and sim.frame_index == 1
        sim.run()
        assert_same_run(reference[0], out)
        assert all(p.read_bytes() == data for p, data in files.items())
        assert not any(p.exists() for p in renders)


def test_commit_staging_is_safe_to_repeat(tmp_path):
    out = tmp_path / "run"
    Simulation(with_changes(TINY, hours=2.0), out_dir=out).run()
    assert commit_staging(out) is False  # no staging folder: nothing to do
    before = _tree(out)
    st = staging_dir(out)
    (st / "snapshots").mkdir(parents=True)
    (st / "lattice.npz").write_bytes(b"a run stopped before its first frame")
    assert commit_staging(out) is False
    assert not st.exists() and _tree(out) == before


# --- checkpoint and resume ------------------------------------------------------------------

RESUME_CASES = [
    ("static cube, stopped at 12 h", TINY, 12.0),
    ("static cube, stopped at the first frame", TINY, 0.0),
    ("gauge thresholds", with_changes(TINY, hours=16.0, **{"drying.threshold_scaling": "gauge"}), 12.0),
    ("moisture diffusion", with_changes(TINY, hours=10.0, **{"drying.model": "diffusion"}), 4.0),
    # h = 0.25 < the reference cell: the springs soften in teeth (state: spring_tooth)
    ("cohesive springs", with_changes(TINY, size=(2.0, 2.0, 2.0), cell_size=0.25, hours=16.0,
                                      **{"drying.threshold_scaling": "cohesive"}), 13.0),
    ("dynamic", with_changes(TINY, hours=2.0, **{"solver.method": "dynamic"}), 1.0),
    # a skin of 0.4 cm at h = 0.25 (state: node_skin_depth, spring_skin, spring_skin2, the
    # second clock); 50 breaks by 16 h, the first at 10.5 h
    ("skin depth", with_changes(TINY, size=(2.0, 2.0, 2.0), cell_size=0.25, hours=16.0,
                                **{"drying.skin_depth": 0.4}), 12.0),
    # h = 0.25 < the gauge: chains with part springs at their ends (state: spring_gauge_a2,
    # b2, wa, wb, cut by breaks)
    ("exact gauge", with_changes(TINY, size=(2.0, 2.0, 2.0), cell_size=0.25, hours=16.0,
                                 **{"drying.threshold_scaling": "gauge",
                                    "drying.gauge_fit": "exact"}), 12.0),
    # the criterion a band's mean (not state: remade from the lattice and the last geometry)
    ("gauge band", with_changes(TINY, size=(2.0, 2.0, 2.0), cell_size=0.25, hours=16.0,
                                **{"drying.threshold_scaling": "gauge", "drying.gauge_fit": "exact",
                                   "drying.gauge_band": 0.25}), 12.0),
]


@pytest.mark.parametrize("label, cfg, stop_h", RESUME_CASES, ids=[c[0] for c in RESUME_CASES])
def test_a_resumed_run_is_byte_identical(tmp_path, reference, label, cfg, stop_h):
    if cfg is TINY:
        ref, ref_res = reference
    else:
        ref = tmp_path / "ref"
        ref_res = Simulation(cfg, out_dir=ref).run()
    out = tmp_path / "run"
    sim = Simulation(cfg, out_dir=out, observers=[_stop_at(stop_h)])
    with pytest.raises(KeyboardInterrupt):
        sim.run()
    again = Simulation.resume(out)
    assert again.t == stop_h and again.frame_index == sim.frame_index
    res = again.run()
    assert_same_run(ref, out)
    # what is not in the state, restored: the break list, the frames, the released count
    assert res.first_break_h == ref_res.first_break_h
    assert len(res.breaks) == len(ref_res.breaks)
    for a, b in zip(res.breaks, ref_res.breaks):
        assert a.time_h == b.time_h and np.array_equal(a.springs, b.springs)
    strip = lambda f: {k: repr(v) for k, v in vars(f).items() if k not in WALL_COLUMNS}  # nan == nan
    assert [strip(f) for f in res.frames] == [strip(f) for f in ref_res.frames]
    assert again.released_count == int(ref_res.frames[-1].released_springs)
    assert res.frames[-1].wall_s >= res.frames[sim.frame_index - 1].wall_s  # the wall clock goes on


def test_a_run_of_fewer_hours_resumes_to_the_scenes_hours(tmp_path, reference):
    out = tmp_path / "run"
    Simulation(TINY, out_dir=out).run(hours=10.0)  # a 25 h scene run to 10 h only
    Simulation.resume(out).run()
    assert_same_run(reference[0], out)


def test_resume_goes_back_past_damaged_and_rowless_frames(tmp_path, reference):
    out = tmp_path / "run"
    sim = Simulation(TINY, out_dir=out, observers=[_stop_at(14.0)])
    with pytest.raises(KeyboardInterrupt):
        sim.run()
    snaps = sorted((out / "snapshots").glob("frame_*.npz"))
    # frame 14 lost its row (a kill between the snapshot and metrics.csv), frame 13 is damaged
    lines = (out / "metrics.csv").read_bytes().splitlines(keepends=True)
    (out / "metrics.csv").write_bytes(b"".join(lines[:-1]))
    snaps[13].write_bytes(snaps[13].read_bytes()[:5000])
    (out / "snapshots" / (recorder.TMP_PREFIX + "frame_00015.npz")).write_bytes(b"torn")
    again = Simulation.resume(out)
    assert again.t == 12.0 and again.frame_index == 13
    assert not (out / "snapshots" / "frame_00014.npz").exists()
    again.run()
    assert_same_run(reference[0], out)


def test_resume_on_the_command_line(tmp_path, capsys, no_reinit, reference):
    out = tmp_path / "run"
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps({"scene": "cube", "preset": "tiny", "frame_every_h": 1.0}))
    sim = Simulation(TINY, out_dir=out, observers=[_stop_at(7.0)])
    with pytest.raises(KeyboardInterrupt):
        sim.run()
    code, err = _cli(capsys, ["resume", out, "--no-render", "--quiet"])
    assert code == 0, err
    assert_same_run(reference[0], out)
    code, err, said = _cli(capsys, ["--resume", out, "--no-render"], stdout=True)
    assert code == 0 and err == [] and "nothing to resume" in said, (err, said)
    bad = [
        (["--resume", out, "--hours", "30"], "--hours"),
        (["--resume", out, "--seed", "3"], "--seed"),
        (["--resume", out, "--out", tmp_path / "x"], "--out"),
        (["cube", "--resume", out], "drop 'cube'"),
        (["resume"], "needs the output folder"),
        (["--resume", tmp_path / "nowhere"], "not a folder"),
        (["--resume", tmp_path], "not a tacrack output folder"),
    ]
    for argv, words in bad:
        code, err = _cli(capsys, argv)
        assert code == 2 and len(err) == 1 and words in err[0], (argv, err)
    # a folder with a metrics file but nothing to continue from
    empty = tmp_path / "empty"
    (empty / "snapshots").mkdir(parents=True)
    (empty / "metrics.csv").write_text(",".join(recorder.metric_fields()) + "\r\n")
    code, err = _cli(capsys, ["--resume", empty])
    assert code == 2 and len(err) == 1 and "no snapshot" in err[0] and "--overwrite" in err[0], err
    (empty / "metrics.csv").write_text("a,b\r\n1,2\r\n")
    code, err = _cli(capsys, ["--resume", empty])
    assert code == 2 and len(err) == 1 and "columns" in err[0], err


def test_resume_refuses_a_lattice_of_another_run(tmp_path):
    out = tmp_path / "run"
    sim = Simulation(TINY, out_dir=out, observers=[_stop_at(3.0)])
    with pytest.raises(KeyboardInterrupt):
        sim.run()
    z = dict(np.load(out / "lattice.npz"))
    z["spring_nodes"] = z["spring_nodes"][::-1].copy()
    np.savez(out / "lattice.npz", **z)
    with pytest.raises(recorder.ResumeError, match="lattice"):
        Simulation.resume(out)


# --- killed at random moments (subprocesses) -------------------------------------------------

def _env():
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    return env


KILLS = 8


def test_killed_at_random_moments_and_resumed_ends_byte_identical(tmp_path, reference):
    """The command line killed (SIGINT once, then SIGKILL) at random moments, resumed each
    time (started again with --overwrite when nothing was kept), ends with the folder of
    a run never stopped."""
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps({"scene": "cube", "preset": "tiny", "frame_every_h": 1.0}))
    out = tmp_path / "run"
    rng = random.Random(9)
    start = [sys.executable, "-m", "tacrack.demo", str(scene), "--out", str(out), "--no-render", "--quiet"]
    resume = [sys.executable, "-m", "tacrack.demo", "--resume", str(out), "--no-render", "--quiet"]
    cmd, kills, mid_run, log = start, 0, 0, []
    for attempt in range(40):
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(),
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        sig = None
        if kills < KILLS:
            try:
                p.wait(timeout=rng.uniform(0.8, 2.6))  # about 1 s to start, 2 s to run
            except subprocess.TimeoutExpired:
                sig = signal.SIGINT if kills == 0 else signal.SIGKILL
                p.send_signal(sig)
                kills += 1
        _, err = p.communicate(timeout=300)
        frames = len(list((out / "snapshots").glob("frame_*.npz"))) if (out / "snapshots").exists() else 0
        log.append(("resume" if cmd is resume else "start", sig.name if sig else "", p.returncode, frames))
        if p.returncode == 0:  # finished (a signal sent as the run ended can land while the
            break  # interpreter shuts down: exit 0, the run complete; the folder is checked below)
        lines = [l for l in err.splitlines() if l.strip() and not l.startswith("[Taichi]")]
        if sig == signal.SIGINT and p.returncode == 130:
            assert len(lines) == 1 and "interrupted" in lines[0], err
            assert "resume with" in lines[0] or frames == 0, err
        elif p.returncode not in (-signal.SIGKILL, -signal.SIGINT, 2):
            pytest.fail(f"exit {p.returncode}: {err[-2000:]}")
        if p.returncode == 2:  # resume with nothing to continue from: one line; start again
            assert cmd is resume and len(lines) == 1, err
            cmd = start + ["--overwrite"]
            continue
        mid_run += 0 < frames < 26
        cmd = resume
    else:
        pytest.fail(f"never finished: {log}")
    print(f"\n{kills} kills ({mid_run} with 1..25 frames kept), {len(log)} starts "
          f"(command, signal, exit, frames after): {log}")
    assert kills >= 3, log
    assert_same_run(reference[0], out)


def test_resume_finds_the_runs_copy_of_its_body_file(tmp_path, monkeypatch):
    """A body from a file: the run copied it into its folder; resume reads that copy
    (from anywhere) and goes on as the run would have."""
    from tacrack.scenes import scene_from_dict
    v = np.ones((6, 6, 4), bool)
    v[2:4, 2:4, 2:] = False  # a well in the top
    np.save(tmp_path / "body.npy", v)
    cfg = scene_from_dict({"scene": "cube", "preset": "tiny", "frame_every_h": 1.0, "hours": 14.0,
                           "geometry": {"kind": "voxels", "file": "body.npy"}})
    monkeypatch.chdir(tmp_path)
    Simulation(cfg, out_dir=tmp_path / "ref").run()
    sim = Simulation(cfg, out_dir=tmp_path / "run", observers=[_stop_at(9.0)])
    with pytest.raises(KeyboardInterrupt):
        sim.run()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    (tmp_path / "body.npy").unlink()  # only the run's copy is left
    Simulation.resume(tmp_path / "run").run()
    assert_same_run(tmp_path / "ref", tmp_path / "run")


def test_a_long_metrics_file_is_appended_to_with_the_same_bytes(tmp_path, monkeypatch, reference):
    monkeypatch.setattr(recorder, "METRICS_REWRITE_BYTES", 600)
    out = tmp_path / "run"
    Simulation(TINY, out_dir=out).run()
    assert_same_run(reference[0], out)
    assert (out / "metrics.csv").read_bytes().count(b"\r\n") == 27  # header and 26 rows, whole
