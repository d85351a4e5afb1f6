"""The Python entry point (docs/api.md): scenes, runs, frames, pictures, meshes.

    from tacrack import api

    scene = api.scene("cube", "tiny")                   # a named scene and preset
    scene = api.change(scene, hours=10, **{"solver.fracture": "batch"})
    run = api.run(scene, "out/my_cube")                # Taichi is started for you
    run.metrics["broken_springs"]                      # a column of metrics.csv
    run.render(video=False)                            # stills and the panel
    run.export("vtu")                                  # meshes for ParaView

Everything here is a thin layer over the modules that do the work (``tacrack.scenes``,
``tacrack.simulation``, ``tacrack.animate``, ``tacrack.export``); a scene is the plain
frozen ``tacrack.config.SceneConfig``. Bad input raises ``tacrack.config.ConfigError``
with one line, as the command line prints it.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np

from tacrack.config import ConfigError, SceneConfig, apply_changes, check_resources
from tacrack.physics import geometry

__all__ = ["ConfigError", "Run", "change", "init", "load_scene", "open_run", "run", "save_scene",
           "scene", "scene_names"]

ARCHS = ("cpu", "cuda", "vulkan", "metal", "opengl", "gpu")


# --- Taichi ----------------------------------------------------------------------------------

def init(arch: str = "cpu") -> str:
    """Start Taichi for tacrack (64-bit floats, the ``arch`` backend, a writable kernel
    cache) unless it is already running; returns the backend in use. Calling it again is
    harmless: a running Taichi is kept (so a script may call ``ti.init`` itself first, with
    ``default_fp=ti.f64``). ConfigError when a running Taichi uses 32-bit floats, which the
    solver cannot."""
    import taichi as ti
    from taichi.lang import impl

    if arch not in ARCHS:
        raise ConfigError(f"unknown Taichi backend {arch!r}; choose one of: {', '.join(ARCHS)}")
    if impl.get_runtime().prog is None:
        from tacrack.demo import init_taichi
        init_taichi(arch)
    cfg = impl.current_cfg()
    if cfg.default_fp != ti.f64:
        raise ConfigError("Taichi is running with 32-bit floats; tacrack needs "
                          "ti.init(default_fp=ti.f64) (or leave ti.init to tacrack.api.init)")
    return str(cfg.arch).split(".")[-1]


# --- scenes ----------------------------------------------------------------------------------

def scene_names() -> list[str]:
    """The named scenes (``scene(name)``)."""
    from tacrack.scenes import SCENES
    return list(SCENES)


def scene(name: str = "cube", preset: str = "default", /, **changes) -> SceneConfig:
    """A named scene at a preset ('tiny': seconds; 'default'; 'fine': for a GPU), with
    ``changes`` as in ``change`` (``name=`` among them renames the scene: the default
    output folder of the command line)."""
    from tacrack.scenes import get_scene
    cfg = get_scene(name, preset)
    return change(cfg, **changes) if changes else cfg


def change(config: SceneConfig, changes: dict | None = None, /, **more) -> SceneConfig:
    """A copy of ``config`` with fields changed: top-level ones by name (``hours=10``),
    nested ones as ``"part.field"`` keys or as a part's dict
    (``solver={"fracture": "batch"}``, ``geometry={"kind": "cylinder"}``). Every value is
    typed and range-checked; an unknown field names the closest one (ConfigError)."""
    if not isinstance(config, SceneConfig):
        raise ConfigError(f"change needs a scene (SceneConfig), got {type(config).__name__}")
    all_changes = dict(changes or {})
    for k, v in more.items():
        if k in all_changes:
            raise ConfigError(f"{k} is given twice")
        all_changes[k] = v
    return apply_changes(config, all_changes) if all_changes else config


def load_scene(path) -> SceneConfig:
    """A scene from a scene file (.json: a named scene with changes, or a full saved scene),
    a run's folder or its lattice.npz / a snapshot (the scene that run saved). The file's
    folder is where its geometry file (``geometry.file``) is looked for first."""
    from tacrack.scenes import scene_from_dict
    p = Path(path)
    if p.is_dir():
        p = p / "lattice.npz"
        if not p.is_file():
            raise ConfigError(f"{path} is not a tacrack run folder (no lattice.npz)")
    if p.suffix == ".npz":
        try:
            with np.load(p, allow_pickle=False) as z:
                text = str(z["scene"])
        except (OSError, KeyError, ValueError) as exc:
            raise ConfigError(f"cannot read the scene saved in {p}: {exc}") from None
        data = json.loads(text)
        try:
            cfg = SceneConfig.from_dict(data)
        except ConfigError as exc:
            raise ConfigError(f"scene saved in {p}: {exc}") from None
        folder = p.parent.parent if p.parent.name == "snapshots" else p.parent
    else:
        from tacrack.demo import read_json_file
        data = read_json_file(str(p))
        try:
            cfg = scene_from_dict(data)
        except ConfigError as exc:
            raise ConfigError(f"scene file {p}: {exc}") from None
        folder = p.parent
    geometry.add_search_dir(folder)
    return cfg


def save_scene(config: SceneConfig, path) -> Path:
    """Write ``config`` as a scene file (JSON, ``SceneConfig.to_json``) that
    ``load_scene`` and the command line read back to the same scene; a geometry file is
    copied beside it."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if config.geometry.kind in geometry.FILE_KINDS:
        src = geometry.locate(config)
        dst = p.parent / config.geometry.file
        if not dst.exists() or not dst.samefile(src):
            shutil.copyfile(src, dst)
    p.write_text(json.dumps(json.loads(config.to_json()), indent=1, sort_keys=True) + "\n")
    return p


# --- runs ------------------------------------------------------------------------------------

