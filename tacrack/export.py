"""Export a run's frames as meshes: PLY or OBJ surfaces for Blender, VTU tets for ParaView.

Reads an output folder (``lattice.npz`` + ``snapshots/frame_NNNNN.npz``) and writes
one file per snapshot, named by frame index and time, e.g.
``frame_00012_13.00h.ply``, into ``FOLDER/export/<fmt>/`` by default. Files are
written under a temporary name in the same folder, then renamed over the target,
so a reader never sees half a file. numpy and the standard library only.

What each format holds (docs/export.md has the details and the import steps):

* **PLY** (binary little endian): the exposed surface of the frame, exactly the
  triangles ``tacrack.surface.surface_mesh`` gives, outward oriented. Per vertex:
  x y z (float32, cm), red green blue (uchar), ``dryness`` and ``crack`` (float32);
  per face: the index list and ``kind`` (uchar: 0 outer surface, 1 crack wall).
* **OBJ**: the same surface, ``v x y z r g b`` (colour in [0, 1], sRGB), faces
  1-based, ``usemtl outer`` / ``usemtl crack_wall`` runs so the two kinds get two
  material slots (``tacrack.mtl`` beside the files).
* **VTU** (VTK XML UnstructuredGrid, appended binary, zlib-compressed by
  default): the frame's intact tets (VTK_TETRA, positively oriented), point data
  ``displacement`` (x - rest, cm) and ``node`` (lattice node index), cell data
  ``dryness`` (mean of the tet's 6 springs), ``max_stretch`` (largest current /
  rest length of its 6 springs), ``fragment`` (face-connected piece, 0 = the
  largest) and ``tet`` (lattice tet index); ``stretch_over_threshold`` too (the
  breaking criterion, > 1 breaks) when a snapshot holds ``spring_ratio``, or
  ``spring_ratio_a`` and ``spring_threshold`` to compute it from. Plus ``frames.pvd``, the time index (times
  strictly increasing: a repeated time, as burst frames have, is nudged 1e-6 h).

Vertex colour rule (PLY and OBJ): a vertex takes the plain mean of the display
colours (``tacrack.surface.dryness_color`` with the face kind, so crack walls are
shaded darker) of the triangles that use it; ``dryness`` is the mean of their
dryness and ``crack`` the fraction of them that are crack walls. A vertex only on
crack walls is as dark as the walls; one on a crack's rim sits in between.

Intact tets: a snapshot's ``tet_intact`` when it has one (the simulation's own
set: crumbled tets are gone from it), else the fallback "all 6 springs alive".
"""
from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import warnings
import zlib
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Callable, Iterable
from xml.sax.saxutils import quoteattr

import numpy as np

from tacrack.cli import OneLineParser
from tacrack.physics.topology import intact_from_springs, tet_pieces
from tacrack.recorder import (criterion_threshold, gauge_ends, read_frame, run_file,
                              stretch_over_threshold)
from tacrack.surface import (CRACK_WALL_SHADE, DRY_CLAY, KIND_CRACK, WET_CLAY, SurfaceMesh,
                             lattice_arrays_from_npz, surface_mesh)

FORMATS = ("ply", "obj", "vtu")
PVD_NAME = "frames.pvd"
"""the ParaView time index written beside the .vtu files"""
MTL_NAME = "tacrack.mtl"
"""the material library the .obj files name"""
SNAPSHOT_KEYS = ("time_h", "node_position", "spring_alive", "spring_dryness")
_SNAPSHOT_RE = re.compile(r"^frame_(\d+)\.npz$")
_EXPORT_RE = re.compile(r"^frame_\d+_[0-9.eE+-]+h\.(ply|obj|vtu)$")
VTK_TETRA = 10


class ExportError(ValueError):
    """Bad input to the exporter: a missing folder, no lattice, an unknown format or frame."""


class SnapshotError(ValueError):
    """A snapshot file that cannot be read or does not fit the lattice."""


