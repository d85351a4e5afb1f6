"""What a run shows while it runs (tacrack.progress.RunReport): a live bar on a terminal,
the per-frame lines otherwise, -q and -v, and the per-frame lines appended to OUT/run.log."""
import io
import math
import os
import subprocess
import sys
import time
import types

import numpy as np
import pytest

from tacrack.progress import LOG_NAME, RunReport, wants_bar


def _fake_sim(hours=25.0, t=0.0):
    """What RunReport reads of a Simulation: the clock, the scene's name and hours, the
    frames so far, the observers, the rest positions (for the tip-sag rule)."""
    model = types.SimpleNamespace(x_rest=np.array([[0.0, 0, 0], [1.0, 1, 1]]), table_x_max=math.inf)
    return types.SimpleNamespace(t=t, config=types.SimpleNamespace(name="cube", hours=hours),
                                 result=types.SimpleNamespace(frames=[]), observers=[], model=model)


def _frame(t, wall, broken=0, moisture=math.nan):
    return types.SimpleNamespace(time_h=t, wall_s=wall, broken_springs=broken, fragments=1,
                                 max_stretch_ratio=0.9, tip_sag_cm=0.0, relax_iterations=7,
                                 cg_iterations=120, breaks_this_step=broken, break_cap_hit=False,
                                 surface_springs=400, elastic_energy=1.5, mean_moisture=moisture,
                                 moisture_s=0.2)


def _drive(report, sim, out=None):
    """A run of three frames (0, 5, 10 h) with one relaxation and one break round between."""
    report.start(sim, out)
    with report:
        report.frame(_frame(0.0, 1.0))
        sim.t = 2.5
        for fn in sim.observers:
            fn("relax", result=types.SimpleNamespace(newton_iterations=3, cg_iterations=40,
                                                     residual=5e-5))
        sim.t = 5.0
        for fn in sim.observers:
            fn("break", springs=np.arange(4), released=np.arange(1))
        report.frame(_frame(5.0, 3.0, broken=4))
        sim.t = 10.0
        report.frame(_frame(10.0, 5.0, broken=4))
    report.note("done in 5 s")
    report.close()


def test_lines_when_not_a_terminal_and_the_log_gets_them(tmp_path):
    out = io.StringIO()
    report = RunReport(stream=out)
    assert report.mode == "lines" and not wants_bar(out)
    _drive(report, _fake_sim(), tmp_path)
    printed = out.getvalue().splitlines()
    frame_lines = [l for l in printed if "broken" in l]
    assert len(frame_lines) == 3 and "left ~" in frame_lines[1]  # 5 h in 2 s: 20 h more in 8 s
    assert "left ~8 s" in frame_lines[1]
    assert not any("relaxed" in l or "break round" in l for l in printed)  # no solver detail
    log = (tmp_path / LOG_NAME).read_text().splitlines()
    assert log[0].startswith("# ") and "tacrack run" in log[0]
    assert [l for l in log if "broken" in l] == frame_lines
    assert log[-1] == "done in 5 s"


def test_log_is_appended_by_each_run_and_flushed_per_line(tmp_path):
    _drive(RunReport(stream=io.StringIO()), _fake_sim(), tmp_path)
    report = RunReport(stream=io.StringIO(), quiet=True)
    report.start(_fake_sim(), tmp_path)
    report.frame(_frame(0.0, 1.0))
    # read while the report is still open: the line is on disk already
    log = (tmp_path / LOG_NAME).read_text().splitlines()
    assert sum(l.startswith("# ") for l in log) == 2  # two runs, two start lines
    assert len([l for l in log if "broken" in l]) == 4
    report.close()


def test_quiet_prints_no_frame_but_logs_every_frame(tmp_path):
    out = io.StringIO()
    report = RunReport(stream=out, quiet=True, verbose=True)  # quiet wins
    assert report.mode == "quiet" and not report.verbose
    report.message("12.00 h: 3 nodes broke off without support: frozen where they are")
    _drive(report, _fake_sim(), tmp_path)
    assert out.getvalue().splitlines() == ["done in 5 s"]
    log = (tmp_path / LOG_NAME).read_text()
    assert log.count("broken") == 3


def test_verbose_adds_solver_detail(tmp_path):
    out = io.StringIO()
    _drive(RunReport(stream=out, verbose=True), _fake_sim(), tmp_path)
    text = out.getvalue()
    assert "2.50 h  relaxed: 3 Newton, 40 CG, residual 5.00e-05" in text
    assert "5.00 h  break round: 4 spring(s), 1 loose strand(s) released" in text
    assert "7 Newton / 120 CG iterations, 4 breaks" in text
    assert text.count("broken") >= 3
    assert "relaxed" in (tmp_path / LOG_NAME).read_text()


