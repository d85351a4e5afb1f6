"""Simulation output folder -> frames, MP4, stills and a panel of the paper's stages.

Reads the folder layout the simulation writes (docs/rendering.md):
``OUT/lattice.npz``, ``OUT/snapshots/frame_*.npz``, ``OUT/metrics.csv``.
Taichi must already be initialised (``ti.init``) by the caller.
"""
from __future__ import annotations

import csv
import json
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import render
from render import Camera, Ground
from tacrack.film import BodyAt, Timeline, even_times
from tacrack.recorder import expand_snapshot, read_frame
from tacrack.surface import (LATTICE_KEYS, TABLE_COLOR, lattice_arrays_from_npz, merge_meshes,
                             parse_scene, surface_mesh, table_mesh)

CUBE_STAGE_HOURS = (13.0, 17.0, 25.0)
"""the paper's photographs of the cube (MODEL.md section 7)"""
VIEW_DEFAULT = (-55.0, 28.0)
"""(azimuth from +x towards +y, elevation) [degrees] of the automatic camera"""
VIEW_PLATE = (-75.0, 14.0)
"""the plate's view: nearly side-on, low, so its sag and the table edge show"""
TABLE_MARGIN = 1.5
"""an infinite table is drawn out to this many body sizes around the body (our choice)"""


class RenderInputError(ValueError):
    """An output folder that cannot be rendered: no readable lattice or no readable snapshot."""


SNAPSHOT_KEYS = ("time_h", "node_position", "spring_alive", "spring_dryness")
"""what a snapshot must hold to be rendered; other keys are optional and extra keys are ignored"""


@dataclass(frozen=True)
class Snapshot:
    path: Path
    time_h: float
    broken_springs: int
    fragments: int
    burst: bool


def _warn_stderr(message: str) -> None:
    print(f"tacrack: warning: {message}", file=sys.stderr, flush=True)


def _why(path: Path, exc: BaseException) -> str:
    """One line on why ``path`` could not be read."""
    try:
        if path.is_dir():
            return "a folder, not a file"
        if path.stat().st_size == 0:
            return "empty file"
        if not zipfile.is_zipfile(path):
            return "not an npz archive (truncated or garbage)"
    except OSError as err:
        return f"unreadable ({err.strerror or err})"
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 120 else text[:117] + "..."


def _load_npz(path: Path, keys=None) -> dict:
    """Arrays of an npz file, each read in full (so a torn member fails here, not later)."""
    with np.load(path, allow_pickle=False) as z:
        if not hasattr(z, "files"):
            raise ValueError("a single .npy array, not an npz archive")
        names = z.files if keys is None else [k for k in keys if k in z.files]
        return {k: np.asarray(z[k]) for k in names}


def _int_index(name: str, a, cols: int | None, bound: int) -> None:
    if a.dtype.kind not in "iu" or (cols is not None and (a.ndim != 2 or a.shape[1] != cols)):
        raise ValueError(f"{name} has shape {a.shape} and type {a.dtype}")
    if a.size and (a.min() < 0 or a.max() >= bound):
        raise ValueError(f"{name} holds indices outside [0, {bound})")


def read_lattice(path):
    """``OUT/lattice.npz`` as ``tacrack.surface.lattice_arrays_from_npz`` reads it, after
    checking that it is whole and consistent; RenderInputError (one line) otherwise."""
    path = Path(path)
    try:
        data = _load_npz(path)
        missing = [k for k in LATTICE_KEYS + ("node_rest_position",) if k not in data]
        if missing:
            raise ValueError(f"lacks {', '.join(missing)}")
        x = data["node_rest_position"]
        if x.ndim != 2 or x.shape[1] != 3 or x.shape[0] == 0 or x.dtype.kind not in "fiu" \
                or not np.isfinite(x).all():
            raise ValueError(f"node_rest_position is not finite (N, 3) positions ({x.shape})")
        n, s = x.shape[0], len(data["spring_nodes"])
        _int_index("spring_nodes", data["spring_nodes"], 2, n)
        _int_index("tet_nodes", data["tet_nodes"], 4, n)
        _int_index("tet_springs", data["tet_springs"], 6, s)
        _int_index("face_nodes", data["face_nodes"], 3, n)
        _int_index("face_springs", data["face_springs"], 3, s)
        f = len(data["face_nodes"])
        _int_index("tet_faces", data["tet_faces"], 4, f)
        if len(data["tet_springs"]) != len(data["tet_nodes"]) or len(data["tet_faces"]) != len(data["tet_nodes"]) \
                or len(data["face_springs"]) != f or data["face_tet_count"].shape != (f,):
            raise ValueError("tet and face arrays disagree in length")
        if "table" in data:
            t = data["table"]
            if t.shape != (5,) or t.dtype.kind not in "fiu" or np.isnan(t).any():
                raise ValueError(f"table is not 5 numbers ({t.shape})")
        lattice = lattice_arrays_from_npz(data)
    except Exception as exc:  # noqa: BLE001 - any damage is reported as one line
        raise RenderInputError(f"cannot read the lattice {path}: {_why(path, exc)}") from None
    return lattice


