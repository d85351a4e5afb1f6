"""Command line: run a scene and render its animation.

    python -m tacrack.demo cube                  # default cube, 25 h, into out/cube
    python -m tacrack.demo plate --preset tiny   # seconds
    python -m tacrack.demo my_scene.json         # a scene file (see README)
    python -m tacrack.demo render out/cube       # re-render saved snapshots
    python -m tacrack.demo --resume out/cube     # continue a stopped run (or: resume out/cube)
    python -m tacrack.demo export out/cube --format vtu   # meshes for Blender / ParaView
    python -m tacrack.demo plot out/cube         # metrics over drying time -> OUT/plot.png

Errors in the input (unknown scene, bad value, malformed scene file, an output
folder that holds an earlier run without --overwrite) print one line and exit with
status 2; a run that fails later (a solver error, a full disk) prints one line, keeps
every frame it has written and exits with status 1; SIGINT / SIGTERM stop it with one
line and status 130 / 143. A stopped or failed run continues with --resume OUT
(tacrack.recorder: the files are never torn; the checkpoint is the last full snapshot).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import signal
import sys
import tempfile
import time
from pathlib import Path

from tacrack.cli import OneLineParser
from tacrack.config import ConfigError, SceneConfig, check_resources
from tacrack.scenes import PRESETS, SCENES, get_scene, scene_from_dict, with_changes

ARCHS = ("cpu", "cuda", "vulkan", "metal", "opengl", "gpu")


MAX_SCENE_FILE_BYTES = 1 << 20
"""a scene file is a few hundred bytes; anything over 1 MiB is refused unread"""
MAX_IMAGE_SIDE = 16384
"""largest frame width or height [px]"""




class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows a default only where there is one to show (not None, not a flag's False) and
    the help text does not already say it."""

    def _get_help_string(self, action):
        text = action.help or ""
        if (action.default is None or action.default is False or action.default is argparse.SUPPRESS
                or "(default" in text or not action.option_strings):
            return text
        return text + " (default: %(default)s)"


def _number(kind, *, low=0.0, low_open=True, high=math.inf):
    """argparse type: a finite number of ``kind`` in (low, high] (or [low, high])."""
    word = "an integer" if kind is int else "a number"

    def conv(text):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not {word}: {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"must be finite, got {text}")
        if v < low or (low_open and v == low):
            raise argparse.ArgumentTypeError(
                f"must be {'positive' if low == 0 and low_open else f'>= {low:g}'}, got {text}")
        if v > high:
            raise argparse.ArgumentTypeError(f"must be at most {high:g}, got {text}")
        return v
    return conv


def _positive(kind, high=math.inf):
    return _number(kind, high=high)