def masked_surface_mesh(lattice, node_position, tet_intact, spring_dryness) -> SurfaceMesh:
    """``surface_mesh`` of an intact-tet mask (T,) (spring_alive is then not needed)."""
    return surface_mesh(lattice, node_position, None, spring_dryness,
                        tet_intact=np.asarray(tet_intact, dtype=bool))


# --- reading a run ---------------------------------------------------------------------
@dataclass(frozen=True)
class Snapshot:
    index: int
    """frame index, from the file name"""
    path: Path
    time_h: float
    node_position: np.ndarray
    spring_alive: np.ndarray
    spring_dryness: np.ndarray
    tet_intact: np.ndarray
    """(T,) bool: the snapshot's own ``tet_intact``, or all 6 springs alive"""
    spring_ratio: np.ndarray | None
    """(S,) stretch over threshold (see _spring_ratio), when the snapshot allows it"""
    burst: bool


def load_lattice(folder) -> SimpleNamespace:
    """``tacrack.surface.lattice_arrays_from_npz`` of FOLDER/lattice.npz, with ExportError."""
    path = run_file(folder, "lattice.npz", ExportError,
                    f"{folder} is not a tacrack output folder (no lattice.npz)")
    try:
        return lattice_arrays_from_npz(path)
    except Exception as exc:  # a damaged or foreign npz: any of zip, zlib, numpy errors
        raise ExportError(f"cannot read {path}: {exc}") from None


def list_snapshots(folder) -> list[tuple[int, Path]]:
    """(frame index, path) of FOLDER/snapshots/frame_NNNNN.npz, by index."""
    found = []
    snap_dir = Path(folder) / "snapshots"
    if snap_dir.is_dir():
        for p in snap_dir.iterdir():
            m = _SNAPSHOT_RE.match(p.name)
            if m and p.is_file():
                found.append((int(m.group(1)), p))
    return sorted(found)


_OPTIONAL_KEYS = ("tet_intact", "burst", "spring_ratio", "spring_ratio_a", "spring_threshold",
                  "spring_breakable", "spring_rest_length", "spring_tooth", "tooth_strain",
                  "spring_gauge_a", "spring_gauge_b", "spring_gauge_rest", "spring_gauge_a2",
                  "spring_gauge_b2", "spring_gauge_wa", "spring_gauge_wb")
"""what ``load_snapshot`` keeps besides ``SNAPSHOT_KEYS``: the breaking criterion's inputs
(a full snapshot holds no ``spring_ratio``; ``_spring_ratio`` computes it from these)"""


def _spring_ratio(d: dict, lattice, x: np.ndarray, alive: np.ndarray) -> np.ndarray | None:
    """(S,) stretch over threshold, the breaking criterion (> 1 breaks): the snapshot's
    ``spring_ratio``, else length / (L0 * shrink ratio A) / threshold (times breakable)
    from ``spring_ratio_a`` and ``spring_threshold`` (over each spring's gauge where the
    snapshot holds gauge chains: ``recorder.gauge_ends``; against a cohesive spring's tooth:
    ``recorder.criterion_threshold``), as the solver computes it; dead
    springs 0. None when the snapshot has neither."""
    if "spring_ratio" in d:
        return np.asarray(d["spring_ratio"], dtype=np.float64)
    if "spring_ratio_a" not in d or "spring_threshold" not in d:
        return None
    ends = np.asarray(lattice.spring_nodes)
    rest = lattice.node_position
    l0 = (np.asarray(d["spring_rest_length"], dtype=np.float64) if "spring_rest_length" in d
          else np.linalg.norm(rest[ends[:, 0]] - rest[ends[:, 1]], axis=1))
    return stretch_over_threshold(ends, x, l0, d["spring_ratio_a"], criterion_threshold(d),
                                  d.get("spring_breakable"), alive, gauge_ends(d))


