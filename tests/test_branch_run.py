"""demos/branch_run.py: a run continued from its last snapshot in a copy of its folder.

Reference: the resume contract (tacrack.resume): a run continued from a snapshot with its
scene unchanged goes on as it would have had it never stopped, so a branch without changes
ends in the state of the uninterrupted run, bit for bit. A branch with a change runs the
changed scene and leaves its source folder as it was."""

import numpy as np
import pytest

from tacrack.recorder import find_checkpoint
from tacrack.scenes import get_scene, with_changes
from tacrack.simulation import Simulation

from _helpers import demo_module


def _branch_run():
    return demo_module("branch_run")


def _cfg(hours):
    # the tiny cube breaks from about 10 h: 12 -> 16 h continues through break rounds
    return with_changes(get_scene("cube", "tiny"), hours=hours, frame_every_h=4.0)


def test_a_branch_without_changes_is_the_run_itself(tmp_path):
    br = _branch_run()
    src = tmp_path / "src"
    first = Simulation(_cfg(12.0), out_dir=src)
    first.run()
    whole = Simulation(_cfg(16.0))
    whole.run()
    rows_before = (src / "metrics.csv").read_bytes()
    sim = br.branch(src, tmp_path / "dst", br.check(src, 16.0, {}))
    assert sim.state.t == pytest.approx(16.0)
    # springs break between 12 and 16 h: the branch goes through break rounds
    assert whole.state.spring_broken.sum() > first.state.spring_broken.sum()
    assert np.array_equal(sim.state.spring_broken, whole.state.spring_broken)
    assert np.array_equal(sim.state.pull("x"), whole.state.pull("x"))
    assert (src / "metrics.csv").read_bytes() == rows_before  # the source is left as it was
    assert find_checkpoint(tmp_path / "dst").time_h == pytest.approx(16.0)


def test_a_branch_runs_the_changed_scene_and_refuses_bad_input(tmp_path, capsys):
    br = _branch_run()
    src = tmp_path / "src"
    Simulation(_cfg(12.0), out_dir=src).run()
    sim = br.branch(src, tmp_path / "dst", br.check(src, 14.0, {"solver.fracture": "batch"}))
    assert sim.config.solver.fracture == "batch"
    assert '"fracture": "batch"' in find_checkpoint(tmp_path / "dst").scene
    assert '"fracture": "batch"' not in find_checkpoint(src).scene
    # one-line errors and status 2, before anything is copied or initialised
    for argv, says in (([str(src), str(tmp_path / "dst"), "16"], "exists"),
                       ([str(src), str(tmp_path / "d2"), "soon"], "HOURS must be a number"),
                       ([str(src), str(tmp_path / "d2"), "16", "solver.nope=1"], "solver.nope"),
                       ([str(src), str(tmp_path / "d2"), "16", "fracture"], "not KEY=VALUE"),
                       ([str(src), str(tmp_path / "d2"), "10"], "at 12 h already"),
                       ([str(tmp_path / "none"), str(tmp_path / "d2"), "16"], "branch_run:")):
        assert br.main(argv) == 2
        err = capsys.readouterr().err
        assert says in err and err.count("\n") == 1, err
        assert not (tmp_path / "d2").exists()