_nonneg_float = _number(float, low_open=False)
_any_float = _number(float, low=-math.inf, low_open=False)


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(
        prog="python -m tacrack.demo",
        description="Simulate drying clay cracking (Tanoue, Hirota, Kaneko) and render it. "
                    "Writes metrics.csv, snapshots/, lattice.npz and the animation into --out.",
        formatter_class=_HelpFormatter)
    p.add_argument("scene", nargs="?",
                   help=f"scene name ({', '.join(SCENES)}), a scene file (.json), 'resume FOLDER' "
                        "to continue a stopped run, or "
                                 "'render' to re-render an output folder ('export FOLDER --format ply|obj|vtu' "
                                 "writes meshes: see its --help; 'plot FOLDER' the metrics plot)")
    p.add_argument("folder", nargs="?", help="with 'render' / 'resume': the output folder")
    g = p.add_argument_group("scene")
    g.add_argument("--preset", default="default", choices=PRESETS,
                   help="resolution: tiny (seconds, tests), default (the demo), fine (for a GPU)")
    g.add_argument("--hours", type=_nonneg_float, help="drying hours (scene default: cube 25, plate 60)")
    g.add_argument("--seed", type=_number(int, low_open=False), default=None,
                   help="seed of the threshold spread (default: the scene's, 0)")
    g.add_argument("--cells", type=_positive(int), help="cube scene: cubes per side (overrides the preset)")
    g.add_argument("--thickness", type=_positive(float),
                   help="layer and dish scenes: layer thickness [cm] (a whole number of cells)")
    g.add_argument("--allow-large", action="store_true",
                   help="run scenes over the size limit (2 M springs; memory and disk are still checked)")
    g.add_argument("--support", choices=("glued", "resting"), help="how the table holds the clay")
    g.add_argument("--stiffness-law", choices=("incremental", "total"),
                   help="how a stiffness change acts (MODEL.md section 9)")
    g.add_argument("--spread", type=_nonneg_float, help="threshold spread (0 = none)")
    s = p.add_argument_group("solver")
    s.add_argument("--solver", choices=("static", "dynamic", "implicit"),
                   help="quasi-static relaxation, explicit dynamics or implicit (backward Euler) dynamics")
    s.add_argument("--fracture", choices=("sequential", "batch", "local"),
                   help="break one spring per relaxation, all past threshold, or the worst in each neighbourhood")
    s.add_argument("--drying-step", type=_positive(float), help="drying increment [h]")
    s.add_argument("--tolerance", type=_positive(float), help="relaxation tolerance (relative force residual)")
    s.add_argument("--max-newton", type=_positive(int), help="Newton iteration cap per relaxation")
    s.add_argument("--break-reduction", type=_positive(float), metavar="FRACTION",
                   help="static: relax a break round only until its residual falls to this "
                        "fraction of what the round left (each step still ends at the "
                        "tolerance; e.g. 0.05: 10-30 %% faster, crack statistics moved by up to "
                        "~14 %%: docs/benchmarks.md)")
    s.add_argument("--dt-factor", type=_positive(float),
                   help="dynamic/implicit: step as a multiple of 2/omega_max (explicit: below ~1.78 is stable)")
    s.add_argument("--speedup", type=_positive(float), help="dynamic: drying seconds per simulated second")
    s.add_argument("--arch", default="cpu", choices=ARCHS, help="Taichi backend")
    o = p.add_argument_group("output")
    o.add_argument("--out", help="output folder (default: out/<the scene's name>)")
    o.add_argument("--overwrite", action="store_true",
                   help="replace the earlier run in --out (its files stay until the new run's "
                        "first frame; files tacrack did not write are never touched)")
    o.add_argument("--resume", metavar="FOLDER",
                   help="continue the stopped or failed run in FOLDER from its last good snapshot "
                        "(its saved scene; output and render options only)")
    o.add_argument("--width", type=_positive(int, MAX_IMAGE_SIDE), default=1280, help="frame width [px]")
    o.add_argument("--height", type=_positive(int, MAX_IMAGE_SIDE), default=720, help="frame height [px]")
    o.add_argument("--fps", type=_positive(int, 240), default=24, help="animation frame rate")
    o.add_argument("--duration", type=_positive(float, 3600), default=10.0,
                   help="animation length [s]; its frames are evenly spaced in drying time")
    o.add_argument("--no-inset", action="store_true",
                   help="no plot of the broken springs in the animation's corner")
    o.add_argument("--orbit", type=_any_float, default=0.0, help="camera orbit over the animation [degrees]")
    o.add_argument("--no-video", action="store_true", help="write stills and the panel, no MP4")
    o.add_argument("--no-render", action="store_true", help="simulate only (metrics and snapshots)")
    o.add_argument("-q", "--quiet", action="store_true",
                   help="print only the summary (the frame lines still go to OUT/run.log)")
    o.add_argument("-v", "--verbose", action="store_true",
                   help="print the frame lines with solver detail (each relaxation and break round)")
    return p


def _refuse_duplicates(pairs):
    out = {}
    for k, v in pairs:
        if k in out:
            raise ConfigError(f"key {json.dumps(k)[:60]} appears twice in one object")
        out[k] = v
    return out


