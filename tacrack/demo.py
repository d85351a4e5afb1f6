"""Command line: run a scene and render its animation.

    python -m tacrack.demo cube                  # default cube, 25 h, into out/cube
    python -m tacrack.demo plate --preset tiny   # seconds
    python -m tacrack.demo my_scene.json         # a scene file (see README)
    python -m tacrack.demo render out/cube       # re-render saved snapshots

Errors in the input (unknown scene, bad value, malformed scene file) print one
line and exit with status 2; a run that fails later (a solver error) keeps what
it has written and exits with status 1.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

from tacrack.config import ConfigError, SceneConfig
from tacrack.scenes import PRESETS, SCENES, get_scene, with_changes

ARCHS = ("cpu", "cuda", "vulkan", "metal", "opengl", "gpu")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def _positive(kind):
    def conv(text):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not math.isfinite(v) or v <= 0:
            raise argparse.ArgumentTypeError(f"must be positive, got {text}")
        return v
    return conv


def _nonneg_float(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="python -m tacrack.demo",
        description="Simulate drying clay cracking (Tanoue, Hirota, Kaneko) and render it. "
                    "Writes metrics.csv, snapshots/, lattice.npz and the animation into --out.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("scene", help=f"scene name ({', '.join(SCENES)}), a scene file (.json), or "
                                 "'render' to re-render an output folder")
    p.add_argument("folder", nargs="?", help="with 'render': the output folder to re-render")
    g = p.add_argument_group("scene")
    g.add_argument("--preset", default="default", choices=PRESETS,
                   help="resolution: tiny (seconds, tests), default (the demo), fine (for a GPU)")
    g.add_argument("--hours", type=_nonneg_float, help="drying hours (scene default: cube 25, plate 60)")
    g.add_argument("--seed", type=int, default=None, help="seed of the threshold spread (default 0)")
    g.add_argument("--cells", type=_positive(int), help="cube scene: cubes per side (overrides the preset)")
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
    s.add_argument("--dt-factor", type=_positive(float),
                   help="dynamic/implicit: step as a multiple of 2/omega_max (explicit: below ~1.78 is stable)")
    s.add_argument("--speedup", type=_positive(float), help="dynamic: drying seconds per simulated second")
    s.add_argument("--arch", default="cpu", choices=ARCHS, help="Taichi backend")
    o = p.add_argument_group("output")
    o.add_argument("--out", help="output folder (default out/<scene>)")
    o.add_argument("--width", type=_positive(int), default=1280, help="frame width [px]")
    o.add_argument("--height", type=_positive(int), default=720, help="frame height [px]")
    o.add_argument("--fps", type=_positive(int), default=12, help="animation frame rate")
    o.add_argument("--orbit", type=float, default=0.0, help="camera orbit over the animation [degrees]")
    o.add_argument("--no-video", action="store_true", help="write stills and the panel, no MP4")
    o.add_argument("--no-render", action="store_true", help="simulate only (metrics and snapshots)")
    o.add_argument("--quiet", action="store_true", help="print only the summary")
    return p


def scene_from_file(path: str) -> SceneConfig:
    """A scene file is JSON: {"scene": "cube", "preset": "tiny", "cell_size": 0.25,
    "solver.fracture": "sequential", ...}: a named scene and preset, then changes to its
    fields (nested ones as 'part.field')."""
    try:
        with open(path) as fh:
            data = json.load(fh)
    except OSError as exc:
        raise ConfigError(f"cannot read scene file {path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"malformed scene file {path}: {exc.msg} at line {exc.lineno}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"malformed scene file {path}: expected a JSON object")
    base = data.pop("scene", None)
    preset = data.pop("preset", "default")
    if base is None:
        raise ConfigError(f"scene file {path} needs a 'scene' key ({', '.join(SCENES)})")
    cfg = get_scene(base, preset)
    if "size" in data:
        data["size"] = tuple(data["size"])
    try:
        return with_changes(cfg, **data)
    except TypeError as exc:
        raise ConfigError(f"scene file {path}: {exc}") from None


def config_from_args(args) -> SceneConfig:
    if args.scene.endswith(".json") or os.path.sep in args.scene:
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
    for flag, key in (("support", "support.kind"), ("stiffness_law", "drying.stiffness_law"),
                      ("spread", "drying.threshold_spread"), ("solver", "solver.method"),
                      ("fracture", "solver.fracture"), ("drying_step", "solver.drying_step_h"),
                      ("tolerance", "solver.tolerance"), ("max_newton", "solver.max_newton"),
                      ("dt_factor", "solver.dt_factor"), ("speedup", "solver.drying_speedup")):
        v = getattr(args, flag)
        if v is not None:
            ch[key] = v
    return with_changes(cfg, **ch) if ch else cfg.validate()


def init_taichi(arch: str):
    import taichi as ti
    target = {"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan, "metal": ti.metal,
              "opengl": ti.opengl, "gpu": ti.gpu}[arch]
    ti.init(arch=target, default_fp=ti.f64, random_seed=0, log_level=ti.WARN, offline_cache=True)
    got = ti.lang.impl.current_cfg().arch
    if arch != "cpu" and got == ti.cpu:
        print(f"tacrack: warning: backend {arch} is not available here; running on the CPU",
              file=sys.stderr)


def _render(folder: Path, args) -> int:
    try:
        from tacrack.animate import render_run
    except ImportError as exc:  # the renderer is optional at simulation time
        print(f"tacrack: error: rendering unavailable ({exc})", file=sys.stderr)
        return 1
    written = render_run(folder, width=args.width, height=args.height, fps=args.fps,
                         orbit_deg=args.orbit, video=not args.no_video)
    for key, val in written.items():
        if val:
            print(f"  {key}: {val}")
    return 0


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.scene == "render":
        if not args.folder:
            parser.error("render needs the output folder to re-render")
        folder = Path(args.folder)
        if not (folder / "lattice.npz").exists():
            parser.error(f"{folder} is not a tacrack output folder (no lattice.npz)")
        init_taichi(args.arch)
        return _render(folder, args)
    if args.folder:
        parser.error(f"unexpected argument {args.folder!r}")
    try:
        cfg = config_from_args(args)
    except ConfigError as exc:
        parser.error(str(exc))
    out = Path(args.out or os.path.join("out", cfg.name))
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        parser.error(f"cannot create output folder {out}: {exc.strerror}")

    init_taichi(args.arch)
    from tacrack.simulation import Simulation
    from tacrack.solvers.dynamic import DivergenceError
    from tacrack.solvers.static import RelaxationError

    log = (lambda m: None) if args.quiet else (lambda m: print(m, flush=True))
    try:
        sim = Simulation(cfg, out_dir=out, log=log)
    except (ConfigError, ValueError) as exc:
        parser.error(str(exc))
    lat = sim.lattice
    print(f"{cfg.name} ({args.preset if not args.scene.endswith('.json') else args.scene}): "
          f"{lat.node_count} nodes, {lat.spring_count} springs, {lat.tet_count} tets, "
          f"h = {cfg.cell_size:g} cm, {cfg.hours:g} h of drying, solver {cfg.solver.method}/"
          f"{cfg.solver.fracture}", flush=True)

    def on_frame(f):
        if not args.quiet:
            print(f"{f.time_h:7.2f} h  broken {f.broken_springs:6d}  fragments {f.fragments}  "
                  f"max stretch/threshold {f.max_stretch_ratio:.3f}  tip sag {f.tip_sag_cm:.3f} cm  "
                  f"wall {f.wall_s:7.1f} s", flush=True)

    t0 = time.perf_counter()
    try:
        res = sim.run(on_frame=on_frame)
    except (RelaxationError, DivergenceError) as exc:
        print(f"tacrack: error: {exc}", file=sys.stderr)
        print(f"tacrack: the frames written so far are in {out}", file=sys.stderr)
        return 1
    last = res.frames[-1]
    print(f"done in {time.perf_counter() - t0:.1f} s: {last.broken_springs} broken springs, "
          f"{last.fragments} fragment(s), first break at "
          f"{res.first_break_h:.2f} h" if res.breaks else
          f"done in {time.perf_counter() - t0:.1f} s: no spring broke")
    print(f"metrics: {out / 'metrics.csv'}\nsnapshots: {out / 'snapshots'}")
    if args.no_render:
        return 0
    return _render(out, args)


if __name__ == "__main__":
    sys.exit(main())
