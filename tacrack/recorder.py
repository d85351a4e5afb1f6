"""The recorder: what a run writes (metrics, snapshots, the lattice), frame by frame, and
how a run folder is replaced, recovered and continued.

``OUT/metrics.csv`` has one row per frame; its columns are the fields of ``Frame``.
``OUT/snapshots/frame_NNNNN.npz`` holds a snapshot. The newest ``FULL_FRAMES`` stand on
their own: the whole state (positions, alive/surface/held/frozen masks, intact tets,
rest lengths, stiffnesses, thresholds, shrink ratios, exposure clocks), the constants a
force balance needs (spring nodes, node masses, anchors, gravity and table), the scene
and the run's break and fall logs. Older ones are rewritten compact
(``compact_snapshot``: float32 positions, bit-packed masks, float16 dryness and
stretch): what the film and the exports need, about a fifth of the bytes. Readers go
through ``read_frame`` / ``expand_snapshot``, which read both kinds alike.
``OUT/lattice.npz`` holds the topology.

Never torn: every file is written under a temporary name in its own folder
(``.tacrack-tmp-<name>``), flushed to disk and renamed over its final name
(``os.replace``); metrics.csv is rewritten whole, the same way, after each frame's
snapshot. A full disk or a kill at any moment leaves the files as they were before
the write, plus at most one temporary file that the next run removes.

Replacing a folder that holds an earlier run (``Recorder`` on such a folder): the new
run writes into a staging folder inside it (``OUT/.tacrack-partial``) until its first frame
(lattice, frame 0, metrics.csv) is complete; only then are the earlier run's files
removed and the new ones renamed in (``commit_staging``). A run stopped before its
first frame leaves the earlier run as it was. Only files of tacrack's own names are
ever removed (``owned_files``); anything else in the folder is left alone.

In the background: ``Recorder.write`` hands a frame's files to one writer thread and
returns; the thread writes them in order (snapshot, metrics.csv, the compact rewrite of
an older frame) while the run computes the next steps. The next ``write`` and ``close``
wait for it first, so at most one frame is in flight, and a write that failed raises
there (``frame_index`` then counts the frames written, ``failed_frame`` is the one that
was not). A kill loses at most the frame in flight: its files are the ones above.

Continuing (``find_checkpoint``, ``Recorder.continuing``): the last snapshot whose
metrics row is there and which reads back whole is the checkpoint; metrics.csv is cut
back to the rows up to it, later snapshots and the render / export outputs (made from
frames now gone) are removed, and frame numbering goes on from it.
"""
from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import re
import threading
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class Frame:
    """One recorded frame (a row of metrics.csv)."""

    time_h: float
    broken_springs: int
    surface_springs: int
    fragments: int
    max_stretch_ratio: float
    elastic_energy: float
    relax_iterations: int
    cg_iterations: int
    wall_s: float
    tip_sag_cm: float
    breaks_this_step: int
    break_cap_hit: bool
    released_springs: int = 0
    mean_moisture: float = float("nan")
    """volume-weighted mean moisture w (drying.model = 'diffusion'; nan otherwise)"""
    moisture_s: float = 0.0
    """wall seconds spent in moisture steps since the previous frame"""
    deepest_crack_cm: float = 0.0
    """rest depth below the drying surface of the deepest broken spring's deeper end
    (``Model.node_depth``; 0 before the first break)"""
    snapshot: str = ""

    def row(self):
        return [getattr(self, f) for f in metric_fields()]


def metric_fields() -> list[str]:
    """metrics.csv's columns: the fields of ``Frame``, in order."""
    return [f.name for f in dataclasses.fields(Frame)]


WALL_COLUMNS = ("wall_s", "moisture_s")
"""metrics.csv columns that time the machine, not the run (they differ between runs)"""


def _csv_line(values) -> str:
    buf = io.StringIO()
    csv.writer(buf).writerow(values)
    return buf.getvalue()


def frame_from_row(row: dict) -> Frame:
    """A metrics.csv row (strings by column) back as a ``Frame``."""
    conv = {"float": float, "int": int, "bool": lambda s: s == "True", "str": str}
    return Frame(**{f.name: conv[str(f.type)](row[f.name]) for f in dataclasses.fields(Frame)})


def mechanics_constants(model) -> dict:
    """The scalars a force balance needs beside the arrays (saved in every snapshot)."""
    return dict(gravity=model.gravity, table_z=model.table_z, table_x_max=model.table_x_max,
                contact_k=model.contact_k, force_scale_floor=model.force_scale_floor)


# --- files that never tear ---------------------------------------------------------------

METRICS_REWRITE_BYTES = 1 << 20
"""metrics.csv is rewritten whole (through a temporary file) up to this size, about 4000
rows; past it, rows are appended (so a run of many frames does not write gigabytes)"""