def read_snapshot(path, lattice=None) -> dict:
    """The arrays of one snapshot, checked: the keys in SNAPSHOT_KEYS present, a finite hour,
    finite positions, one alive flag and one dryness per spring (of ``lattice`` when given).
    Raises ValueError (or an I/O error) on anything else."""
    path = Path(path)
    z = expand_snapshot(_load_npz(path))
    missing = [k for k in SNAPSHOT_KEYS if k not in z]
    if missing:
        raise ValueError(f"lacks {', '.join(missing)}")
    t = z["time_h"]
    if t.size != 1 or t.dtype.kind not in "fiu" or not np.isfinite(t).all():
        raise ValueError(f"time_h is not a finite hour ({t!r:.40})")
    x, alive, dry = z["node_position"], z["spring_alive"], z["spring_dryness"]
    if x.ndim != 2 or x.shape[1] != 3 or x.dtype.kind not in "fiu" or not np.isfinite(x).all():
        raise ValueError(f"node_position is not finite (N, 3) positions ({x.shape})")
    if alive.ndim != 1 or alive.dtype.kind not in "biu" or dry.shape != alive.shape \
            or dry.dtype.kind not in "fiu":
        raise ValueError(f"spring_alive {alive.shape} and spring_dryness {dry.shape} do not match")
    if lattice is not None:
        n, s = len(lattice.node_position), len(lattice.spring_nodes)
        if x.shape[0] != n or alive.shape[0] != s:
            raise ValueError(f"{x.shape[0]} nodes and {alive.shape[0]} springs; the lattice has "
                             f"{n} and {s} (from another run?)")
    for key in ("broken_springs", "fragments", "burst"):
        if key in z and (z[key].size != 1 or z[key].dtype.kind not in "biuf"):
            raise ValueError(f"{key} is not a number")
    if "tet_intact" in z and lattice is not None and z["tet_intact"].shape != (len(lattice.tet_nodes),):
        raise ValueError(f"tet_intact has shape {z['tet_intact'].shape}; the lattice has "
                         f"{len(lattice.tet_nodes)} tets")
    return z


def list_snapshots(out_dir, *, lattice=None, warn=None) -> list[Snapshot]:
    """Snapshots of a run in time order (ties: file order, so a burst frame written
    after the regular one at the same hour comes after it).

    Each is read in full and checked (``read_snapshot``, against ``lattice`` when given);
    one that cannot be read (truncated, empty, garbage, a key missing, another lattice's)
    is skipped with one line to ``warn`` (default: stderr)."""
    warn = _warn_stderr if warn is None else warn
    snap_dir = Path(out_dir) / "snapshots"
    found = []
    for path in sorted(snap_dir.glob("frame_*.npz")):
        try:
            z = read_snapshot(path, lattice)
            found.append(Snapshot(
                path=path, time_h=float(z["time_h"].ravel()[0]),
                broken_springs=int(z["broken_springs"].ravel()[0]) if "broken_springs" in z else 0,
                fragments=int(z["fragments"].ravel()[0]) if "fragments" in z else 1,
                burst=bool(z["burst"].ravel()[0]) if "burst" in z else False))
        except Exception as exc:  # noqa: BLE001 - a damaged file is skipped, whatever the damage
            warn(f"skipping {path}: {_why(path, exc)}")
    order = sorted(range(len(found)), key=lambda i: (found[i].time_h, i))
    return [found[i] for i in order]