def load_snapshot(path, lattice, index: int | None = None) -> Snapshot:
    """Read and check one snapshot against the lattice; SnapshotError if damaged."""
    path = Path(path)
    if index is None:
        m = _SNAPSHOT_RE.match(path.name)
        index = int(m.group(1)) if m else 0
    try:
        z = read_frame(path)
        missing = [k for k in SNAPSHOT_KEYS if k not in z]
        if missing:
            raise SnapshotError(f"lacks {', '.join(missing)}")
        d = {k: z[k] for k in SNAPSHOT_KEYS + _OPTIONAL_KEYS if k in z}
    except SnapshotError:
        raise
    except Exception as exc:  # truncated zip, bad CRC, zlib error, bad header...
        raise SnapshotError(f"unreadable ({type(exc).__name__}: {exc})") from None
    n, s, t = len(lattice.node_position), len(lattice.spring_nodes), len(lattice.tet_nodes)
    x = np.asarray(d["node_position"], dtype=np.float64)
    if x.shape != (n, 3):
        raise SnapshotError(f"node_position has shape {x.shape}, the lattice has {n} nodes")
    if not np.isfinite(x).all():
        raise SnapshotError("node_position holds non-finite values")
    for key in [k for k in d if k.startswith("spring_")]:
        if d[key].shape != (s,):
            raise SnapshotError(f"{key} has shape {d[key].shape}, the lattice has {s} springs")
    alive = d["spring_alive"].astype(bool)
    if "tet_intact" in d:
        if d["tet_intact"].shape != (t,):
            raise SnapshotError(f"tet_intact has shape {d['tet_intact'].shape}, the lattice has {t} tets")
        intact = d["tet_intact"].astype(bool)
    else:
        intact = intact_from_springs(lattice, alive)
    try:
        time_h = float(d["time_h"])
    except (TypeError, ValueError):
        raise SnapshotError("time_h is not a number") from None
    if not np.isfinite(time_h):
        raise SnapshotError("time_h is not finite")
    ratio = _spring_ratio(d, lattice, x, alive)
    return Snapshot(index=index, path=path, time_h=time_h, node_position=x, spring_alive=alive,
                    spring_dryness=np.asarray(d["spring_dryness"], dtype=np.float64),
                    tet_intact=intact, spring_ratio=ratio,
                    burst=bool(d["burst"]) if "burst" in d else False)


def select_frames(indices: list[int], frames=None) -> list[int]:
    """Frame indices to export: ``None``/"all", "last", "N,M" (and "N-M" ranges) or ints."""
    if frames is None or (isinstance(frames, str) and frames.strip() == "all"):
        return list(indices)
    if isinstance(frames, str) and frames.strip() == "last":
        return list(indices[-1:])
    if isinstance(frames, str):
        wanted = []
        for part in frames.split(","):
            part = part.strip()
            m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
            if not m:
                raise ExportError(f"bad --frames item {part!r}: use all, last, or N,M or N-M")
            lo = int(m.group(1))
            hi = int(m.group(2)) if m.group(2) else lo
            if hi < lo:
                raise ExportError(f"bad --frames range {part!r}")
            wanted += [i for i in indices if lo <= i <= hi] if m.group(2) else [lo]
    elif isinstance(frames, int):
        wanted = [frames]
    else:
        wanted = [int(i) for i in frames]
    have = set(indices)
    absent = [i for i in wanted if i not in have]
    if absent:
        span = f"frames {indices[0]}..{indices[-1]}" if indices else "no frames"
        raise ExportError(f"frame {absent[0]} is not in the run ({span})")
    return sorted(set(wanted))


def frame_file_name(index: int, time_h: float, fmt: str) -> str:
    return f"frame_{index:05d}_{time_h:.2f}h.{fmt}"


# --- per-frame content -----------------------------------------------------------------
def frame_surface(lattice, snap: Snapshot) -> SurfaceMesh:
    """The exposed surface of a snapshot (its intact tets), as surface_mesh gives it."""
    return masked_surface_mesh(lattice, snap.node_position, snap.tet_intact, snap.spring_dryness)