TMP_PREFIX = ".tacrack-tmp-"
"""temporary names: a file being written (removed by the next run in the folder)"""


def atomic_write(path: Path, write) -> Path:
    """Write ``path`` through ``write(fh)`` on a temporary file beside it, flushed to disk,
    then renamed over ``path``: a failure (a full disk, a kill) leaves ``path`` as it was
    and, for a kill only, the temporary file."""
    path = Path(path)
    tmp = path.with_name(TMP_PREFIX + path.name)
    try:
        with open(tmp, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    return path


def run_file(folder, name: str, error=ValueError, missing: str = "") -> Path:
    """FOLDER/NAME of an output folder; ``error`` (one line) when the folder is not one or
    the file is not in it (``missing``: that message)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise error(f"{folder} is not a folder")
    path = folder / name
    if not path.is_file():
        raise error(missing or f"{folder} has no {name}")
    return path


NPZ_LEVEL = 1
"""zlib level of the .npz files: level 1 writes a full frame in a third of the time of
numpy's ``savez_compressed`` (level 6; 0.11 against 0.29 s for a 32-cube frame), about 10 %
larger; ``np.load`` reads either"""


STORE_ABOVE = 0.85
"""in a full frame (``_save_npz(..., store_noisy=True)``), a member whose first
``STORE_SAMPLE`` bytes deflate to more than this share of their size is stored, not
deflated: the noisy float arrays (the thresholds and positions, 0.90 and 0.91 at level 1)
take half of a full frame's compression time for a tenth of its savings. Full frames are
rewritten compact (deflated throughout) once ``FULL_FRAMES`` newer ones exist, so only the
newest few are the larger for it"""
STORE_SAMPLE = 1 << 16


def _deflates(value: np.ndarray) -> bool:
    """Whether deflating ``value``'s bytes is worth it (``STORE_ABOVE``), judged on a sample."""
    raw = value.reshape(-1).view(np.uint8) if value.flags.c_contiguous else None
    if raw is None or raw.size <= STORE_SAMPLE:
        return True
    sample = raw[:STORE_SAMPLE].tobytes()
    return len(zlib.compress(sample, NPZ_LEVEL)) <= STORE_ABOVE * len(sample)


def _write_npz(fh, arrays: dict, store_noisy: bool = False):
    """``np.savez_compressed(fh, **arrays)`` at zlib level ``NPZ_LEVEL``; ``store_noisy``:
    members that barely deflate stored (``STORE_ABOVE``). ``np.load`` reads both kinds."""
    with zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_DEFLATED,
                         compresslevel=NPZ_LEVEL) as zf:
        for name, value in arrays.items():
            value = np.asanyarray(value)
            member = name + ".npy"
            if store_noisy and value.dtype != object and not _deflates(value):
                member = zipfile.ZipInfo(member)
                member.compress_type = zipfile.ZIP_STORED
            with zf.open(member, "w", force_zip64=True) as out:
                np.lib.format.write_array(out, value, allow_pickle=False)


def _save_npz(path: Path, arrays: dict, store_noisy: bool = False) -> Path:
    return atomic_write(path, lambda fh: _write_npz(fh, arrays, store_noisy))


# --- film frames and checkpoints ------------------------------------------------------------

FULL_FRAMES = 3
"""the newest frames that keep the whole state (what a run is continued from); older
frames are rewritten compact, with what the film and the exports need only"""
PACKED = ("spring_alive", "spring_broken", "spring_surface", "spring_released", "tet_intact")
"""boolean arrays a compact frame stores as bits (np.packbits) under NAME_bits"""


def stretch_over_threshold(spring_nodes, x, l0, ratio_a, threshold, breakable, alive,
                           gauge: dict | None = None) -> np.ndarray:
    """(S,) a spring's stretch over its threshold, the breaking criterion (> 1 breaks):
    length / (L0 A) / threshold, times breakable; dead springs 0 (as the solver has it).
    With ``gauge`` (``gauge_ends``: the chains of threshold_scaling = 'gauge'), the length
    and L0 are the spring's gauge's, as the solver compares them (``kernels.spring_geometry``)."""
    ends = np.asarray(spring_nodes)
    if gauge is None:
        length = np.linalg.norm(x[ends[:, 0]] - x[ends[:, 1]], axis=1)
    else:
        from tacrack.physics.fracture import gauge_points
        pa, pb = gauge_points(x, *(gauge[k] for k in ("a", "b", "a2", "b2", "wa", "wb")))
        length, l0 = np.linalg.norm(pb - pa, axis=1), gauge["rest"]
    with np.errstate(divide="ignore", invalid="ignore"):
        r = length / (np.asarray(l0, np.float64) * np.asarray(ratio_a, np.float64)) \
            / np.asarray(threshold, np.float64)
    if breakable is not None:
        r = r * np.asarray(breakable, dtype=bool)
    return np.where(np.asarray(alive, bool) & np.isfinite(r), r, 0.0)