def read_metrics(out_dir) -> list[dict]:
    """Rows of OUT/metrics.csv as dicts of floats (``snapshot`` stays a string); [] if absent."""
    path = Path(out_dir) / "metrics.csv"
    if not path.exists():
        return []
    rows = []
    try:
        with open(path, newline="", encoding="utf-8", errors="replace") as f:
            for row in csv.DictReader(f):
                out = {}
                for k, v in row.items():
                    if not isinstance(k, str):
                        continue  # a row longer than the header
                    if k == "snapshot":
                        out[k] = (v or "").strip() if isinstance(v, str) else ""
                    else:
                        try:
                            out[k] = float(v)
                        except (TypeError, ValueError):
                            out[k] = float("nan")
                rows.append(out)
    except (OSError, csv.Error):
        return rows  # a damaged metrics file: what was read (it only picks the plate's stages)
    return rows


def hour_label(time_h: float) -> str:
    return f"{time_h:.1f} h"


FLOOR_COLOR = np.array([0.50, 0.50, 0.52])
"""the floor below a table with an edge"""


def floor_z(lattice) -> float | None:
    """Height of the floor a broken-off piece falls to, where one shows: below a table
    whose edge the body overhangs (``support.table_x_max`` finite); None otherwise."""
    sup = (lattice.scene or {}).get("support", {}) if isinstance(lattice.scene, dict) else {}
    try:
        edge = float(sup.get("table_x_max", "inf"))
        height = float(sup.get("table_height", 3.0))
    except (TypeError, ValueError):
        return None
    if not (np.isfinite(edge) and np.isfinite(height) and height > 0):
        return None
    z = float(np.asarray(lattice.table, dtype=float)[4])
    return (z if np.isfinite(z) else 0.0) - height


def body_bounds(lattice) -> tuple[np.ndarray, np.ndarray]:
    """Box to frame: rest bounds; for a body overhanging a table edge (the plate)
    extended down to the floor (where a piece that breaks off comes to rest) and out
    by the overhang beyond the edge (where it lands)."""
    x = lattice.node_position
    lo, hi = x.min(axis=0).copy(), x.max(axis=0).copy()
    table = np.asarray(lattice.table, dtype=float)
    fz = floor_z(lattice)
    if np.isfinite(table[1]) and hi[0] > table[1]:
        if fz is None:
            lo[2] -= 0.5 * (hi[0] - table[1])
        else:
            lo[2] = min(lo[2], fz)
            hi[0] += 0.5 * (hi[0] - table[1])
    return lo, hi


def table_extent(lattice) -> tuple[float, float, float, float, float]:
    """(x_min, x_max, y_min, y_max, z) of the table with infinities cut to
    TABLE_MARGIN body sizes around the body."""
    x = lattice.node_position
    lo, hi = x.min(axis=0), x.max(axis=0)
    size = float(max((hi - lo)[:2].max(), 1e-9))
    t = np.asarray(lattice.table, dtype=float)
    pad = TABLE_MARGIN * size
    cut = [max(t[0], lo[0] - pad), min(t[1], hi[0] + pad),
           max(t[2], lo[1] - pad), min(t[3], hi[1] + pad)]
    z = float(t[4]) if np.isfinite(t[4]) else float(lo[2])
    return cut[0], cut[1], cut[2], cut[3], z