def vertex_attributes(mesh: SurfaceMesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(colour (V, 3) in [0, 1], dryness (V,), crack fraction (V,)): means over the
    triangles that use each vertex (the module docstring's rule)."""
    v = len(mesh.vertices)
    tri = np.asarray(mesh.triangles, dtype=np.int64).ravel()
    if v == 0:
        return np.zeros((0, 3)), np.zeros(0), np.zeros(0)
    count = np.maximum(np.bincount(tri, minlength=v), 1)
    per = lambda w: np.bincount(tri, weights=np.repeat(w, 3), minlength=v) / count  # noqa: E731
    color = np.stack([per(mesh.face_color[:, c]) for c in range(3)], axis=1)
    return color, per(mesh.face_dryness), per((mesh.face_kind == KIND_CRACK).astype(np.float64))


def _rgb8(color: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(np.asarray(color) * 255.0), 0, 255).astype(np.uint8)


def tet_cell_data(lattice, snap: Snapshot, tets: np.ndarray) -> dict[str, np.ndarray]:
    """Cell arrays for the tets ``tets`` (indices) of a snapshot."""
    tet_springs = np.asarray(lattice.tet_springs)[tets]
    ends = np.asarray(lattice.spring_nodes)
    x, rest = snap.node_position, lattice.node_position
    length = np.linalg.norm(x[ends[:, 0]] - x[ends[:, 1]], axis=1)
    rest_length = np.linalg.norm(rest[ends[:, 0]] - rest[ends[:, 1]], axis=1)
    stretch = length / np.where(rest_length > 0, rest_length, 1.0)
    pieces = tet_pieces(lattice, snap.tet_intact)[tets]
    labels, inverse, counts = np.unique(pieces, return_inverse=True, return_counts=True)
    order = np.lexsort((labels, -counts))  # largest first, ties by smallest tet label
    rank = np.empty(len(labels), dtype=np.int64)
    rank[order] = np.arange(len(labels))
    data = {
        "dryness": snap.spring_dryness[tet_springs].mean(axis=1) if len(tets) else np.zeros(0),
        "max_stretch": stretch[tet_springs].max(axis=1) if len(tets) else np.zeros(0),
        "fragment": rank[inverse.ravel()].astype(np.int32),
        "tet": np.asarray(tets, dtype=np.int32),
    }
    if snap.spring_ratio is not None:
        data["stretch_over_threshold"] = (snap.spring_ratio[tet_springs].max(axis=1)
                                          if len(tets) else np.zeros(0))
    return data


# --- writers ---------------------------------------------------------------------------
def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _atomic_write(path: Path, write: Callable) -> Path:
    """Call ``write(file)`` on a temporary file beside ``path``, then rename it over ``path``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; a plain open() would not
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def write_ply(path, vertices, triangles, *, color=None, vertex_data=None, face_data=None,
              comments: Iterable[str] = ()) -> Path:
    """Binary little-endian PLY: float32 x y z, optional uchar RGB, float32 vertex
    properties, an int32 index list per face and uchar face properties."""
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    vertex_data, face_data = dict(vertex_data or {}), dict(face_data or {})
    vfields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if color is not None:
        vfields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vfields += [(k, "<f4") for k in vertex_data]
    vrec = np.zeros(len(vertices), dtype=vfields)
    for i, k in enumerate("xyz"):
        vrec[k] = vertices[:, i]
    if color is not None:
        rgb = _rgb8(color) if np.asarray(color).dtype != np.uint8 else np.asarray(color)
        for i, k in enumerate(("red", "green", "blue")):
            vrec[k] = rgb[:, i]
    for k, a in vertex_data.items():
        vrec[k] = a
    frec = np.zeros(len(triangles), dtype=[("n", "u1"), ("v", "<i4", (3,))]
                    + [(k, "u1") for k in face_data])
    frec["n"] = 3
    frec["v"] = triangles
    for k, a in face_data.items():
        frec[k] = a
    ply_type = {"<f4": "float", "u1": "uchar"}
    lines = ["ply", "format binary_little_endian 1.0"]
    lines += [f"comment {c}" for c in comments]
    lines.append(f"element vertex {len(vertices)}")
    lines += [f"property {ply_type[t]} {k}" for k, t in vfields]
    lines.append(f"element face {len(triangles)}")
    lines.append("property list uchar int vertex_indices")
    lines += [f"property uchar {k}" for k in face_data]
    lines.append("end_header")
    header = ("\n".join(lines) + "\n").encode("ascii")

    def write(f):
        f.write(header)
        f.write(vrec.tobytes())
        f.write(frec.tobytes())
    return _atomic_write(path, write)


def _text_rows(f, fmt: str, rows: np.ndarray, chunk: int = 65536):
    for lo in range(0, len(rows), chunk):
        block = rows[lo:lo + chunk]
        f.write(((fmt * len(block)) % tuple(block.ravel().tolist())).encode("ascii"))


def write_obj(path, vertices, triangles, *, color=None, face_kind=None,
              comments: Iterable[str] = (), mtllib: str | None = None) -> Path:
    """Wavefront OBJ: ``v x y z [r g b]`` and 1-based ``f a b c``; with ``face_kind``,
    ``usemtl outer`` / ``usemtl crack_wall`` before each run of faces of one kind."""
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)

    def write(f):
        for c in comments:
            f.write(f"# {c}\n".encode("ascii"))
        if mtllib:
            f.write(f"mtllib {mtllib}\n".encode("ascii"))
        f.write(f"o {Path(path).stem}\n".encode("ascii"))
        if color is None:
            _text_rows(f, "v %.9g %.9g %.9g\n", vertices)
        else:
            _text_rows(f, "v %.9g %.9g %.9g %.4f %.4f %.4f\n",
                       np.hstack([vertices, np.clip(np.asarray(color, np.float64), 0, 1)]))
        if face_kind is None:
            _text_rows(f, "f %d %d %d\n", triangles + 1)
            return
        kind = np.asarray(face_kind)
        starts = np.flatnonzero(np.r_[True, kind[1:] != kind[:-1]]) if len(kind) else []
        ends = list(starts[1:]) + [len(kind)]
        for lo, hi in zip(starts, ends):
            name = "crack_wall" if kind[lo] == KIND_CRACK else "outer"
            f.write(f"usemtl {name}\n".encode("ascii"))
            _text_rows(f, "f %d %d %d\n", triangles[lo:hi] + 1)
    return _atomic_write(path, write)


def write_mtl(path) -> Path:
    """Two materials, ``outer`` and ``crack_wall``, at the half-dry clay colour."""
    mid = 0.5 * (WET_CLAY + DRY_CLAY)
    text = "# tacrack surface kinds; vertex colours carry the dryness\n"
    for name, c in (("outer", mid), ("crack_wall", mid * CRACK_WALL_SHADE)):
        text += f"newmtl {name}\nKd {c[0]:.4f} {c[1]:.4f} {c[2]:.4f}\nKa 0 0 0\nKs 0 0 0\nd 1\nillum 1\n"
    return _atomic_write(path, lambda f: f.write(text.encode("ascii")))


_VTK_TYPE = {np.dtype("float64"): "Float64", np.dtype("float32"): "Float32",
             np.dtype("int64"): "Int64", np.dtype("int32"): "Int32", np.dtype("uint8"): "UInt8"}


class _Appended:
    """The <AppendedData> block of a VTK XML file (header_type UInt64), raw or zlib."""

    def __init__(self, compress: bool, block_size: int = 1 << 20):
        self.compress, self.block_size = compress, block_size
        self.chunks: list[bytes] = []
        self.offset = 0

    def add(self, array: np.ndarray) -> int:
        raw = np.ascontiguousarray(array).astype(np.asarray(array).dtype.newbyteorder("<")).tobytes()
        if self.compress:
            blocks = [raw[i:i + self.block_size] for i in range(0, len(raw), self.block_size)] or [b""]
            packed = [zlib.compress(b, 6) for b in blocks]
            last = len(raw) - (len(blocks) - 1) * self.block_size
            head = np.array([len(blocks), self.block_size,
                             0 if last == self.block_size else last] + [len(p) for p in packed],
                            dtype="<u8").tobytes()
            data = head + b"".join(packed)
        else:
            data = np.array([len(raw)], dtype="<u8").tobytes() + raw
        at = self.offset
        self.chunks.append(data)
        self.offset += len(data)
        return at


def _data_array(app: _Appended, name: str | None, array: np.ndarray) -> str:
    a = np.asarray(array)
    if a.dtype not in _VTK_TYPE:
        a = a.astype(np.float64)
    comps = a.shape[1] if a.ndim == 2 else 1
    attrs = f' type="{_VTK_TYPE[a.dtype]}"'
    if name is not None:
        attrs += f" Name={quoteattr(name)}"
    if comps != 1:
        attrs += f' NumberOfComponents="{comps}"'
    if name == "TimeValue":
        attrs += ' NumberOfTuples="1"'
    return f'<DataArray{attrs} format="appended" offset="{app.add(a)}"/>'


def write_vtu(path, points, tets, *, point_data=None, cell_data=None, time: float | None = None,
              compress: bool = True) -> Path:
    """VTK XML UnstructuredGrid of tetrahedra (VTK_TETRA), appended binary data."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    tets = np.asarray(tets).reshape(-1, 4)
    idx = np.int32 if len(points) < 2 ** 31 and 4 * len(tets) < 2 ** 31 else np.int64
    app = _Appended(compress)
    xml = ['<?xml version="1.0"?>',
           '<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian" '
           'header_type="UInt64"' + (' compressor="vtkZLibDataCompressor"' if compress else "") + ">",
           "<UnstructuredGrid>"]
    if time is not None:
        xml += ["<FieldData>", _data_array(app, "TimeValue", np.array([float(time)])), "</FieldData>"]
    xml.append(f'<Piece NumberOfPoints="{len(points)}" NumberOfCells="{len(tets)}">')
    for tag, data in (("PointData", point_data), ("CellData", cell_data)):
        data = dict(data or {})
        xml.append(f"<{tag}>")
        xml += [_data_array(app, k, v) for k, v in data.items()]
        xml.append(f"</{tag}>")
    xml += ["<Points>", _data_array(app, "Points", points), "</Points>", "<Cells>",
            _data_array(app, "connectivity", tets.astype(idx).ravel()),
            _data_array(app, "offsets", (4 * np.arange(1, len(tets) + 1)).astype(idx)),
            _data_array(app, "types", np.full(len(tets), VTK_TETRA, np.uint8)),
            "</Cells>", "</Piece>", "</UnstructuredGrid>", '<AppendedData encoding="raw">']
    head = ("\n".join(xml) + "\n_").encode("ascii")

    def write(f):
        f.write(head)
        for c in app.chunks:
            f.write(c)
        f.write(b"\n</AppendedData>\n</VTKFile>\n")
    return _atomic_write(path, write)


PVD_TIME_NUDGE_H = 1e-6
"""[h] added to a frame's .pvd time where it repeats the previous one (burst frames)"""


def pvd_times(entries: Iterable[tuple[float, str]]) -> list[tuple[float, str]]:
    """Strictly increasing times for the .pvd: a burst frame shares its drying hour with
    the frames around it, and ParaView (and pyvista) show datasets with one timestep
    together, overlaid; each repeat is moved PVD_TIME_NUDGE_H after the one before it.
    The true time stays in the file name and in each file's TimeValue."""
    out, last = [], -np.inf
    for t, name in entries:
        t = float(t)
        if t <= last:
            t = last + PVD_TIME_NUDGE_H
        out.append((t, name))
        last = t
    return out


def write_pvd(path, entries: Iterable[tuple[float, str]]) -> Path:
    """ParaView collection: one <DataSet timestep=... file=...> per (time, relative file)."""
    rows = "".join(f'    <DataSet timestep="{t!r}" group="" part="0" file={quoteattr(name)}/>\n'
                   for t, name in entries)
    text = ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" '
            'byte_order="LittleEndian">\n  <Collection>\n' + rows + "  </Collection>\n</VTKFile>\n")
    return _atomic_write(path, lambda f: f.write(text.encode("ascii")))


# --- one frame, a run ------------------------------------------------------------------
def export_frame(lattice, snap: Snapshot, path, fmt: str, *, compress: bool = True,
                 face_kind: bool = True) -> Path:
    """Write one snapshot as ``fmt`` to ``path`` (``face_kind=False``: PLY without its
    per-face ``kind``, for readers such as meshio 5.3 that misread per-face scalars)."""
    comments = [f"tacrack frame {snap.index} time_h {snap.time_h!r}"
                + (" burst" if snap.burst else ""), "units cm"]
    if fmt in ("ply", "obj"):
        mesh = frame_surface(lattice, snap)
        color, dryness, crack = vertex_attributes(mesh)
        if fmt == "ply":
            return write_ply(path, mesh.vertices, mesh.triangles, color=color,
                             vertex_data={"dryness": dryness, "crack": crack},
                             face_data={"kind": mesh.face_kind.astype(np.uint8)} if face_kind else None,
                             comments=comments + (["face kind: 0 outer surface, 1 crack wall"]
                                                  if face_kind else []))
        return write_obj(path, mesh.vertices, mesh.triangles, color=color, face_kind=mesh.face_kind,
                         comments=comments + ["v x y z r g b: colour in [0, 1], sRGB"],
                         mtllib=MTL_NAME)
    if fmt == "vtu":
        tets = np.flatnonzero(snap.tet_intact)
        tet_nodes = np.asarray(lattice.tet_nodes)[tets]
        used, local = np.unique(tet_nodes.ravel(), return_inverse=True)
        x = snap.node_position[used]
        return write_vtu(path, x, local.reshape(-1, 4),
                         point_data={"displacement": x - lattice.node_position[used],
                                     "node": used.astype(np.int32)},
                         cell_data=tet_cell_data(lattice, snap, tets), time=snap.time_h,
                         compress=compress)
    raise ExportError(f"unknown format {fmt!r} (choose from {', '.join(FORMATS)})")


def _warn(message: str):
    warnings.warn(message, RuntimeWarning, stacklevel=3)


def export_run(folder, out_dir=None, fmt: str = "ply", frames=None, *, compress: bool = True,
               face_kind: bool = True, on_skip: Callable[[str], None] | None = None) -> list[Path]:
    """Export the snapshots of run folder ``folder`` as ``fmt`` ("ply", "obj" or "vtu").

    ``out_dir`` defaults to ``folder/export/<fmt>/``. ``frames``: None or "all",
    "last", "N,M" / "N-M" (frame indices as in the snapshot names), or a list of
    ints. ``compress`` (vtu): zlib-compressed appended data; ``face_kind`` (ply):
    write the per-face ``kind`` property. A damaged snapshot is skipped with ``on_skip(message)`` (default: a
    RuntimeWarning). Returns the written frame files, by frame index; for "vtu"
    also writes ``out_dir/frames.pvd`` (PVD_NAME) listing them with their times
    (a repeated time, as burst frames have, moved PVD_TIME_NUDGE_H later),
    for "obj" ``out_dir/tacrack.mtl``. Exporting all frames removes files of
    this naming scheme left in ``out_dir`` by an earlier, longer run.
    Raises ExportError on bad input (no folder, no lattice, unknown format or frame,
    no snapshot)."""
    fmt = str(fmt).lower()
    if fmt not in FORMATS:
        raise ExportError(f"unknown format {fmt!r} (choose from {', '.join(FORMATS)})")
    folder = Path(folder)
    lattice = load_lattice(folder)
    snaps = list_snapshots(folder)
    if not snaps:
        raise ExportError(f"{folder} has no snapshots (snapshots/frame_NNNNN.npz)")
    paths = dict(snaps)
    chosen = select_frames([i for i, _ in snaps], frames)
    out = Path(out_dir) if out_dir is not None else folder / "export" / fmt
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ExportError(f"cannot create {out}: {exc.strerror or exc}") from None
    skip = on_skip or _warn
    written, index = [], []
    if fmt == "obj":
        write_mtl(out / MTL_NAME)
    for i in chosen:
        try:
            snap = load_snapshot(paths[i], lattice, i)
        except SnapshotError as exc:
            skip(f"skipped {paths[i].name}: {exc}")
            continue
        p = export_frame(lattice, snap, out / frame_file_name(i, snap.time_h, fmt), fmt,
                         compress=compress, face_kind=face_kind)
        written.append(p)
        index.append((snap.time_h, p.name))
    if fmt == "vtu":
        write_pvd(out / PVD_NAME, pvd_times(index))
    if frames is None or frames == "all":
        keep = {p.name for p in written}
        for old in out.iterdir():
            if _EXPORT_RE.match(old.name) and old.suffix == f".{fmt}" and old.name not in keep:
                old.unlink()
    return written


# --- command line ----------------------------------------------------------------------


def build_parser(prog: str = "tacrack export") -> argparse.ArgumentParser:
    p = OneLineParser(prog=prog, description=(
        "Export a run's frames: PLY/OBJ surfaces (per-vertex dryness colour, crack walls "
        "darker) for Blender's mesh-sequence importers, or VTU tets with a frames.pvd time "
        "index for ParaView. One file per snapshot, frame_NNNNN_<time>h.<fmt>."))
    p.add_argument("folder", help="a tacrack output folder (lattice.npz, snapshots/)")
    p.add_argument("--format", default="ply", type=str.lower, choices=FORMATS,
                   help="ply (binary, vertex colours), obj (v x y z r g b), vtu (tets; "
                        "ParaView) (default: ply)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="where to write (default: FOLDER/export/<format>/)")
    p.add_argument("--frames", default="all", metavar="all|last|N,M",
                   help="which frames, by snapshot index; N-M ranges too (default: all)")
    p.add_argument("--no-compress", action="store_true",
                   help="vtu: raw appended data instead of zlib-compressed")
    p.add_argument("--no-face-kind", action="store_true",
                   help="ply: leave out the per-face kind property (meshio 5.3, and so the "
                        "Blender Sequence Loader, misread PLY files that have one)")
    return p


def main(argv=None, prog: str = "tacrack export") -> int:
    """``export FOLDER [--format ply|obj|vtu] [--out DIR] [--frames all|last|N,M]``.

    ``argv`` is the argument list after the ``export`` word (default sys.argv[1:]);
    ``prog`` names the command in messages. Bad input: one line on stderr, exit
    status 2; a damaged snapshot is skipped with a warning line on stderr."""
    parser = build_parser(prog)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a usage error (2, already printed)
        return int(exc.code or 0)
    prog = parser.prog
    skipped = []

    def on_skip(message):
        skipped.append(message)
        print(f"{prog}: warning: {message}", file=sys.stderr)
    try:
        written = export_run(args.folder, args.out, args.format, args.frames,
                             compress=not args.no_compress, face_kind=not args.no_face_kind,
                             on_skip=on_skip)
    except ExportError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    if not written:
        print(f"{prog}: error: no frame could be exported", file=sys.stderr)
        return 2
    where = written[0].parent
    extra = f", index {where / PVD_NAME}" if args.format == "vtu" else ""
    print(f"exported {len(written)} frame(s) as {args.format} to {where}{extra}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