def criterion_threshold(snap) -> np.ndarray:
    """(S,) the threshold a snapshot's springs are compared with: ``spring_threshold``, or
    for a threshold_scaling = 'cohesive' run (``spring_tooth`` and the teeth's strains
    ``tooth_strain`` in the snapshot) the tooth's, 1 + (C - 1) tooth_strain[tooth], as the
    solver has it (``kernels.spring_geometry``)."""
    thr = np.asarray(snap["spring_threshold"], np.float64)
    if "spring_tooth" in snap and "tooth_strain" in snap:
        rho = np.asarray(snap["tooth_strain"], np.float64)
        tooth = np.clip(np.asarray(snap["spring_tooth"], np.int64), 0, len(rho) - 1)
        thr = 1.0 + (thr - 1.0) * rho[tooth]
    return thr


def gauge_ends(snap) -> dict | None:
    """The gauge chains a full snapshot of a threshold_scaling = 'gauge' run holds (its
    state: ``spring_gauge_*``), for ``stretch_over_threshold``; None without them. Whole
    chains (drying.gauge_fit = 'nearest') have no part springs: a2 = a, b2 = b, w = 0."""
    if "spring_gauge_a" not in snap:
        return None
    a = np.asarray(snap["spring_gauge_a"], np.int64)
    b = np.asarray(snap["spring_gauge_b"], np.int64)
    part = "spring_gauge_wa" in snap
    return dict(a=a, b=b, rest=np.asarray(snap["spring_gauge_rest"], np.float64),
                a2=np.asarray(snap["spring_gauge_a2"], np.int64) if part else a,
                b2=np.asarray(snap["spring_gauge_b2"], np.int64) if part else b,
                wa=np.asarray(snap["spring_gauge_wa"], np.float64) if part else np.zeros(len(a)),
                wb=np.asarray(snap["spring_gauge_wb"], np.float64) if part else np.zeros(len(a)))


def is_compact(snap) -> bool:
    return "compact" in snap


def compact_snapshot(snap: dict) -> dict:
    """The film's part of a full snapshot: positions as float32 (0.1 um on a 10 cm body),
    the boolean masks as bits, dryness and stretch/threshold as float16 (3 significant
    digits: colours and exports), the counts, the hour and the scene. About a fifth of a
    full snapshot; a run cannot be continued from it."""
    if is_compact(snap):
        return dict(snap)
    x = np.asarray(snap["node_position"], np.float64)
    out = dict(compact=np.bool_(True), time_h=snap["time_h"], node_position=x.astype(np.float32),
               spring_dryness=np.asarray(snap["spring_dryness"]).astype(np.float16),
               spring_count=np.int64(len(snap["spring_alive"])),
               tet_count=np.int64(len(snap["tet_intact"])))
    if "spring_ratio" in snap:  # the solver's own (drying.gauge_band: a band's mean)
        out["spring_ratio"] = np.asarray(snap["spring_ratio"]).astype(np.float16)
    elif all(k in snap for k in ("spring_rest_length", "spring_ratio_a", "spring_threshold")):
        out["spring_ratio"] = stretch_over_threshold(
            snap["spring_nodes"], x, snap["spring_rest_length"], snap["spring_ratio_a"],
            criterion_threshold(snap), snap.get("spring_breakable"), snap["spring_alive"],
            gauge_ends(snap)).astype(np.float16)
    for k in PACKED:
        if k in snap:
            out[k + "_bits"] = np.packbits(np.asarray(snap[k], bool))
    for k in ("node_moisture",):
        if k in snap:
            out[k] = np.asarray(snap[k]).astype(np.float32)
    for k in ("broken_springs", "released_springs", "fragments", "burst", "scene"):
        if k in snap:
            out[k] = snap[k]
    return out


def expand_snapshot(snap: dict) -> dict:
    """A snapshot's arrays as a reader uses them: a compact frame's bits unpacked to
    booleans and its narrow floats widened to float64; a full snapshot as it is."""
    if not is_compact(snap):
        return snap
    out = {k: v for k, v in snap.items() if not k.endswith("_bits")}
    counts = {"spring": int(snap["spring_count"]), "tet": int(snap["tet_count"])}
    for k in PACKED:
        if k + "_bits" in snap:
            n = counts["tet" if k.startswith("tet") else "spring"]
            bits = np.asarray(snap[k + "_bits"], np.uint8)
            if bits.ndim != 1 or len(bits) != (n + 7) // 8:
                raise ValueError(f"{k}_bits holds {bits.size} bytes, not the {(n + 7) // 8} of {n} flags")
            out[k] = np.unpackbits(bits, count=n).astype(bool)
    for k in ("node_position", "spring_dryness", "spring_ratio", "node_moisture"):
        if k in out:
            out[k] = np.asarray(out[k], np.float64)
    return out