class RunRenderer:
    """Renders the snapshots of one output folder with a fixed framing."""

    def __init__(self, out_dir, *, width: int = 1280, height: int = 720, camera: Camera | None = None,
                 ssaa: int = 2, azimuth_deg: float | None = None, elevation_deg: float | None = None):
        self.out_dir = Path(out_dir)
        self.lattice = read_lattice(self.out_dir / "lattice.npz")
        self.scene = self.lattice.scene
        self.width, self.height, self.ssaa = int(width), int(height), int(ssaa)
        # a plate is seen more from the side, so its sag shows; a cube from above a corner
        plate = str(self.scene.get("name", "")).lower() == "plate"
        default_view = VIEW_PLATE if plate else VIEW_DEFAULT
        self.azimuth_deg = default_view[0] if azimuth_deg is None else azimuth_deg
        self.elevation_deg = default_view[1] if elevation_deg is None else elevation_deg
        self.camera = camera
        self.bounds = body_bounds(self.lattice)
        x0, x1, y0, y1, z = table_extent(self.lattice)
        self.ground = Ground(z, x0, x1, y0, y1, tuple(TABLE_COLOR))
        fz = floor_z(self.lattice)
        self.scenery = [table_mesh(x0, x1, y0, y1, z, top=False,
                                   thickness=None if fz is None else z - fz)]
        if fz is not None:  # the floor: out to TABLE_MARGIN body sizes past the edge
            lo, hi = self.lattice.node_position.min(axis=0), self.lattice.node_position.max(axis=0)
            size = float(max((hi - lo)[:2].max(), 1e-9))
            floor = table_mesh(x0, x1 + TABLE_MARGIN * size, y0, y1, fz,
                               thickness=0.02 * size)
            floor.face_color[:] = FLOOR_COLOR
            self.scenery.append(floor)

    def camera_for(self, orbit_deg: float = 0.0, width: int | None = None,
                   height: int | None = None) -> Camera:
        w, h = width or self.width, height or self.height
        if self.camera is not None:
            if orbit_deg == 0.0:
                return self.camera.with_size(w, h)
            return _orbit(self.camera, orbit_deg).with_size(w, h)
        return Camera.framing(*self.bounds, width=w, height=h,
                              azimuth_deg=self.azimuth_deg + orbit_deg,
                              elevation_deg=self.elevation_deg)

    def render(self, snapshot_path, *, orbit_deg: float = 0.0, label: str | None = None,
               width: int | None = None, height: int | None = None) -> np.ndarray:
        """(H, W, 3) uint8 image of one snapshot, labelled with its hour (or ``label``)."""
        z = read_frame(snapshot_path)
        # the simulation's own intact set (older snapshots: all 6 springs alive)
        body = BodyAt(float(z["time_h"]), np.asarray(z["node_position"], dtype=np.float64),
                      np.asarray(z["spring_alive"], dtype=bool),
                      np.asarray(z["spring_dryness"], dtype=np.float64),
                      np.asarray(z["tet_intact"], dtype=bool) if "tet_intact" in z else None)
        return self.render_body(body, orbit_deg=orbit_deg, label=label, width=width, height=height)

    def render_body(self, body: BodyAt, *, orbit_deg: float = 0.0, label: str | None = None,
                    width: int | None = None, height: int | None = None) -> np.ndarray:
        """(H, W, 3) uint8 image of the body at one hour (``tacrack.film.BodyAt``)."""
        surf = surface_mesh(self.lattice, body.node_position, body.spring_alive,
                            body.spring_dryness, tet_intact=body.tet_intact)
        mesh = merge_meshes(surf, *self.scenery)
        cam = self.camera_for(orbit_deg, width, height)
        rgb, _ = render.render_mesh(mesh.vertices, mesh.triangles, mesh.face_color, cam,
                                    ssaa=self.ssaa, ground=self.ground)
        return render.draw_label(rgb, hour_label(body.time_h) if label is None else label)


def _orbit(camera: Camera, deg: float) -> Camera:
    """The camera turned by ``deg`` about the vertical axis through its target."""
    a = np.radians(deg)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    t = np.asarray(camera.target, float)
    eye = t + rot @ (np.asarray(camera.eye, float) - t)
    return Camera(tuple(eye), camera.target, camera.up, camera.fov_deg, camera.width,
                  camera.height, camera.near)


def _at_or_before(snaps: list[Snapshot], hour: float) -> Snapshot:
    before = [s for s in snaps if s.time_h <= hour + 1e-9]
    return before[-1] if before else snaps[0]