def read_json_file(path: str, *, what: str = "scene file"):
    """The JSON value in ``path``: UTF-8, at most MAX_SCENE_FILE_BYTES, no key twice in an
    object; anything else is a ConfigError of one line."""
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_SCENE_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    if len(raw) > MAX_SCENE_FILE_BYTES:
        raise ConfigError(f"{what} {path} is larger than {MAX_SCENE_FILE_BYTES // 1024} KiB; "
                          "a scene file is a small JSON object")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{what} {path} is not UTF-8 text (byte 0x{raw[exc.start]:02x} at "
                          f"offset {exc.start})") from None
    try:
        return json.loads(text, object_pairs_hook=_refuse_duplicates)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"malformed {what} {path}: {exc.msg} at line {exc.lineno} "
                          f"column {exc.colno}") from None
    except RecursionError:
        raise ConfigError(f"malformed {what} {path}: nested too deeply") from None
    except ConfigError as exc:
        raise ConfigError(f"malformed {what} {path}: {exc}") from None


def scene_from_file(path: str) -> SceneConfig:
    """A scene file is JSON: {"scene": "cube", "preset": "tiny", "cell_size": 0.25,
    "solver.fracture": "sequential", ...}: a named scene and preset, then changes to its
    fields (nested ones as 'part.field' or {"part": {"field": ...}}); or a full scene as a
    run saves it (the 'scene' entry of a snapshot, ``SceneConfig.to_json()``)."""
    data = read_json_file(path)
    from tacrack.physics.geometry import add_search_dir
    add_search_dir(os.path.dirname(os.path.abspath(path)))  # a body file beside the scene file
    try:
        return scene_from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"scene file {path}: {exc}") from None


def _is_scene_file(arg: str) -> bool:
    return (arg not in SCENES and (arg.lower().endswith(".json") or os.sep in arg or "/" in arg
                                   or os.path.isfile(arg)))


def config_from_args(args) -> SceneConfig:
    if _is_scene_file(args.scene):
        cfg = scene_from_file(args.scene)
    else:
        cfg = get_scene(args.scene, args.preset)
    ch = {}
    if args.hours is not None:
        ch["hours"] = args.hours
    if args.seed is not None:
        ch["seed"] = args.seed
    if args.cells is not None:
        if cfg.name != "cube":
            raise ConfigError("--cells applies to the cube scene only")
        ch["cell_size"] = cfg.size[0] / args.cells
    if args.thickness is not None:
        if cfg.name not in ("layer", "dish"):
            raise ConfigError("--thickness applies to the layer and dish scenes only")
        ch["size"] = (cfg.size[0], cfg.size[1], args.thickness)
    for flag, key in (("support", "support.kind"), ("stiffness_law", "drying.stiffness_law"),
                      ("spread", "drying.threshold_spread"), ("solver", "solver.method"),
                      ("fracture", "solver.fracture"), ("drying_step", "solver.drying_step_h"),
                      ("tolerance", "solver.tolerance"), ("max_newton", "solver.max_newton"),
                      ("break_reduction", "solver.break_reduction"),
                      ("dt_factor", "solver.dt_factor"), ("speedup", "solver.drying_speedup")):
        v = getattr(args, flag)
        if v is not None:
            ch[key] = v
    return with_changes(cfg, **ch) if ch else cfg.validate()


def _writable_dir(path: str) -> bool:
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".tacrack-probe-"):
            pass
        return True
    except OSError:
        return False


def taichi_cache_dir() -> str | None:
    """A writable folder for Taichi's offline kernel cache: Taichi's own
    (TI_OFFLINE_CACHE_FILE_PATH or ~/.cache/taichi/ticache) if it is writable, else one
    under the temporary folder, else None. (With an unwritable cache folder Taichi 1.7
    segfaults at exit, even with the cache off.)"""
    from taichi.lang import impl
    own = os.environ.get("TI_OFFLINE_CACHE_FILE_PATH") or impl.default_cfg().offline_cache_file_path
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    for path in (own, os.path.join(tempfile.gettempdir(), f"tacrack-taichi-cache-{uid}")):
        if path and _writable_dir(path):
            if path != own:
                print(f"tacrack: warning: the Taichi cache folder {own} is not writable; "
                      f"using {path}", file=sys.stderr)
            return path
    print(f"tacrack: warning: no writable folder for the Taichi cache ({own}); running "
          "without it", file=sys.stderr)
    return None