def read_frame(path) -> dict:
    """Every array of one snapshot file, read in full and expanded (``expand_snapshot``)."""
    with np.load(path, allow_pickle=False) as z:
        if not hasattr(z, "files"):
            raise ValueError("a single .npy array, not an npz archive")
        return expand_snapshot({k: np.asarray(z[k]) for k in z.files})


# --- what tacrack owns in a folder ------------------------------------------------------

SNAPSHOT_RE = re.compile(r"^frame_(\d{5,})\.npz$")
_TOP_FILES = ("lattice.npz", "metrics.csv", "animation.mp4", "panel.png")
_STILL_RE = re.compile(r"^still_[A-Za-z0-9]+\.png$")
_PNG_FRAME_RE = re.compile(r"^frame_\d{5,}\.png$")
_EXPORT_FRAME_RE = re.compile(r"^frame_\d+_[0-9.eE+-]+h\.(ply|obj|vtu)$")
_EXPORT_EXTRA = ("frames.pvd", "tacrack.mtl")


def _files(folder: Path, match) -> list[Path]:
    try:
        return sorted(p for p in folder.iterdir() if match(p.name) and p.is_file() and not p.is_symlink())
    except OSError:  # no such folder, or not one
        return []


def run_files(out) -> list[Path]:
    """The run's own files in ``out``: lattice.npz, metrics.csv, snapshots/frame_*.npz and
    temporary files left by a kill."""
    out = Path(out)
    return (_files(out, lambda n: n in ("lattice.npz", "metrics.csv") or n.startswith(TMP_PREFIX))
            + _files(out / "snapshots", lambda n: bool(SNAPSHOT_RE.match(n)) or n.startswith(TMP_PREFIX)))


def derived_files(out) -> list[Path]:
    """What ``render`` and ``export`` made from a run's snapshots: animation.mp4,
    panel.png, still_*.png, frames/frame_NNNNN.png, export/<fmt>/ frames and indexes."""
    out = Path(out)
    found = (_files(out, lambda n: n in ("animation.mp4", "panel.png") or bool(_STILL_RE.match(n)))
             + _files(out / "frames", lambda n: bool(_PNG_FRAME_RE.match(n))))
    for fmt in ("ply", "obj", "vtu"):
        found += _files(out / "export" / fmt, lambda n: bool(_EXPORT_FRAME_RE.match(n)) or n in _EXPORT_EXTRA)
    return found


def owned_files(out) -> list[Path]:
    """Every file of tacrack's own names in ``out`` (the only ones it ever removes)."""
    return run_files(out) + derived_files(out)


STAGING_NAME = ".tacrack-partial"


def staging_dir(out) -> Path:
    """Where a run that replaces ``out`` writes until its first frame: ``OUT/.tacrack-partial``
    (inside ``out``: the same file system, so the swap is renames, and no write outside it)."""
    return Path(out) / STAGING_NAME


def remove_files(paths, *, folders=()) -> None:
    """Remove these files, then each of ``folders`` (deepest first) if it is left empty."""
    for p in paths:
        try:
            p.unlink()
        except FileNotFoundError:
            pass
    for d in sorted(folders, key=lambda p: -len(p.parts)):
        try:
            d.rmdir()
        except OSError:  # not empty (the user's files), or gone
            pass


def _own_folders(out: Path) -> list[Path]:
    return [out / "snapshots", out / "frames", *(out / "export" / f for f in ("ply", "obj", "vtu")),
            out / "export"]


def commit_staging(out) -> bool:
    """Finish replacing ``out`` by the run staged in ``OUT/.tacrack-partial`` once that run has its
    first frame (its metrics.csv is the sign); a staging folder without one is a run
    stopped before its first frame and is removed, leaving ``out`` as it was. Safe to
    repeat after a kill at any point. Returns whether a staged run was committed."""
    out = Path(out)
    st = staging_dir(out)
    if not st.is_dir():
        return False
    staged = [st / "snapshots" / "frame_00000.npz", st / "lattice.npz", st / "metrics.csv"]
    if not staged[-1].is_file():
        remove_files(run_files(st), folders=[st / "snapshots", st])
        return False
    final = [out / "snapshots" / "frame_00000.npz", out / "lattice.npz", out / "metrics.csv"]
    # the earlier run's files go first, all but the three the renames below replace
    remove_files([p for p in owned_files(out) if p not in final], folders=_own_folders(out))
    (out / "snapshots").mkdir(parents=True, exist_ok=True)
    for src, dst in zip(staged, final):  # metrics.csv last: it marks the staging as ready
        if src.is_file():
            os.replace(src, dst)
    remove_files(run_files(st), folders=[st / "snapshots", st])
    return True