def select_stages(out_dir, snaps: list[Snapshot], scene: dict) -> list[tuple[str, Snapshot]]:
    """The panel's (name, snapshot) stages.

    cube: nearest snapshot at or before 13, 17 and 25 h (the paper's photos).
    plate: "sagging" = largest tip_sag_cm before the first break (metrics.csv;
    without it, the last unbroken snapshot); "cracking" = first snapshot whose
    broken-spring count reaches 10 % of the count at the broken stage (at least
    1), so the cracks are visible but the plate is still whole; "broken" = first
    snapshot with fragments >= 2, else the last one. Other scenes: first, middle,
    last.
    """
    if not snaps:
        return []
    name = str(scene.get("name", "")).lower()
    if name == "cube":
        return [(hour_label(h), _at_or_before(snaps, h)) for h in CUBE_STAGE_HOURS]
    if name == "plate":
        unbroken = [s for s in snaps if s.broken_springs == 0] or snaps[:1]
        sag = {r["snapshot"]: r.get("tip_sag_cm", float("nan")) for r in read_metrics(out_dir)
               if r.get("snapshot")}
        scored = [(sag.get(s.path.name, float("nan")), i) for i, s in enumerate(unbroken)]
        scored = [(v, i) for v, i in scored if np.isfinite(v)]
        sagging = unbroken[max(scored)[1]] if scored else unbroken[-1]
        broken = next((s for s in snaps if s.fragments >= 2), snaps[-1])
        threshold = max(1, int(np.ceil(0.1 * broken.broken_springs)))
        cracking = next((s for s in snaps if s.broken_springs >= threshold
                         and s.time_h <= broken.time_h and s.fragments < 2), broken)
        return [("sagging", sagging), ("cracking", cracking), ("broken", broken)]
    return [("start", snaps[0]), ("middle", snaps[len(snaps) // 2]), ("end", snaps[-1])]


FPS_DEFAULT = 24
DURATION_DEFAULT_S = 10.0
FALL_SLOW = 2.0
"""a fall is played this many times slower than real time (it lasts about a second)"""


def film_bodies(timeline: Timeline, count: int, fps: float):
    """The film's bodies: ``count`` hours evenly spaced over the run, and, where a piece
    fell, the fall played at FALL_SLOW x slow motion with the drying clock stopped.
    Yields (body, label)."""
    prev = -np.inf
    for t in even_times(timeline.start_h, timeline.end_h, count):
        for fall in timeline.falls_between(prev, t):
            for body in timeline.fall_frames(fall, fps, slow=FALL_SLOW):
                yield body, f"{hour_label(fall.time_h)}  falling ({FALL_SLOW:g}x slow)"
        prev = t
        yield timeline.at(t), hour_label(t)


def render_run(out_dir, *, width: int = 1280, height: int = 720, fps: float = FPS_DEFAULT,
               duration_s: float = DURATION_DEFAULT_S, inset: bool = True,
               orbit_deg: float = 0.0, video: bool = True, stills: bool = True,
               panel: bool = True, camera: Camera | None = None, ssaa: int = 2,
               frames_png: bool = False, warn=None) -> dict:
    """Render a simulation output folder. Returns the written paths:

    ``video`` (OUT/animation.mp4 or None), ``frames`` (PNG frames in OUT/frames/, written
    when ``frames_png`` or when MP4 is impossible), ``stills`` (OUT/still_*.png at the
    panel's stages), ``panel`` (OUT/panel.png or None), ``video_error`` (None, or why
    there is no MP4 and how to get one), ``frame_count`` (frames of the film),
    ``skipped`` (snapshots that could not be read).

    The film has ``duration_s`` x ``fps`` frames evenly spaced in drying time from the
    first snapshot to the last (``tacrack.film``: positions interpolated between
    snapshots, each crack appearing at the hour it broke), plus, where a piece broke off,
    its fall in slow motion; each frame is labelled with its drying hour and, with
    ``inset``, carries a small plot of the broken springs with a marker at its hour
    (``tacrack.plot.InsetPlot``). The camera is framed from the body's rest bounds (or
    ``camera``) and turns by ``orbit_deg`` about the vertical over the whole film.

    A damaged folder: snapshots that cannot be read are skipped with one line each to
    ``warn`` (default: stderr) and the rest are rendered; RenderInputError (one line) when
    the lattice cannot be read or no snapshot can.
    """
    out_dir = Path(out_dir)
    if not np.isfinite(orbit_deg):
        raise RenderInputError(f"the orbit must be a finite angle, got {orbit_deg}")
    rr = RunRenderer(out_dir, width=width, height=height, camera=camera, ssaa=ssaa)
    skipped = []

    def note(message):
        skipped.append(message)
        (_warn_stderr if warn is None else warn)(message)
    snaps = list_snapshots(out_dir, lattice=rr.lattice, warn=note)
    if not snaps:
        raise RenderInputError(f"no readable snapshot in {out_dir / 'snapshots'}")
    scene = rr.scene or _snapshot_scene(snaps[0].path)
    if not (np.isfinite(fps) and fps > 0 and np.isfinite(duration_s) and duration_s > 0):
        raise RenderInputError(f"fps and duration must be positive, got {fps} and {duration_s}")
    result = {"video": None, "frames": [], "stills": [], "panel": None, "video_error": None,
              "frame_count": 0, "skipped": len(skipped)}
    timeline = Timeline([s.path for s in snaps], [s.time_h for s in snaps],
                        rr.lattice.tet_springs, len(rr.lattice.spring_nodes))
    corner = None
    if inset and video:
        from tacrack.plot import InsetPlot, PlotInputError
        try:
            corner = InsetPlot.from_run(out_dir, size=(_even(max(width // 4, 64)),
                                                       _even(max(height // 4, 36))))
        except PlotInputError:
            corner = None  # no readable metrics: the film without its inset

    writer = None
    if video:
        try:
            writer = render.io.Mp4Writer(out_dir / "animation.mp4", fps=fps)
        except render.FFmpegUnavailable as exc:
            result["video_error"] = (f"{exc}. PNG frames were written to {out_dir / 'frames'} "
                                     "instead; after installing, rerun the render to get MP4.")
    write_frames = frames_png or (video and writer is None)
    if write_frames:
        (out_dir / "frames").mkdir(exist_ok=True)
    finished = False
    try:
        n = max(int(round(duration_s * fps)), 2)
        for k, (body, label) in enumerate(film_bodies(timeline, n, fps)):
            orbit = orbit_deg * min(k / (n - 1), 1.0)
            rgb = rr.render_body(body, orbit_deg=orbit, label=label)
            if corner is not None:
                rgb = corner.composite(rgb, body.time_h)
            result["frame_count"] += 1
            if writer is not None:
                writer.append(rgb)
            if write_frames:
                result["frames"].append(render.write_png(out_dir / "frames" / f"frame_{k:05d}.png", rgb))
        finished = True
    finally:
        if writer is not None:
            writer.close(keep=finished)  # a stopped render leaves no torn animation.mp4
            if finished:
                result["video"] = str(writer.path)

    stages = select_stages(out_dir, snaps, scene) if (stills or panel) else []
    if stills:
        done = set()
        for name, snap in stages:
            # a stage named by its target hour (the cube's 13, 17, 25 h) shows the snapshot at
            # or before it: the still is named by the hour it shows (10 h frames: one still
            # for 13 h and 17 h alike, 'still_10p0h.png')
            shown = hour_label(snap.time_h) if name.endswith(" h") else name
            tag = shown.replace(" ", "").replace(".", "p")
            if tag in done:
                continue
            done.add(tag)
            rgb = rr.render(snap.path)
            result["stills"].append(render.write_png(out_dir / f"still_{tag}.png", rgb))
    if panel and stages:
        tiles = []
        tw, th = _even(width // 2), _even(height // 2)
        for name, snap in stages:
            # cube stages are named by their target hour: show the snapshot's own hour
            label = hour_label(snap.time_h) if name.endswith(" h") else f"{name}, {hour_label(snap.time_h)}"
            tiles.append(rr.render(snap.path, label=label, width=tw, height=th))
        gap = np.full((th, max(2, tw // 80), 3), 255, np.uint8)
        row = [tiles[0]]
        for t in tiles[1:]:
            row += [gap, t]
        result["panel"] = render.write_png(out_dir / "panel.png", np.concatenate(row, axis=1))
    return result


def _even(n: int) -> int:
    return max(2, n - n % 2)


def _snapshot_scene(path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as z:
            return parse_scene(z["scene"]) if "scene" in z.files else {}
    except Exception:  # noqa: BLE001 - the scene only picks the view and the panel's stages
        return {}


def main(argv=None) -> dict:
    """``python -m tacrack.animate OUT [--width ...]``: render an output folder."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m tacrack.animate", description=render_run.__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out_dir")
    p.add_argument("--width", type=int, default=1280)
    p.add_argument("--height", type=int, default=720)
    p.add_argument("--fps", type=float, default=FPS_DEFAULT)
    p.add_argument("--duration", type=float, default=DURATION_DEFAULT_S, dest="duration_s",
                   help="film length [s] (frames = duration x fps, evenly spaced in drying time)")
    p.add_argument("--no-inset", dest="inset", action="store_false",
                   help="no plot of the broken springs in the film's corner")
    p.add_argument("--orbit", type=float, default=0.0, dest="orbit_deg",
                   help="degrees the camera turns about the vertical over the animation")
    p.add_argument("--ssaa", type=int, default=2, help="samples per pixel per axis")
    p.add_argument("--no-video", dest="video", action="store_false")
    p.add_argument("--no-stills", dest="stills", action="store_false")
    p.add_argument("--no-panel", dest="panel", action="store_false")
    p.add_argument("--frames", dest="frames_png", action="store_true",
                   help="also write every frame as PNG into OUT/frames/")
    args = p.parse_args(argv)
    import taichi as ti
    ti.init(arch=ti.cpu, offline_cache=True, log_level=ti.WARN)
    kw = vars(args)
    result = render_run(kw.pop("out_dir"), **kw)
    if result["video_error"]:
        print(result["video_error"])
    print(json.dumps({k: v for k, v in result.items() if k != "frames"}, indent=1))
    return result


if __name__ == "__main__":
    main()