def test_bar_shows_hour_frames_breaks_and_time_left(tmp_path):
    out = io.StringIO()
    report = RunReport(stream=out, bar=True)
    assert report.mode == "bar"
    sim = _fake_sim()
    report.start(sim, tmp_path)
    with report:
        report.frame(_frame(0.0, 1.0))
        time.sleep(0.05)
        sim.t = 5.0
        for fn in sim.observers:
            fn("break", springs=np.arange(6), released=np.arange(0))
        fields = report.bar_fields()
        assert fields["hour"].strip() == "5.00 / 25 h"
        assert fields["frames"] == "1 frame(s)" and fields["broken"] == "broken 6"
        assert fields["left"].startswith("left ") and fields["left"] != "left ?"
        sim.t = 25.0
        report.frame(_frame(25.0, 2.0, broken=9))
        assert report.bar_fields()["left"] == "done"
    shown = out.getvalue()
    assert "cube" in shown and "25.00 / 25 h" in shown and "2 frame(s)" in shown and "broken 9" in shown
    assert "max stretch" not in shown  # the bar stands for the frame lines ...
    assert (tmp_path / LOG_NAME).read_text().count("max stretch") == 2  # ... which the log keeps


def test_a_stop_is_logged(tmp_path):
    report = RunReport(stream=io.StringIO())
    sim = _fake_sim()
    report.start(sim, tmp_path)
    with pytest.raises(KeyboardInterrupt):
        with report:
            report.frame(_frame(0.0, 1.0))
            sim.t = 3.25
            raise KeyboardInterrupt
    report.close()
    assert (tmp_path / LOG_NAME).read_text().splitlines()[-1] == \
        "# stopped at 3.25 h by KeyboardInterrupt; 1 frame(s) written"


def test_an_unwritable_log_is_one_warning_and_the_run_goes_on(tmp_path, capsys):
    report = RunReport(stream=io.StringIO())
    report.start(_fake_sim(), tmp_path / "no" / "such" / "folder")
    report.frame(_frame(0.0, 1.0))
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "warning: no run.log" in err


# --- the command line -------------------------------------------------------------------------

def _cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "tacrack.demo", *args], capture_output=True,
                          text=True, timeout=600, **kw)


def test_cli_lines_quiet_verbose_and_run_log(tmp_path):
    base = ("cube", "--preset", "tiny", "--hours", "5", "--no-render")
    r = _cli(*base, "--out", str(tmp_path / "a"))
    assert r.returncode == 0, r.stderr
    frames = [l for l in r.stdout.splitlines() if "max stretch" in l]
    assert len(frames) == 2 and frames[-1].endswith("done")
    log = (tmp_path / "a" / LOG_NAME).read_text().splitlines()
    assert [l for l in log if "max stretch" in l] == frames
    assert any(l.startswith("done in") for l in log)

    r = _cli(*base, "-q", "--out", str(tmp_path / "q"))
    assert r.returncode == 0, r.stderr
    assert "max stretch" not in r.stdout and "done in" in r.stdout
    assert (tmp_path / "q" / LOG_NAME).read_text().count("max stretch") == 2

    r = _cli(*base, "-v", "--out", str(tmp_path / "v"))
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("max stretch") == 2 and "relaxed:" in r.stdout and "CG iterations" in r.stdout

    # a resumed run appends to the same log
    r = _cli(*base, "--out", str(tmp_path / "a"), "--overwrite")
    assert r.returncode == 0, r.stderr
    log = (tmp_path / "a" / LOG_NAME).read_text().splitlines()
    assert sum(l.startswith("# ") for l in log) == 2 and sum("max stretch" in l for l in log) == 4


@pytest.mark.skipif(not hasattr(os, "openpty"),
                    reason="needs a pseudo-terminal (os.openpty is POSIX-only; the Linux CI has it, so this runs there)")
def test_cli_draws_a_bar_on_a_terminal(tmp_path):
    master, slave = os.openpty()
    env = dict(os.environ, TERM="xterm", COLUMNS="120")
    p = subprocess.Popen([sys.executable, "-m", "tacrack.demo", "cube", "--preset", "tiny",
                          "--hours", "5", "--no-render", "--out", str(tmp_path / "t")],
                         stdout=slave, stderr=subprocess.PIPE, env=env)
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    assert p.wait(timeout=600) == 0, p.stderr.read()
    shown = b"".join(chunks).decode("utf-8", "replace")
    assert "frame(s)" in shown and "broken" in shown and "5.00 / 5 h" in shown
    assert "max stretch" not in shown  # the bar, not the lines
    assert (tmp_path / "t" / LOG_NAME).read_text().count("max stretch") == 2