# --- the lattice file ----------------------------------------------------------------------

def lattice_arrays(model) -> dict:
    """What OUT/lattice.npz holds: the topology, the rest positions, the table and the scene."""
    lat, cfg = model.lattice, model.config
    sup = cfg.support
    x = model.x_rest
    table_x_max = sup.table_x_max if math.isfinite(sup.table_x_max) else x[:, 0].max() + 2 * lat.cell_size
    lo, hi = x.min(axis=0), x.max(axis=0)
    pad = 0.5 * max(cfg.size)
    table = np.array([min(lo[0], 0.0) - pad, table_x_max, lo[1] - pad, hi[1] + pad, 0.0])
    return dict(cell_size=lat.cell_size, node_rest_position=x,
                tet_nodes=lat.tet_nodes, tet_springs=lat.tet_springs, tet_faces=lat.tet_faces,
                face_nodes=lat.face_nodes, face_springs=lat.face_springs,
                face_tet_count=lat.face_tet_count, spring_nodes=lat.spring_nodes, table=table,
                scene=cfg.to_json())


BACKGROUND = True
"""frames written by a writer thread while the run goes on (module docstring); False: in
``write`` itself"""


class Recorder:
    """Writes a run's folder; ``out_dir`` None records frames in memory only.

    A folder that holds tacrack files already (an earlier run, its renders) is replaced
    through the staging folder (module docstring); one without is written directly, next
    to whatever else it holds."""

    def __init__(self, out_dir, model):
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.model = model
        self.frame_index = 0
        self._lines: list[str] = []
        """metrics.csv's rows as written, after the header"""
        self._compact: dict[int, dict] = {}
        """the compact form of the full frames not yet rewritten compact (``_demote``)"""
        self.background = BACKGROUND
        """whether frames are written by the writer thread (module docstring)"""
        self._thread: threading.Thread | None = None
        self._job_error = None
        self.failed_frame: Frame | None = None
        """the frame whose write failed (``wait``), if one did"""
        self._metrics_size: int | None = None
        """bytes of metrics.csv as last written"""
        self._dir = self.out_dir
        """where the next frame goes: the staging folder until the first frame, then out_dir"""
        self._staging: Path | None = None
        self.replacing = False
        """whether this run replaces an earlier one (written through the staging folder)"""
        if self.out_dir is not None:
            self._open()

    def _open(self):
        out = self.out_dir
        commit_staging(out)  # an earlier replacement stopped half way: finish or drop it
        out.mkdir(parents=True, exist_ok=True)
        if owned_files(out):
            self._staging = self._dir = staging_dir(out)
            self.replacing = True
        remove_files([p for p in run_files(self._dir) if p.name.startswith(TMP_PREFIX)])
        try:
            (self._dir / "snapshots").mkdir(parents=True, exist_ok=True)
            _save_npz(self._dir / "lattice.npz", lattice_arrays(self.model))
        except BaseException:
            self._drop_staging()
            raise

    @classmethod
    def continuing(cls, out_dir, model, checkpoint: "Checkpoint") -> "Recorder":
        """A recorder that goes on from ``checkpoint`` in ``out_dir``: metrics.csv cut back
        to the checkpoint's row, later snapshots and the render / export outputs removed,
        a missing or unreadable lattice.npz written again."""
        rec = cls(None, model)
        out = rec.out_dir = rec._dir = Path(out_dir)
        rec.frame_index = checkpoint.index + 1
        rec._lines = list(checkpoint.lines)
        rec._write_metrics(whole=True)
        later = [p for p in _files(out / "snapshots", lambda n: bool(SNAPSHOT_RE.match(n)))
                 if int(SNAPSHOT_RE.match(p.name).group(1)) > checkpoint.index]
        temps = [p for p in run_files(out) if p.name.startswith(TMP_PREFIX)]
        remove_files(later + temps + derived_files(out), folders=_own_folders(out)[1:])
        if not checkpoint.lattice_ok:
            _save_npz(out / "lattice.npz", lattice_arrays(model))
        compact_before(out, checkpoint.index)
        return rec

    def _write_metrics(self, *, whole: bool = False):
        """metrics.csv with every row so far: rewritten whole through a temporary file; past
        METRICS_REWRITE_BYTES (thousands of frames) the new row is appended in one write
        instead, and the file cut back to its last whole row if that write fails."""
        path = self._dir / "metrics.csv"
        if whole or self._metrics_size is None or self._metrics_size < METRICS_REWRITE_BYTES:
            data = (_csv_line(metric_fields()) + "".join(self._lines)).encode("utf-8")
            atomic_write(path, lambda fh: fh.write(data))
            self._metrics_size = len(data)
            return
        data = self._lines[-1].encode("utf-8")
        with open(path, "r+b") as fh:
            try:
                fh.seek(self._metrics_size)
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            except BaseException:
                fh.truncate(self._metrics_size)
                raise
        self._metrics_size += len(data)

    def write(self, frame: Frame, snapshot: dict, *, burst: bool = False) -> Frame:
        """Write a frame's snapshot, then metrics.csv with its row (none without an output
        folder); the first frame of a run that replaces a folder commits the replacement.
        The files are written by the writer thread (module docstring: in the background)
        once the previous frame's are; ``snapshot`` must not change afterwards (a
        ``snapshot_dict`` is numpy copies). Raises the previous frame's write error, if
        any, before taking this one."""
        if self.out_dir is None:
            self.frame_index += 1
            return frame
        self.wait()
        index = self.frame_index
        frame.snapshot = f"frame_{index:05d}.npz"
        line = _csv_line(frame.row())
        job = (index, frame, dict(burst=burst, **snapshot), line)
        self.frame_index += 1
        if not self.background:
            self._run_job(job)
            return frame
        self._job_error = None
        # not a daemon: a process that ends without ``close`` still waits for the frame
        self._thread = threading.Thread(target=self._background_job, args=(job,),
                                        name="tacrack-recorder", daemon=False)
        self._thread.start()
        return frame

    def _background_job(self, job):
        try:
            self._run_job(job)
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread (``wait``)
            self._job_error = exc

    def _run_job(self, job):
        index, frame, full, line = job
        try:
            _save_npz(self._dir / "snapshots" / frame.snapshot, full, store_noisy=True)
            self._compact[index] = compact_snapshot(full)
            self._lines.append(line)
            try:
                self._write_metrics()
            except BaseException:
                self._lines.pop()
                raise
            if self._staging is not None:
                # the staged run is ready now: a stop during the swap leaves it to be
                # finished by the next run in the folder, never dropped
                self._staging, self._dir = None, self.out_dir
                commit_staging(self.out_dir)
        except BaseException:
            self.frame_index, self.failed_frame = index, frame
            self._compact.pop(index, None)
            raise
        self._demote(index - FULL_FRAMES)

    def wait(self):
        """Wait for the frame in flight; raise its write error, if it had one."""
        thread = self._thread
        if thread is None:
            return
        thread.join()  # an interrupt here leaves it in flight: the next wait joins it again
        self._thread = None
        if self._job_error is not None:
            exc, self._job_error = self._job_error, None
            raise exc

    def _demote(self, index: int):
        """Rewrite frame ``index`` compact (once FULL_FRAMES newer ones hold the state): from
        the compact copy made when it was written, without reading it back, if it is still
        there (``demote_frame`` otherwise)."""
        if index >= 0:
            path = self._dir / "snapshots" / f"frame_{index:05d}.npz"
            compact = self._compact.pop(index, None)
            if compact is not None and path.is_file():
                _save_npz(path, compact)
            else:
                demote_frame(path)

    def _drop_staging(self):
        """A replacing run that ends before its first frame: the earlier run stays."""
        if self._staging is not None:
            st = self._staging
            remove_files(run_files(st), folders=[st / "snapshots", st])
            self._staging, self._dir = None, self.out_dir

    def close(self):
        """Wait for the frame in flight (raising its write error), then drop a staging
        folder that never got its first frame."""
        try:
            self.wait()
        finally:
            self._drop_staging()


