"""Strict input (issue 9): every bad input is one line on stderr and exit status 2 (a
damaged folder given to ``render``: the bad files skipped with one line each, exit 1 when
nothing is readable), never a traceback, nothing written.

The bad values are generated from the config's own field rules (``tacrack.config.RULES``),
so a new field is fuzzed as soon as it has a rule. Validation only, in-process
(``tacrack.demo.main`` exits through ``parser.exit``); a subprocess only for SIGINT/SIGTERM
and the unwritable home directory.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import tacrack.demo as demo
from tacrack import config as C
from tacrack.config import ConfigError, SceneConfig
from tacrack.scenes import PRESETS, SCENES, get_scene, with_changes

# --- helpers -------------------------------------------------------------------------------


def _refused(capsys, argv, out: Path | None, words=(), code=2) -> str:
    """Run the command line in-process; assert exit ``code``, one stderr line naming
    ``words``, no traceback, and (when ``out`` is given) nothing written there."""
    with pytest.raises(SystemExit) as info:
        demo.main([str(a) for a in argv])
    err = capsys.readouterr().err
    lines = [l for l in err.splitlines() if l.strip()]
    assert info.value.code == code, err
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for w in words:
        assert w.lower() in lines[0].lower(), (w, lines[0])
    if out is not None:
        assert not out.exists(), f"{out} was written"
    return lines[0]


def _scene_file(tmp_path, content, name="scene.json") -> Path:
    path = tmp_path / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif isinstance(content, str):
        path.write_text(content)
    else:
        path.write_text(json.dumps(content))
    return path


# --- bad values generated from the field rules ---------------------------------------------

def _bad_values(rule: C.Rule):
    """(label, JSON value) pairs that the rule must refuse."""
    out = [("null", None)] if not rule.optional else []
    if rule.kind == "bool":
        return out + [("string no", "no"), ("string false", "false"), ("int 0", 0), ("int 1", 1)]
    if rule.kind == "choice":
        return out + [("unknown word", "nope"), ("number", 1), ("case", rule.choices[0].upper())]
    if rule.kind == "name":
        return out + [("parent", "../escape"), ("absolute", "/tmp/abs"), ("separator", "a/b"),
                      ("backslash", "a\\b"), ("empty", ""), ("dot", ".."), ("hidden", ".x"),
                      ("number", 5), ("newline", "a\nb"), ("trailing newline", "abc\n"),
                      ("nul", "a\x00b"), ("too long", "x" * 101), ("trailing space", "abc ")]
    if rule.kind in ("size", "cubic"):
        n = 3 if rule.kind == "size" else 4
        ok = [1.0] * n
        vals = out + [("scalar", 4), ("short", ok[:-1]), ("long", ok + [1.0]),
                      ("string item", ok[:-1] + ["1"]), ("nan item", ok[:-1] + [math.nan]),
                      ("inf item", ok[:-1] + [math.inf]), ("object", {"x": 1})]
        if rule.lo > -math.inf:
            vals.append(("below", ok[:-1] + [rule.lo - 1.0]))
        return vals
    # numbers
    vals = out + [("string", "1"), ("word", "abc"), ("true", True), ("list", [1]), ("nan", math.nan)]
    if rule.kind == "int":
        vals += [("float", 1.5), ("integral float", 2.0)]
    if not (rule.hi == math.inf and rule.hi_closed):
        vals.append(("inf", math.inf))
        if rule.kind == "float":
            vals.append(("inf string", "inf"))
    if not (rule.lo == -math.inf and rule.lo_closed):
        vals.append(("-inf", -math.inf))
    if rule.lo > -math.inf:
        vals.append(("at open low" if not rule.lo_closed else "below low",
                     rule.lo if not rule.lo_closed else rule.lo - 1))
        vals.append(("negative", -1e3 - abs(rule.lo) * 10))
    if rule.hi < math.inf:
        vals.append(("at open high" if not rule.hi_closed else "above high",
                     rule.hi if not rule.hi_closed else rule.hi * 10 + 1))
        vals.append(("huge", 1e300))
    return vals


FIELD_CASES = [(f"{part}.{name}" if part else name, label, value)
               for part, rules in C.RULES.items() for name, rule in rules.items()
               for label, value in _bad_values(rule)]
FIELD_CASES = [(key, label, value, bool(i % 2 and "." in key))  # nested parts: both forms
               for i, (key, label, value) in enumerate(FIELD_CASES)]


@pytest.mark.parametrize("key, label, value, nested", FIELD_CASES,
                         ids=[f"{k}-{l}{'-nested' if n else ''}" for k, l, _, n in FIELD_CASES])
def test_bad_field_value_in_a_scene_file_is_refused(tmp_path, capsys, key, label, value, nested):
    part, _, sub = key.rpartition(".")
    body = {"scene": "cube", "preset": "tiny"}
    body.update({part: {sub: value}} if nested else {key: value})
    path = _scene_file(tmp_path, json.dumps(body))  # json.dumps writes NaN / Infinity
    out = tmp_path / "out"
    _refused(capsys, [path, "--out", out, "--no-render"], out, words=[key])


def test_field_rules_cover_every_field():
    for part, cls in [("", SceneConfig)] + list(C.PARTS.items()):
        names = {f.name for f in dataclasses.fields(cls)} - set(C.PARTS if not part else ())
        assert names == set(C.RULES[part]), (part, names ^ set(C.RULES[part]))


def test_fuzz_is_large_enough():
    assert len(FIELD_CASES) >= 300


# --- malformed and wrongly shaped scene files ------------------------------------------------

FILE_CASES = [
    ("truncated json", '{"scene": "cube", ', ["malformed"]),
    ("empty file", "", ["malformed"]),
    ("not utf-8", b'{"scene": "cube", "name": "\xff\xfe"}', ["utf-8"]),
    ("latin-1 name", '{"scene": "cube", "name": "caf\xe9"}'.encode("latin-1"), ["utf-8"]),
    ("deep brackets", "[" * 100000 + "]" * 100000, ["nested too deeply"]),
    ("deep inside object", '{"scene": "cube", "x": ' + "[" * 100000 + "]" * 100000 + "}",
     ["nested too deeply"]),
    ("over the size limit", '{"scene": "cube", "name": "' + "a" * (2 << 20) + '"}', ["larger than"]),
    ("duplicate key", '{"scene": "cube", "seed": 1, "seed": 2}', ["seed", "twice"]),
    ("duplicate nested key", '{"scene": "cube", "solver": {"fracture": "batch", "fracture": "local"}}',
     ["fracture", "twice"]),
    ("nested and dotted", {"scene": "cube", "solver": {"fracture": "batch"}, "solver.fracture": "local"},
     ["solver.fracture", "twice"]),
    ("top-level array", [1, 2], ["json object"]),
    ("top-level string", '"cube"', ["json object"]),
    ("top-level null", "null", ["json object"]),
    ("no scene key", {"preset": "tiny"}, ["scene"]),
    ("nothing", {}, ["scene"]),
    ("unknown scene", {"scene": "teapot"}, ["unknown scene"]),
    ("close scene", {"scene": "cub"}, ["cube"]),
    ("scene not a string", {"scene": ["cube"]}, ["unknown scene"]),
    ("scene null", {"scene": None}, ["unknown scene"]),
    ("unknown preset", {"scene": "cube", "preset": "huge"}, ["unknown preset"]),
    ("preset a number", {"scene": "cube", "preset": 3}, ["unknown preset"]),
    ("unknown part", {"scene": "cube", "foo.bar": 1}, ["foo"]),
    ("close part", {"scene": "cube", "solve.fracture": "batch"}, ["solver.fracture"]),
    ("unknown field", {"scene": "cube", "colour": "red"}, ["colour"]),
    ("close field", {"scene": "cube", "sed": 3}, ["seed"]),
    ("leaf without part", {"scene": "cube", "fracture": "batch"}, ["solver.fracture"]),
    ("unknown nested field", {"scene": "cube", "solver": {"fractur": "batch"}}, ["solver.fracture"]),
    ("too deep a key", {"scene": "cube", "solver.fracture.x": 1}, ["solver.fracture.x"]),
    ("part not an object", {"scene": "cube", "solver": "static"}, ["solver"]),
    ("part a list", {"scene": "cube", "clay": [1, 2]}, ["clay"]),
    ("field of a scalar", {"scene": "cube", "hours.x": 1}, ["hours.x"]),
    ("full form lacking cell_size", {"name": "cube", "size": [1, 1, 1]}, ["cell_size"]),
    ("full form with unknown field", {"name": "x", "size": [1, 1, 1], "cell_size": 0.5, "zz": 1},
     ["zz"]),
    ("size not whole cells", {"scene": "cube", "cell_size": 0.3}, ["whole number"]),
    ("cell larger than body", {"scene": "cube", "cell_size": 5.0}, ["larger than the body"]),
    ("too many steps", {"scene": "cube", "hours": 1000, "solver.drying_step_h": 0.001},
     ["drying steps", "100000"]),
    ("too many frames", {"scene": "cube", "hours": 1000, "frame_every_h": 0.01}, ["frames"]),
    ("stiffness negative when dry", {"scene": "cube", "clay.stiffness_slope": -200.0}, ["stiffness"]),
    ("threshold below 1", {"scene": "cube", "clay.elongation_offset": 0.5}, ["elongation"]),
    ("C overflows", {"scene": "cube", "clay.elongation_width": 1e-6}, ["elongation_width"]),
    ("gravity a string", {"scene": "cube", "gravity": "no"}, ["gravity", "true or false"]),
    ("hold_sides a string", {"scene": "cube", "drying.hold_sides": "no"}, ["hold_sides"]),
    ("base_dries a string", {"scene": "cube", "support.base_dries": "false"}, ["base_dries"]),
    ("seed null", {"scene": "cube", "seed": None}, ["seed"]),
    ("contact zero", {"scene": "cube", "support.kind": "resting",
                      "support.contact_stiffness_factor": 0}, ["contact_stiffness_factor"]),
    ("contact negative", {"scene": "cube", "support.kind": "resting",
                          "support.contact_stiffness_factor": -10}, ["contact_stiffness_factor"]),
    ("speedup zero, dynamic", {"scene": "cube", "solver.method": "dynamic",
                               "solver.drying_speedup": 0}, ["drying_speedup"]),
    ("name absolute", {"scene": "cube", "name": "/tmp/elsewhere"}, ["name"]),
    ("name parent", {"scene": "cube", "name": "../../etc"}, ["name"]),
    ("name with separator", {"scene": "cube", "name": "a/b"}, ["name"]),
]


@pytest.mark.parametrize("label, content, words", FILE_CASES, ids=[c[0] for c in FILE_CASES])
def test_malformed_scene_file_is_one_line(tmp_path, capsys, label, content, words):
    path = _scene_file(tmp_path, content)
    out = tmp_path / "out"
    _refused(capsys, [path, "--out", out, "--no-render"], out, words=words)


def test_unreadable_scene_files(tmp_path, capsys):
    out = tmp_path / "out"
    _refused(capsys, [tmp_path / "missing.json", "--out", out], out, ["cannot read"])
    (tmp_path / "dir.json").mkdir()
    _refused(capsys, [tmp_path / "dir.json", "--out", out], out, ["cannot read"])


# --- the command line -----------------------------------------------------------------------

CLI_CASES = [
    (["teapot"], ["unknown scene"]),
    (["cub"], ["did you mean 'cube'"]),
    (["cube", "--preset", "huge"], ["invalid choice"]),
    (["cube", "--arch", "tpu"], ["invalid choice"]),
    (["cube", "--hours", "-1"], ["--hours", ">= 0"]),
    (["cube", "--hours", "nan"], ["--hours", "finite"]),
    (["cube", "--hours", "inf"], ["--hours", "finite"]),
    (["cube", "--hours", "1e9"], ["hours", "1000"]),
    (["cube", "--hours", "2000"], ["hours", "1000"]),
    (["cube", "--hours", "abc"], ["--hours", "not a number"]),
    (["cube", "--seed", "-1"], ["--seed"]),
    (["cube", "--seed", "1.5"], ["--seed", "integer"]),
    (["cube", "--seed", "abc"], ["--seed", "integer"]),
    (["cube", "--cells", "0"], ["--cells", "positive"]),
    (["cube", "--cells", "2.5"], ["--cells", "integer"]),
    (["cube", "--cells", "100"], ["springs", "limit", "--allow-large"]),
    (["cube", "--cells", "1000000"], ["springs"]),
    (["plate", "--cells", "8"], ["cube scene only"]),
    (["cube", "--spread", "1"], ["threshold_spread"]),
    (["cube", "--spread", "-0.1"], ["--spread"]),
    (["cube", "--drying-step", "abc"], ["not a number"]),
    (["cube", "--drying-step", "0"], ["--drying-step", "positive"]),
    (["cube", "--drying-step", "1e-9"], ["drying steps"]),
    (["cube", "--drying-step", "200"], ["drying_step_h"]),
    (["cube", "--tolerance", "2"], ["tolerance"]),
    (["cube", "--tolerance", "0"], ["--tolerance"]),
    (["cube", "--max-newton", "0"], ["--max-newton"]),
    (["cube", "--max-newton", "2.5"], ["--max-newton", "integer"]),
    (["cube", "--max-newton", "1e9"], ["--max-newton"]),
    (["cube", "--break-reduction", "1.5"], ["break_reduction", "(0, 1)"]),
    (["cube", "--break-reduction", "0"], ["--break-reduction"]),
    (["cube", "--dt-factor", "inf"], ["--dt-factor", "finite"]),
    (["cube", "--dt-factor", "-1"], ["--dt-factor"]),
    (["cube", "--speedup", "0"], ["--speedup"]),
    (["cube", "--speedup", "0.5"], ["drying_speedup"]),
    (["cube", "--speedup", "nan"], ["--speedup", "finite"]),
    (["cube", "--width", "0"], ["--width"]),
    (["cube", "--width", "100000"], ["--width", "at most"]),
    (["cube", "--height", "-5"], ["--height"]),
    (["cube", "--fps", "0"], ["--fps"]),
    (["cube", "--fps", "1000"], ["--fps"]),
    (["cube", "--orbit", "nan"], ["--orbit", "finite"]),
    (["cube", "--orbit", "inf"], ["--orbit", "finite"]),
    (["cube", "--orbit=-inf"], ["--orbit", "finite"]),
    (["cube", "--support", "floating"], ["invalid choice"]),
    (["cube", "--solver", "magic"], ["invalid choice"]),
    (["cube", "extra"], ["unexpected argument"]),
    (["cube", "--bogus"], ["unrecognized"]),
    (["cube", "--out", ""], ["--out"]),
    (["render"], ["needs the output folder"]),
    (["render", "/nonexistent/folder"], ["not a tacrack output folder"]),
    (["render", "out", "--orbit", "nan"], ["--orbit"]),
    ([], ["required"]),
]


@pytest.mark.parametrize("argv, words", CLI_CASES, ids=[" ".join(a) or "none" for a, _ in CLI_CASES])
def test_bad_command_line_is_one_line(tmp_path, capsys, argv, words):
    out = tmp_path / "out"
    extra = ["--out", str(out)] if argv and argv[0] != "render" and "--out" not in argv else []
    _refused(capsys, argv + extra, out if extra else None, words=words)


def test_help_shows_each_default_once():
    text = demo.build_parser().format_help()
    flat = " ".join(text.split())
    assert "(default: None)" not in flat and "(default: False)" not in flat
    assert "(default 0) (default" not in flat
    assert "--allow-large" in flat and "(default: 1280)" in flat and "(default: cpu)" in flat


# --- what is accepted -----------------------------------------------------------------------

def _saved_variants():
    yield from (get_scene(s, p) for s in SCENES for p in PRESETS)
    base = get_scene("plate", "tiny")
    yield with_changes(base, seed=7, gravity=False, hours=3.0, **{
        "support.kind": "resting", "support.contact_stiffness_factor": 5.0,
        "support.table_x_max": -math.inf, "solver.method": "dynamic", "solver.damping": 0.5,
        "solver.fracture": "batch", "drying.hold_sides": True, "clay.density": 2.0,
        "clay.shrink_coefficients": (0.0, 0.0, -0.01, 1.0), "spring_weighting": "shared",
        "name": "my run 2", "x_offset": -1.5})


@pytest.mark.parametrize("cfg", list(_saved_variants()), ids=lambda c: f"{c.name}-{c.cell_size:g}")
def test_saved_scene_loads_back_equal(tmp_path, cfg):
    text = cfg.to_json()
    json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
    path = _scene_file(tmp_path, text)
    back = demo.scene_from_file(str(path))
    assert back == cfg
    assert back.to_json() == text


def test_nested_and_dotted_forms_agree(tmp_path):
    nested = demo.scene_from_file(str(_scene_file(tmp_path, {
        "scene": "cube", "preset": "tiny", "solver": {"fracture": "batch", "damping": None},
        "support": {"table_x_max": "inf", "kind": "resting"}}, "a.json")))
    dotted = demo.scene_from_file(str(_scene_file(tmp_path, {
        "scene": "cube", "preset": "tiny", "solver.fracture": "batch", "solver.damping": None,
        "support.table_x_max": "inf", "support.kind": "resting"}, "b.json")))
    assert nested == dotted
    assert nested.solver.fracture == "batch" and nested.support.kind == "resting"
    assert nested.support.table_x_max == math.inf
    # the README's example and JSON's own Infinity still load
    readme = demo.scene_from_file(str(_scene_file(tmp_path, (
        '{"scene": "cube", "preset": "tiny", "hours": 15, "drying.stiffness_law": "total",'
        ' "solver.fracture": "sequential", "support.kind": "resting",'
        ' "support.table_x_max": Infinity}'), "c.json")))
    assert readme.hours == 15.0 and isinstance(readme.hours, float)


def test_default_scene_is_unchanged():
    args = demo.build_parser().parse_args(["cube"])
    assert demo.config_from_args(args) == get_scene("cube", "default")
    assert get_scene("cube", "tiny").validate() == get_scene("cube", "tiny")


def test_resource_guard(tmp_path, monkeypatch):
    fine = get_scene("cube", "fine")
    assert C.lattice_counts(fine)["springs"] == 1_609_920  # the 64^3 cube
    C.check_resources(fine, tmp_path)  # fine is allowed
    counts = C.lattice_counts(get_scene("cube", "tiny"))
    from tacrack.physics.lattice import build_box
    lat = build_box((4.0, 4.0, 4.0), 0.5, density=1.0)
    assert counts == {"nodes": lat.node_count, "springs": lat.spring_count, "tets": lat.tet_count}
    big = with_changes(fine, cell_size=4.0 / 100)
    with pytest.raises(ConfigError, match="--allow-large"):
        C.check_resources(big, tmp_path)
    monkeypatch.setattr(C, "available_memory", lambda: 1 << 30)
    with pytest.raises(ConfigError, match="memory"):
        C.check_resources(big, tmp_path, allow_large=True)
    monkeypatch.setattr(C.shutil, "disk_usage", lambda p: type("U", (), {"free": 1000})())
    with pytest.raises(ConfigError, match="free"):
        C.check_resources(get_scene("cube", "tiny"), tmp_path / "new" / "out")


def test_code_built_scenes_are_checked_too():
    with pytest.raises(ConfigError, match="seed"):
        dataclasses.replace(get_scene("cube", "tiny"), seed=True).validate()
    with pytest.raises(ConfigError, match="table_x_max"):
        C.apply_changes(get_scene("cube", "tiny"), {"support.table_x_max": math.nan})
    with pytest.raises(ConfigError, match="solver.cg_tolerance"):
        with_changes(get_scene("cube", "tiny"), **{"solver.cg_tolerance": 1.0})


# --- render on a damaged folder ---------------------------------------------------------------

def _damage(folder: Path, kind: str) -> Path | None:
    snaps = sorted((folder / "snapshots").glob("frame_*.npz"))
    victim = snaps[1]
    if kind == "truncated":
        victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
    elif kind == "empty":
        victim.write_bytes(b"")
    elif kind == "garbage":
        victim.write_bytes(os.urandom(3000))
    elif kind == "missing key":
        z = dict(np.load(victim))
        del z["spring_alive"]
        np.savez(victim, **z)
    elif kind == "nan positions":
        z = dict(np.load(victim))
        z["node_position"] = np.full_like(z["node_position"], np.nan)
        np.savez(victim, **z)
    elif kind == "another lattice":
        z = dict(np.load(victim))
        z["node_position"] = z["node_position"][:-3]
        np.savez(folder / "snapshots" / "frame_99999.npz", **z)
        return folder / "snapshots" / "frame_99999.npz"
    elif kind == "npy not npz":
        np.save(open(victim, "wb"), np.zeros(3))
    elif kind == "pickled":
        z = dict(np.load(victim))
        z["time_h"] = np.array([{"a": 1}], dtype=object)
        np.savez(victim, **z)
    elif kind == "a folder":
        victim = folder / "snapshots" / "frame_00001x.npz"
        victim.mkdir()
    elif kind == "extra keys":  # newer snapshots: read, not skipped
        z = dict(np.load(victim))
        z["rest_length"] = np.ones(5)
        z["future_thing"] = np.array("x")
        np.savez(victim, **z)
        return None
    elif kind == "stray files":  # not frames: ignored; the garbage metrics.csv costs the plot only
        (folder / "snapshots" / "notes.npz").write_bytes(b"junk")
        (folder / "stray.npz").write_bytes(b"junk")
        (folder / "metrics.csv").write_bytes(b"\xff\xfe garbage,\n1,2,3,4\n")
        return None
    return victim


RENDER_DAMAGE = ["truncated", "empty", "garbage", "missing key", "nan positions", "another lattice",
                 "npy not npz", "pickled", "a folder", "extra keys", "stray files"]


@pytest.fixture
def no_reinit(monkeypatch):
    monkeypatch.setattr(demo, "init_taichi", lambda arch: None)  # the session's ti.init stays


def _render(capsys, folder):
    code = demo.main(["render", str(folder), "--width", "32", "--height", "24", "--no-video"])
    return code, [l for l in capsys.readouterr().err.splitlines() if l.strip()]


@pytest.mark.parametrize("kind", RENDER_DAMAGE)
def test_render_skips_a_damaged_snapshot(tmp_path, capsys, no_reinit, kind):
    from fake_run import write_fake_run
    folder = write_fake_run(tmp_path / "run", n=2)
    total = len(list((folder / "snapshots").glob("frame_*.npz")))
    bad = _damage(folder, kind)
    code, err = _render(capsys, folder)
    assert code == 0, err
    if bad is None and kind == "stray files":
        assert len(err) == 1 and "no metrics plot" in err[0] and "not text" in err[0], err
    elif bad is None:
        assert err == []
    else:
        assert len(err) == 1 and "skipping" in err[0] and bad.name in err[0], err
    assert (folder / "panel.png").exists()
    assert not any("Traceback" in l for l in err)
    del total


def test_render_refuses_a_folder_with_nothing_readable(tmp_path, capsys, no_reinit):
    from fake_run import write_fake_run
    folder = write_fake_run(tmp_path / "run", n=2)
    snaps = sorted((folder / "snapshots").glob("frame_*.npz"))
    for s in snaps:
        s.write_bytes(b"")
    code, err = _render(capsys, folder)
    assert code == 1 and len(err) == len(snaps) + 1 and "no readable snapshot" in err[-1], err
    for s in snaps:
        s.unlink()
    code, err = _render(capsys, folder)
    assert code == 1 and len(err) == 1 and "no readable snapshot" in err[0], err


LATTICE_DAMAGE = ["truncated", "empty", "garbage", "missing key", "index out of range",
                  "wrong shape", "nan table"]


@pytest.mark.parametrize("kind", LATTICE_DAMAGE)
def test_render_refuses_a_bad_lattice(tmp_path, capsys, no_reinit, kind):
    from fake_run import write_fake_run
    folder = write_fake_run(tmp_path / "run", n=2)
    lat = folder / "lattice.npz"
    z = dict(np.load(lat))
    if kind == "truncated":
        lat.write_bytes(lat.read_bytes()[:200])
    elif kind == "empty":
        lat.write_bytes(b"")
    elif kind == "garbage":
        lat.write_bytes(b"PK\x03\x04" + os.urandom(500))
    else:
        if kind == "missing key":
            del z["tet_faces"]
        elif kind == "index out of range":
            z["spring_nodes"] = z["spring_nodes"] + 10**6
        elif kind == "wrong shape":
            z["node_rest_position"] = z["node_rest_position"][:, :2]
        elif kind == "nan table":
            z["table"] = np.full(5, np.nan)
        np.savez(lat, **z)
    code, err = _render(capsys, folder)
    assert code == 1 and len(err) == 1 and "cannot read the lattice" in err[0], err


def test_render_without_lattice_is_bad_input(tmp_path, capsys):
    from fake_run import write_fake_run
    folder = write_fake_run(tmp_path / "run", n=2)
    (folder / "lattice.npz").unlink()
    _refused(capsys, ["render", folder], None, ["not a tacrack output folder"])


# --- signals and an unwritable home (subprocesses) ----------------------------------------------

def _env(**extra):
    env = dict(os.environ)
    env.pop("TI_OFFLINE_CACHE_FILE_PATH", None)
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    env.update(extra)
    return env


@pytest.mark.parametrize("sig, code, word", [(signal.SIGINT, 130, "interrupted"),
                                             (signal.SIGTERM, 143, "stopped")])
def test_a_signal_stops_the_run_with_one_line(tmp_path, sig, code, word):
    out = tmp_path / "run"
    p = subprocess.Popen(
        # 200 h at 0.05 h steps (4000 steps of sequential breaking): the run cannot end
        # before the signal, sent as soon as its second frame exists
        [sys.executable, "-m", "tacrack.demo", "cube", "--preset", "tiny", "--hours", "200",
         "--fracture", "sequential", "--drying-step", "0.05", "--out", str(out), "--no-render"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(),
        # a shell's background job ignores SIGINT; the user's terminal does not
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    t0 = time.time()
    while not (out / "snapshots" / "frame_00001.npz").exists() and p.poll() is None:
        assert time.time() - t0 < 120
        time.sleep(0.02)
    p.send_signal(sig)
    _, err = p.communicate(timeout=120)
    lines = [l for l in err.splitlines() if l.strip() and not l.startswith("[Taichi]")]
    assert p.returncode == code, err
    assert len(lines) == 1 and word in lines[0] and " h; " in lines[0] and str(out) in lines[0], err
    assert "Traceback" not in err
    assert (out / "metrics.csv").read_text().count("\n") >= 2


def test_unwritable_home_runs_and_exits_cleanly(tmp_path):
    # HOME=/dev/null: ~/.cache/taichi cannot be made, even by root (Taichi 1.7 used to
    # segfault at exit, status 139)
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "tacrack.demo", "cube", "--preset", "tiny", "--hours",
                        "1", "--out", str(out), "--no-render", "--quiet"], capture_output=True,
                       text=True, env=_env(HOME="/dev/null"), timeout=300)
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    assert "not writable" in r.stderr and "Traceback" not in r.stderr
    assert (out / "metrics.csv").exists()