def init_taichi(arch: str):
    import taichi as ti

    from tacrack.solvers.taichi_compile import quicker_compiles
    quicker_compiles()
    target = {"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan, "metal": ti.metal,
              "opengl": ti.opengl, "gpu": ti.gpu}[arch]
    cache = taichi_cache_dir()
    extra = {"offline_cache_file_path": cache} if cache else {}
    ti.init(arch=target, default_fp=ti.f64, random_seed=0, log_level=ti.WARN,
            offline_cache=cache is not None, **extra)
    got = ti.lang.impl.current_cfg().arch
    if arch != "cpu" and got == ti.cpu:
        print(f"tacrack: warning: backend {arch} is not available here; running on the CPU",
              file=sys.stderr)


def _render(folder: Path, args) -> int:
    try:
        from tacrack.animate import RenderInputError, render_run
    except ImportError as exc:  # the renderer is optional at simulation time
        print(f"tacrack: error: rendering unavailable ({exc})", file=sys.stderr)
        return 1
    warn = lambda msg: print(f"tacrack: warning: {msg}", file=sys.stderr, flush=True)
    try:
        written = render_run(folder, width=args.width, height=args.height, fps=args.fps,
                             duration_s=args.duration, inset=not args.no_inset,
                             orbit_deg=args.orbit, video=not args.no_video, warn=warn)
    except RenderInputError as exc:
        print(f"tacrack: error: {exc}", file=sys.stderr)
        return 1
    for key, val in written.items():
        if val and key != "skipped":
            print(f"  {key}: {val}")
    from tacrack.plot import PlotInputError, plot_run
    try:
        print(f"  plot: {plot_run(folder)}")
    except (PlotInputError, OSError) as exc:  # the render is done; the plot only warns
        warn(f"no metrics plot ({exc})")
    return 0


class _Stopped(BaseException):
    """SIGTERM, raised where the run is (like KeyboardInterrupt for SIGINT)."""


def _on_sigterm(signum, frame):
    raise _Stopped()


def main(argv=None) -> int:
    """The command line. Returns the exit status: 0, 1 (the run or render failed), 130 / 143
    (stopped by SIGINT / SIGTERM); bad input exits with status 2 (SystemExit)."""
    where = {"stage": "start", "sim": None, "out": None}
    try:
        old = signal.signal(signal.SIGTERM, _on_sigterm)
    except (ValueError, OSError):  # not the main thread
        old = None
    try:
        return _main(argv, where)
    except (KeyboardInterrupt, _Stopped) as exc:
        code, how = (143, "stopped (SIGTERM)") if isinstance(exc, _Stopped) else (130, "interrupted")
        sim, out = where["sim"], where["out"]
        if sim is not None:
            try:
                sim.close()
            except Exception:
                pass
            state = (f"at {sim.t:.2f} h; {_kept(sim, out)}"
                     if where["stage"] == "run" else f"while rendering; the run's frames are in {out}")
        elif where["stage"] == "render":
            state = "while rendering"
        elif where.get("resuming"):
            state = f"while loading the run in {out}; its frames are as they were; {_resume_hint(out)}"
        else:
            state = "before the first frame" + (f" (output folder {out})" if out else "")
        print(f"tacrack: {how} {state}", file=sys.stderr, flush=True)
        return code
    finally:
        if old is not None:
            try:
                signal.signal(signal.SIGTERM, old)
            except (ValueError, OSError):
                pass


SCENE_FLAGS = ("hours", "seed", "cells", "thickness", "support", "stiffness_law", "spread", "solver",
               "fracture", "drying_step", "tolerance", "max_newton", "break_reduction",
               "dt_factor", "speedup")