SNAPSHOT_NAMES = {"x": "node_position", "v": "node_velocity"}
"""state fields saved under another name (the names the renderer reads)"""


def snapshot_dict(model, state, *, fragments: int, broken: int, released: int,
                  breaks=None, falls=None) -> dict:
    """A snapshot: the state, the force-balance constants and the scene, as numpy; with
    ``breaks`` (the run's ``BreakEvent`` list) also the break log: ``break_round_h`` and
    ``break_round_size`` per break round, ``break_round_springs`` all rounds' springs in
    order (what a resumed run's result needs)."""
    snap = {SNAPSHOT_NAMES.get(k, k): v for k, v in state.to_dict().items()}
    lat = model.lattice
    snap.update(
        time_h=state.t, spring_dryness=model.config.clay.dryness(snap["spring_ratio_a"]),
        broken_springs=broken, released_springs=released, fragments=fragments,
        spring_nodes=lat.spring_nodes, spring_rest_length=lat.spring_rest_length,
        node_mass=lat.node_mass, node_rest_position=model.x_rest,
        node_anchor_k=model.node_anchor_k, spring_breakable=model.spring_breakable,
        mechanics=json.dumps(mechanics_constants(model)), scene=model.config.to_json())
    if "spring_tooth" in snap:  # threshold_scaling = 'cohesive': the teeth's strains
        snap["tooth_strain"] = np.asarray(model.tooth_strain, np.float64)
    if breaks is not None:
        snap.update(
            break_round_h=np.array([e.time_h for e in breaks], dtype=np.float64),
            break_round_size=np.array([len(e.springs) for e in breaks], dtype=np.int64),
            break_round_springs=(np.concatenate([np.asarray(e.springs, np.int64) for e in breaks])
                                 if breaks else np.zeros(0, np.int64)))
    snap.update(fall_log(falls))
    return snap