class Run:
    """A run: its scene, frames and metrics, its folder's snapshots, pictures and meshes.

    ``frames`` is a list of dicts, one per recorded frame (the columns of metrics.csv:
    ``time_h``, ``broken_springs``, ``fragments``, ...); ``metrics`` the same as numpy
    columns. A run made without an output folder has frames and metrics only."""

    def __init__(self, config: SceneConfig, folder=None, frames=None, simulation=None):
        self.scene = config
        self.folder = Path(folder) if folder is not None else None
        self.simulation = simulation
        """the ``tacrack.simulation.Simulation`` (None for a run opened from a folder)"""
        self._frames = frames

    def __repr__(self):
        where = f" in {self.folder}" if self.folder is not None else ""
        return f"<tacrack run {self.scene.name!r}: {len(self.frames)} frame(s){where}>"

    @property
    def frames(self) -> list[dict]:
        if self._frames is not None:
            return self._frames
        path = self._need_folder("frames") / "metrics.csv"
        if not path.is_file():
            return []
        with open(path, newline="", encoding="utf-8") as fh:
            return [{k: _value(v) if k != "snapshot" else v for k, v in row.items()}
                    for row in csv.DictReader(fh)]

    @property
    def metrics(self) -> dict[str, np.ndarray]:
        """metrics.csv as columns: ``run.metrics["broken_springs"][-1]``."""
        rows = self.frames
        if not rows:
            return {}
        return {k: np.array([r[k] for r in rows]) for k in rows[0] if k != "snapshot"}

    def _need_folder(self, what: str) -> Path:
        if self.folder is None:
            raise ConfigError(f"this run kept no folder, so it has no {what}: run it with an "
                              "output folder (api.run(scene, 'out/name'))")
        return self.folder

    @property
    def snapshots(self) -> list[Path]:
        """The snapshot files, in frame order."""
        return sorted((self._need_folder("snapshots") / "snapshots").glob("frame_*.npz"))

    def snapshot(self, index: int = -1) -> dict[str, np.ndarray]:
        """A frame's snapshot (by position in ``snapshots``; -1: the last) as numpy arrays:
        ``node_position``, ``spring_alive``, ``tet_intact``, ``spring_dryness``, ``time_h``, ..."""
        snaps = self.snapshots
        if not snaps:
            raise ConfigError(f"{self.folder} has no snapshots")
        from tacrack.recorder import read_frame
        return read_frame(snaps[index])

    def render(self, *, width: int = 1280, height: int = 720, video: bool = True,
               fps: float = 24, duration_s: float = 10.0, orbit_deg: float = 0.0,
               arch: str = "cpu", **options) -> dict:
        """Render the folder (``tacrack.animate.render_run``): animation.mp4, stills and the
        panel; returns the written paths."""
        from tacrack.animate import render_run
        init(arch)
        return render_run(self._need_folder("pictures"), width=width, height=height, fps=fps,
                          duration_s=duration_s,
                          orbit_deg=orbit_deg, video=video, **options)

    def export(self, fmt: str = "ply", out=None, frames=None, **options) -> list[Path]:
        """Meshes per frame (``tacrack.export.export_run``): 'ply' / 'obj' surfaces for
        Blender, 'vtu' tets for ParaView (with frames.pvd); into ``out`` (default
        FOLDER/export/FMT). ``frames``: None (all), 'last', 'N-M' or a list."""
        from tacrack.export import export_run
        return export_run(self._need_folder("meshes"), out, fmt, frames, **options)


def run(config: SceneConfig, out=None, *, hours: float | None = None, arch: str = "cpu",
        progress: bool = False, on_frame=None, observers=(), log=None,
        allow_large: bool = False) -> Run:
    """Simulate ``config`` (``hours``: a shorter or longer run than its own) and return the
    Run. ``out``: the output folder (metrics.csv, snapshots, lattice.npz, and a copy of the
    geometry file), replaced if it holds an earlier run; None keeps the frames in memory only.
    Taichi is started for you on ``arch`` (``init``). ``progress``: print a line per frame
    with the time left; ``on_frame(frame)`` is called with each ``tacrack.recorder.Frame``;
    ``log(message)`` gets the run's notes. The size guard of the command line applies
    (``allow_large`` lifts its spring limit)."""
    from tacrack.progress import FrameLine
    from tacrack.simulation import Simulation

    if not isinstance(config, SceneConfig):
        raise ConfigError(f"run needs a scene (SceneConfig), got {type(config).__name__}")
    if hours is not None:
        config = change(config, hours=hours)
    config = config.validate()
    check_resources(config, out, allow_large=allow_large)
    init(arch)
    sim = Simulation(config, out_dir=out, log=log, observers=observers)
    line = FrameLine(sim) if progress else None

    def each(frame):
        if line is not None:
            print(line.line(frame), flush=True)
        if on_frame is not None:
            on_frame(frame)

    res = sim.run(on_frame=each)
    frames = [_frame_dict(f) for f in res.frames]
    return Run(sim.config, out, frames, sim)


def _value(text: str):
    """A metrics.csv cell as the recorder wrote it: an int, a float or a bool."""
    if text in ("True", "False"):
        return text == "True"
    try:
        return int(text)
    except ValueError:
        try:
            return float(text)
        except ValueError:
            return text


def _frame_dict(frame) -> dict:
    d = dataclasses.asdict(frame)
    if "snapshot" not in d and hasattr(frame, "snapshot"):
        d["snapshot"] = frame.snapshot
    return d


def open_run(folder) -> Run:
    """A run's folder, written earlier (by ``run`` or the command line)."""
    p = Path(folder)
    if not (p / "lattice.npz").is_file():
        raise ConfigError(f"{folder} is not a tacrack run folder (no lattice.npz)")
    return Run(load_scene(p), p)