"""options that change the scene (refused with --resume: it continues the saved scene)"""


def _resume_hint(out) -> str:
    return f"resume with: python -m tacrack.demo --resume {shlex.quote(str(out))}"


def _kept(sim, out) -> str:
    """'N frame(s) kept in OUT (the last at T h)' for a stop or failure message."""
    n = sim.frame_index if sim is not None else 0
    if n == 0:
        staged = getattr(getattr(sim, "recorder", None), "replacing", False)
        return ("no frame written; the earlier run in " if staged else "no frame written in ") + str(out) + \
            (" is as it was" if staged else "")
    last = sim.result.frames[-1].time_h if sim.result.frames else sim.t
    return f"{n} frame(s) kept in {out} (the last at {last:.2f} h); {_resume_hint(out)}"


def _check_out_folder(parser, out: Path, overwrite: bool):
    """A new run's folder: none, or one without tacrack's files, or --overwrite."""
    from tacrack.recorder import SNAPSHOT_RE, owned_files, staging_dir
    if out.exists() and not out.is_dir():
        parser.error(f"--out {out} is a file, not a folder")
    own = owned_files(out) + (owned_files(staging_dir(out)) if staging_dir(out).is_dir() else [])
    if own and not overwrite:
        snaps = sum(1 for p in own if SNAPSHOT_RE.match(p.name))
        parser.error(f"{out} holds an earlier run ({snaps} snapshot(s) and {len(own) - snaps} other "
                     f"file(s) of tacrack's); pass --overwrite to replace it (kept until the new "
                     f"run's first frame) or --resume {shlex.quote(str(out))} to continue it")


def _resume_folder(parser, args) -> Path:
    """The folder of 'resume FOLDER' / '--resume FOLDER', after the option checks."""
    if args.resume is not None and args.scene is not None:
        parser.error(f"--resume continues the scene saved in {args.resume}; drop {args.scene!r}")
    folder = args.resume if args.resume is not None else args.folder
    if not folder or not str(folder).strip():
        parser.error("resume needs the output folder of the run to continue")
    given = [f"--{f.replace('_', '-')}" for f in SCENE_FLAGS if getattr(args, f) is not None]
    given += ["--preset"] * (args.preset != "default") + ["--out"] * (args.out is not None) + \
        ["--overwrite"] * args.overwrite
    if given:
        parser.error(f"--resume continues the run in {folder} as it was saved; {given[0]} cannot "
                     "change it (output and render options only)")
    folder = Path(folder)
    if not folder.is_dir():
        parser.error(f"{folder} is not a folder (nothing to resume)")
    if not (folder / "metrics.csv").is_file() and not (folder / "lattice.npz").is_file():
        parser.error(f"{folder} is not a tacrack output folder (no metrics.csv, no lattice.npz)")
    return folder