def breaks_from_snapshot(snap) -> list[tuple[float, np.ndarray]] | None:
    """The break log of a snapshot as (hour, springs) per round; None if it has none."""
    if not all(k in snap for k in ("break_round_h", "break_round_size", "break_round_springs")):
        return None
    hours, sizes = np.asarray(snap["break_round_h"]), np.asarray(snap["break_round_size"])
    springs = np.asarray(snap["break_round_springs"])
    ends = np.cumsum(sizes)
    if len(ends) and ends[-1] != len(springs):
        raise ValueError("the break log's sizes do not add up to its springs")
    starts = ends - sizes
    return [(float(h), springs[a:b].copy()) for h, a, b in zip(hours, starts, ends)]


@dataclass(frozen=True)
class FallEvent:
    """A piece that broke off without support and fell (``tacrack.physics.falling``)."""
    time_h: float
    nodes: np.ndarray
    """its nodes"""
    points0: np.ndarray
    """(n, 3) where they were when it broke off [cm]"""
    result: object
    """its rigid path (``falling.FallResult``)"""


def fall_log(falls) -> dict:
    """The snapshot arrays of a run's falls (concatenated, with counts per fall)."""
    if not falls:
        return {}
    r = [f.result for f in falls]
    return dict(
        fall_h=np.array([f.time_h for f in falls], np.float64),
        fall_node_count=np.array([len(f.nodes) for f in falls], np.int64),
        fall_nodes=np.concatenate([np.asarray(f.nodes, np.int64) for f in falls]),
        fall_points0=np.concatenate([np.asarray(f.points0, np.float64) for f in falls]),
        fall_key_count=np.array([len(x.times_s) for x in r], np.int64),
        fall_times_s=np.concatenate([x.times_s for x in r]),
        fall_rotations=np.concatenate([x.rotations for x in r]),
        fall_translations=np.concatenate([x.translations for x in r]),
        fall_com0=np.stack([x.com0 for x in r]),
        fall_at_rest=np.array([bool(x.at_rest) for x in r]))


def falls_from_snapshot(snap) -> list[FallEvent] | None:
    """The fall log of a snapshot; None if it has none (no fall, or a compact frame)."""
    if "fall_h" not in snap:
        return None
    from tacrack.physics.falling import FallResult, transform
    n = np.asarray(snap["fall_node_count"])
    kc = np.asarray(snap["fall_key_count"])
    n_end, k_end = np.cumsum(n), np.cumsum(kc)
    if len(n_end) and (n_end[-1] != len(snap["fall_nodes"]) or k_end[-1] != len(snap["fall_times_s"])):
        raise ValueError("the fall log's counts do not add up")
    out = []
    for i, hour in enumerate(np.asarray(snap["fall_h"])):
        a, b = n_end[i] - n[i], n_end[i]
        c, d = k_end[i] - kc[i], k_end[i]
        points0 = np.asarray(snap["fall_points0"][a:b], np.float64)
        rot, tr = np.asarray(snap["fall_rotations"][c:d]), np.asarray(snap["fall_translations"][c:d])
        com0 = np.asarray(snap["fall_com0"][i], np.float64)
        res = FallResult(times_s=np.asarray(snap["fall_times_s"][c:d]), rotations=rot,
                         translations=tr, com0=com0,
                         final_points=transform(points0, com0, rot[-1], tr[-1]),
                         at_rest=bool(snap["fall_at_rest"][i]))
        out.append(FallEvent(float(hour), np.asarray(snap["fall_nodes"][a:b], np.int64), points0, res))
    return out


def state_from_snapshot(snap) -> dict:
    """The state fields of a snapshot, keyed as ``State.to_dict`` keys them."""
    back = {v: k for k, v in SNAPSHOT_NAMES.items()}
    return {back.get(k, k): np.asarray(snap[k]) for k in snap}


# --- continuing a run ----------------------------------------------------------------------

class ResumeError(ValueError):
    """A folder that cannot be continued (one line)."""


class RunComplete(ResumeError):
    """The folder's run reached its scene's hours: nothing to continue."""


