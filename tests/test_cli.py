"""The command line: help, one-line errors with exit status 2, a tiny run's outputs."""
import csv
import json
import subprocess
import sys

import numpy as np
import pytest


def _run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "tacrack.demo", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=600)


def test_help_explains_every_option():
    r = _run("--help")
    assert r.returncode == 0
    for opt in ("--preset", "--hours", "--seed", "--arch", "--out", "--solver", "--fracture",
                "--no-video", "--fps", "--orbit", "render"):
        assert opt in r.stdout


@pytest.mark.parametrize("args, words", [
    (["teapot"], "unknown scene"),
    (["cube", "--hours", "-1"], "must be >= 0"),
    (["cube", "--preset", "huge"], "invalid choice"),
    (["cube", "--cells", "0"], "must be positive"),
    (["cube", "--drying-step", "abc"], "not a number"),
    (["render", "/nonexistent/folder"], "not a tacrack output folder"),
])
def test_bad_input_is_one_line_and_exit_2(args, words):
    r = _run(*args)
    assert r.returncode == 2
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and words in lines[0], r.stderr
    assert "Traceback" not in r.stderr


def test_malformed_and_invalid_scene_files(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"scene": "cube", ')
    r = _run(str(bad))
    assert r.returncode == 2 and "malformed scene file" in r.stderr
    neg = tmp_path / "neg.json"
    neg.write_text(json.dumps({"scene": "cube", "preset": "tiny", "size": [-1, 1, 1]}))
    r = _run(str(neg))
    assert r.returncode == 2 and "size must be three positive numbers" in r.stderr
    unknown = tmp_path / "unknown.json"
    unknown.write_text(json.dumps({"scene": "cube", "colour": "red"}))
    r = _run(str(unknown))
    assert r.returncode == 2 and "colour" in r.stderr and "Traceback" not in r.stderr


def test_tiny_run_writes_metrics_and_snapshots(tmp_path):
    out = tmp_path / "run"
    r = _run("plate", "--preset", "tiny", "--hours", "3", "--out", str(out), "--no-render")
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert [float(x["time_h"]) for x in rows] == [0.0, 3.0]  # tiny frames every 5 h, plus the end
    assert float(rows[0]["tip_sag_cm"]) > 0  # the overhang sags under gravity
    snap = np.load(out / "snapshots" / rows[-1]["snapshot"])
    assert snap["node_position"].shape[1] == 3 and np.isfinite(snap["node_position"]).all()
    assert json.loads(str(snap["scene"]))["name"] == "plate"


def test_a_time_step_that_blows_up_stops_with_a_clear_error(tmp_path):
    out = tmp_path / "dyn"
    r = _run("cube", "--preset", "tiny", "--hours", "1", "--solver", "dynamic",
             "--dt-factor", "4", "--out", str(out), "--no-render")  # 4x the bound: the true limit is at most ~2x it
    assert r.returncode == 1
    assert "diverged" in r.stderr and "2/omega_max" in r.stderr and "--dt-factor" in r.stderr
    for f in (out / "snapshots").glob("*.npz"):
        assert np.isfinite(np.load(f)["node_position"]).all()