def _main(argv, where) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["export"]:  # its own options (tacrack.export)
        from tacrack.export import main as export_main
        return export_main(argv[1:], prog="python -m tacrack.demo export")
    if argv[:1] == ["plot"]:  # its own options (tacrack.plot)
        from tacrack.plot import main as plot_main
        return plot_main(argv[1:], prog="python -m tacrack.demo plot")
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.scene == "render":
        if not args.folder:
            parser.error("render needs the output folder to re-render")
        folder = Path(args.folder)
        if not (folder / "lattice.npz").is_file():
            parser.error(f"{folder} is not a tacrack output folder (no lattice.npz)")
        init_taichi(args.arch)
        where["stage"] = "render"
        return _render(folder, args)
    resuming = args.scene == "resume" or args.resume is not None
    if resuming:
        out = _resume_folder(parser, args)
    else:
        if args.scene is None:
            parser.error(f"a scene is required: a name ({', '.join(SCENES)}), a scene file (.json), "
                         "'render FOLDER' or --resume FOLDER")
        if args.folder:
            parser.error(f"unexpected argument {args.folder!r}")
        if args.out is not None and not args.out.strip():
            parser.error("--out needs a folder name")
        try:
            cfg = config_from_args(args)
            out = Path(args.out or os.path.join("out", cfg.name))
            check_resources(cfg, out, allow_large=args.allow_large)
        except ConfigError as exc:
            parser.error(str(exc))
        _check_out_folder(parser, out, args.overwrite)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            parser.error(f"cannot create output folder {out}: {exc.strerror or exc}")
    where["out"], where["resuming"] = out, resuming

    init_taichi(args.arch)
    from tacrack.recorder import ResumeError, RunComplete
    from tacrack.simulation import Simulation
    from tacrack.solvers.dynamic import DivergenceError
    from tacrack.solvers.static import RelaxationError

    from tacrack.progress import RunReport
    # a bar on a terminal, frame lines otherwise; every frame line also to OUT/run.log
    report = RunReport(quiet=args.quiet, verbose=args.verbose)
    log = report.message
    try:
        if resuming:
            sim = Simulation.resume(out, log=log)
            cfg = sim.config
            label = f"resumed at {sim.t:g} h from {out}, frame {sim.frame_index - 1}"
        else:
            sim = Simulation(cfg, out_dir=out, log=log)
            label = args.preset if not _is_scene_file(args.scene) else args.scene
    except RunComplete as exc:
        print(f"tacrack: {exc} (render it with: python -m tacrack.demo render "
              f"{shlex.quote(str(out))})", flush=True)
        return 0
    except (ConfigError, ValueError) as exc:  # ResumeError is a ValueError
        parser.error(str(exc))
    except MemoryError:
        print(f"tacrack: error: out of memory building the scene ({cfg.name if not resuming else out})",
              file=sys.stderr)
        return 1
    except OSError as exc:
        what = "cannot continue the run in" if resuming else "cannot write the output folder"
        print(f"tacrack: error: {what} {out} ({exc.strerror or exc}"
              f"{': ' + str(exc.filename) if getattr(exc, 'filename', None) else ''}); "
              f"{'its frames are as they were' if resuming else 'no frame written'}",
              file=sys.stderr)
        return 1
    where["sim"] = sim
    lat = sim.lattice
    report.start(sim, out)
    report.note(f"{cfg.name} ({label}): "
                f"{lat.node_count} nodes, {lat.spring_count} springs, {lat.tet_count} tets, "
                f"h = {cfg.cell_size:g} cm, {cfg.hours:g} h of drying, solver {cfg.solver.method}/"
                f"{cfg.solver.fracture}")

    t0 = time.perf_counter()
    where["stage"] = "run"
    try:
        with report:  # the bar, if any, ends before any message below
            res = sim.run(on_frame=report.frame)
    except (RelaxationError, DivergenceError) as exc:
        n = sim.frame_index
        print(f"tacrack: error: {' '.join(str(exc).split())}; the {n} frame(s) written so far are "
              f"in {out}", file=sys.stderr)
        return 1
    except OSError as exc:
        failed = sim.recorder.failed_frame  # frames are written a step or so behind the run
        hour = failed.time_h if failed is not None else sim.t
        print(f"tacrack: error: cannot write the output at {hour:.2f} h ({exc.strerror or exc}); "
              f"{_kept(sim, out)}", file=sys.stderr)
        return 1
    where["stage"] = "rendered run"
    last = res.frames[-1]
    report.note(f"done in {time.perf_counter() - t0:.1f} s: {last.broken_springs} broken springs, "
                f"{last.fragments} fragment(s), first break at "
                f"{res.first_break_h:.2f} h" if res.breaks else
                f"done in {time.perf_counter() - t0:.1f} s: no spring broke")
    report.close()
    print(f"metrics: {out / 'metrics.csv'}\nsnapshots: {out / 'snapshots'}")
    if args.no_render:
        return 0
    return _render(out, args)


if __name__ == "__main__":
    sys.exit(main())