@dataclass
class Checkpoint:
    folder: Path
    index: int
    """frame index of the snapshot"""
    path: Path
    snapshot: dict
    """its arrays, read in full"""
    lines: list
    """metrics.csv rows (as written) up to and including this frame's"""
    scene: str
    """the scene as the run saved it (``SceneConfig.to_json``)"""
    lattice_ok: bool
    """OUT/lattice.npz reads back whole (checked against the rebuilt lattice later)"""
    skipped: list
    """one line per later snapshot that could not be used"""

    @property
    def time_h(self) -> float:
        return float(self.snapshot["time_h"])

    def rows(self) -> list[dict]:
        fields = metric_fields()
        return [dict(zip(fields, next(csv.reader([line])))) for line in self.lines]


_NEEDED = ("time_h", "scene", "released_springs", "node_position", "node_velocity", "spring_rest",
           "spring_k", "spring_threshold", "spring_ratio_a", "spring_alive", "spring_surface",
           "spring_exposed_time", "spring_broken", "spring_released", "node_held", "node_frozen",
           "tet_intact", "face_intact_tets")


def demote_frame(path: Path) -> None:
    """Rewrite one snapshot file compact (a damaged, missing or compact one stays as it is)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if "compact" in z.files:
                return
            snap = {k: np.asarray(z[k]) for k in z.files}
    except Exception:  # noqa: BLE001
        return
    _save_npz(path, compact_snapshot(snap))


def compact_before(folder, index: int) -> None:
    """Compact every frame a run that never stopped would have compacted once it wrote
    frame ``index`` (all but the newest FULL_FRAMES): a stop between a frame and the
    rewriting of the one FULL_FRAMES before it left that one whole."""
    for k in range(index - FULL_FRAMES + 1):
        demote_frame(Path(folder) / "snapshots" / f"frame_{k:05d}.npz")


def _read_whole(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {k: np.asarray(z[k]) for k in z.files}


def find_checkpoint(folder) -> Checkpoint:
    """The last snapshot of ``folder`` that a run can go on from: named by its row of
    metrics.csv (rows 0..k naming frames 0..k in order), read back whole, holding the
    state, at the row's hour. Reads only; ResumeError (one line) if there is none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ResumeError(f"{folder} is not a folder")
    metrics = folder / "metrics.csv"
    if not metrics.is_file():
        raise ResumeError(f"{folder} has no metrics.csv: not a tacrack run, or one stopped before "
                          "its first frame (start it again with --overwrite)")
    try:
        text = metrics.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise ResumeError(f"{metrics} is not a metrics file (not UTF-8)") from None
    lines = text.splitlines(keepends=True)
    fields = metric_fields()
    if not lines or lines[0].rstrip("\r\n") != ",".join(fields):
        raise ResumeError(f"{metrics} does not have this version's columns; the run cannot be "
                          "continued (start it again with --overwrite)")
    rows = []
    for k, line in enumerate(lines[1:]):
        try:
            vals = next(csv.reader([line]))
        except (csv.Error, StopIteration):
            break
        if not line.endswith("\n") or len(vals) != len(fields) or vals[-1] != f"frame_{k:05d}.npz":
            break  # a torn row (written by an older version), or not this run's numbering
        rows.append((line, vals))
    skipped = []
    for k in range(len(rows) - 1, -1, -1):
        path = folder / "snapshots" / rows[k][1][-1]
        try:
            snap = _read_whole(path)
            if is_compact(snap):
                raise ValueError("a compact film frame: it holds no state to go on from")
            missing = [n for n in _NEEDED if n not in snap]
            if missing:
                raise ValueError(f"lacks {', '.join(missing[:4])}")
            t = float(snap["time_h"])
            if not math.isfinite(t) or float(rows[k][1][0]) != round(t, 6):
                raise ValueError(f"its hour {t} is not its row's {rows[k][1][0]}")
            scene = str(snap["scene"])
        except Exception as exc:  # noqa: BLE001 - any damage: try the frame before
            skipped.append(f"{path.name}: {' '.join(str(exc).split())[:120] or type(exc).__name__}")
            continue
        try:
            lat = _read_whole(folder / "lattice.npz")
            lattice_ok = str(lat.get("scene", "")) == scene
        except Exception:  # noqa: BLE001 - written again from the scene
            lattice_ok = False
        return Checkpoint(folder=folder, index=k, path=path, snapshot=snap,
                          lines=[line for line, _ in rows[:k + 1]], scene=scene,
                          lattice_ok=lattice_ok, skipped=skipped)
    why = f" ({skipped[0]})" if skipped else ""
    raise ResumeError(f"{folder} has no snapshot with its metrics row to continue from{why}; "
                      "start the run again with --overwrite")


def lattice_matches(folder, model) -> bool:
    """Whether OUT/lattice.npz holds exactly the lattice ``model`` was built on."""
    try:
        have = _read_whole(Path(folder) / "lattice.npz")
    except Exception:  # noqa: BLE001
        return False
    want = lattice_arrays(model)
    return set(have) == set(want) and all(
        np.array_equal(have[k], np.asarray(v)) for k, v in want.items())
