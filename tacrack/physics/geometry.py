"""Bodies: the scene's ``geometry`` part -> a boolean voxel array -> a lattice (docs/geometry.md).

Plain numpy (a mesh file is read with trimesh, the optional ``mesh`` extra). A voxel
array has axes (x, y, z), z up; element (i, j, k) is the cube [i, i+1] h x [j, j+1] h x
[k, k+1] h, and layer k = 0 lies on the table (z = 0). Every body must touch the table
(its lowest layer is not empty) and be one piece (its cubes joined through faces);
anything else is refused with one line (ConfigError).

Shapes ('box', 'cylinder', 'bowl', 'brick_with_hole', 'l_shape') are sampled at cube
centres inside the scene's ``size`` (their bounding box); 'voxels' reads a ``.npy``
array; 'mesh' voxelises a closed triangle mesh: a cube is clay where its centre is
inside the mesh (the parity of the mesh's crossings of a vertical line through the
centre, ties broken by a fixed offset of a millionth of a cell).

Files are plain names, looked for in ``search_dirs()`` (folders of scene files loaded
through ``tacrack.api``, or added with ``add_search_dir``), the working folder, then
the run's folder; a run with an output folder copies its file there, so the folder
holds everything the run needs (its saved scene names the copy).
"""
from __future__ import annotations

import dataclasses
import math
import os
import shutil
from pathlib import Path

import numpy as np

from tacrack.config import ConfigError, SceneConfig, cube_counts
from tacrack.physics.lattice import Lattice, build_voxels, jittered
from tacrack.physics.topology import fragments

KINDS = ("box", "voxels", "cylinder", "bowl", "brick_with_hole", "l_shape", "mesh")
FILE_KINDS = {"voxels": (".npy",), "mesh": (".stl", ".obj", ".ply")}
"""kinds that read a file, and the file suffixes each reads"""
MAX_VOXELS = 256 ** 3
"""largest voxel array a file may hold or a mesh may be voxelised into (16.8 M cubes,
far past the 2 M-spring guard: a bound on memory before the guard can look)"""
MAX_MESH_BYTES = 512 * 2 ** 20
"""largest mesh file read"""
_TIE = (1e-6 * math.sqrt(2.0), 1e-6 * math.sqrt(3.0))
"""offset (in cells) of the vertical sampling lines from the cube centres: no mesh vertex
or edge of a mesh on a grid of simple fractions of the cell lies on one"""

_SEARCH: list[Path] = []


def add_search_dir(folder) -> None:
    """Look for geometry files in ``folder`` too, before the folders added earlier (the
    folder of the scene file loaded last is looked in first)."""
    p = Path(folder).resolve()
    if p in _SEARCH:
        _SEARCH.remove(p)
    _SEARCH.insert(0, p)


def search_dirs(out_dir=None) -> list[Path]:
    """Where a geometry file is looked for, in order."""
    dirs = list(_SEARCH) + [Path.cwd()]
    if out_dir is not None:
        dirs.append(Path(out_dir))
    out = []
    for d in dirs:
        if d.resolve() not in [o.resolve() for o in out]:
            out.append(d)
    return out


def locate(config: SceneConfig, out_dir=None) -> Path:
    """The scene's geometry file; ConfigError when it is in none of ``search_dirs``."""
    name = config.geometry.file
    dirs = search_dirs(out_dir)
    for d in dirs:
        p = d / name
        if p.is_file():
            return p
    where = ", ".join(str(d) for d in dirs)
    raise ConfigError(f"geometry.file {name!r} not found (looked in {where})")


# --- checks that need no file (config.CROSS_RULES) ----------------------------------------

def shape_problem(c: SceneConfig) -> str:
    """What is wrong with the scene's geometry part, in one line ('' if nothing): the
    checks that need no file (a file's content is checked when it is read)."""
    g, h = c.geometry, c.cell_size
    if c.drying.hold_sides and g.kind != "box":
        return (f"drying.hold_sides holds the four side faces of a box; geometry.kind "
                f"'{g.kind}' has no such faces (use kind 'box', or hold_sides false)")
    if g.kind in FILE_KINDS:
        if g.file is None:
            return (f"geometry.kind '{g.kind}' needs geometry.file (a "
                    f"{' / '.join(FILE_KINDS[g.kind])} file)")
        if not g.file.lower().endswith(FILE_KINDS[g.kind]):
            return (f"geometry.file {g.file!r}: kind '{g.kind}' reads "
                    f"{', '.join(FILE_KINDS[g.kind])} files")
        return ""
    if g.file is not None:
        return (f"geometry.file is for kinds 'voxels' and 'mesh'; kind '{g.kind}' is built "
                "from size (set geometry.file to null)")
    n = cube_counts(c.size, h)
    if n is None:
        return ""  # the size rule says why
    X, Y, Z = c.size
    if g.kind == "bowl":
        if g.wall < h - 1e-9:
            return f"geometry.wall {g.wall:g} cm is thinner than one cell (cell_size {h:g} cm)"
        if 2 * g.wall >= min(X, Y) - 1e-9:
            return (f"geometry.wall {g.wall:g} cm leaves no cavity in a bowl {X:g} x {Y:g} cm "
                    f"across (needs 2 wall < {min(X, Y):g} cm)")
        if g.floor is not None and cube_counts((g.floor,), h) is None:
            return (f"geometry.floor {g.floor:g} cm is not a whole number of cells of "
                    f"cell_size {h:g} cm")
        nf = _floor_cells(g, h)
        if nf >= n[2]:
            return (f"geometry.floor ({nf * h:g} cm) leaves no cavity in a bowl {Z:g} cm high")
        if not _bowl_cavity(n, h, g.wall).any():
            return f"geometry.wall {g.wall:g} cm leaves no cavity at cell_size {h:g} cm"
    elif g.kind == "brick_with_hole":
        across = [s for a, s in zip("xyz", c.size) if a != g.hole_axis]
        d = _hole(g, across)
        if d < h - 1e-9:
            return f"geometry.hole {d:g} cm is narrower than one cell (cell_size {h:g} cm)"
        if d > min(across) - 2 * h + 1e-9:
            return (f"geometry.hole {d:g} cm leaves less than one cell of clay around it "
                    f"(the body is {across[0]:g} x {across[1]:g} cm across the hole)")
    elif g.kind == "l_shape":
        if g.cut is not None:
            cut = cube_counts(g.cut, h)
            if cut is None:
                return (f"geometry.cut {_triple(g.cut)} cm is not a whole number of cells of "
                        f"cell_size {h:g} cm along each axis")
            over = [a for a, k, m in zip("xyz", cut, n) if k > m]
            if over:
                return (f"geometry.cut {_triple(g.cut)} cm is larger than the body "
                        f"({_triple(c.size)} cm) along {', '.join(over)}")
        else:
            small = [a for a, m in zip("xy", n) if m < 2]
            if small:
                return (f"geometry.kind 'l_shape' with the default cut needs two cells along "
                        f"x and y; the body has one along {', '.join(small)} (give geometry.cut)")
        full = [a for a, k, m in zip("xyz", _cut_cells(g, n, h), n) if k == m]
        if len(full) >= 2:
            return (f"geometry.cut spans the body along {' and '.join(full)}: what is left is a "
                    "box, not an L; make the cut smaller along one of them")
    return ""


def _triple(v) -> str:
    return " x ".join(f"{x:g}" for x in v)


def _floor_cells(g, h) -> int:
    return max(1, int(round((g.floor if g.floor is not None else g.wall) / h)))


def _hole(g, across) -> float:
    return g.hole if g.hole is not None else 0.5 * min(across)


def _cut_cells(g, n, h) -> tuple[int, int, int]:
    if g.cut is None:
        return n[0] // 2, n[1] // 2, n[2]
    return cube_counts(g.cut, h)


# --- shapes ------------------------------------------------------------------------------

def _centres(m: int) -> np.ndarray:
    return np.arange(m) + 0.5


def _ellipse(n, half_x, half_y, h) -> np.ndarray:
    """(nx, ny): cubes whose centre lies inside the ellipse with these half-axes [cm],
    centred in the box's x-y rectangle."""
    x = _centres(n[0]) * h - n[0] * h / 2
    y = _centres(n[1]) * h - n[1] * h / 2
    return (x[:, None] / half_x) ** 2 + (y[None, :] / half_y) ** 2 <= 1.0 + 1e-12


def _bowl_cavity(n, h, wall) -> np.ndarray:
    hx, hy = n[0] * h / 2 - wall, n[1] * h / 2 - wall
    if hx <= 0 or hy <= 0:
        return np.zeros(n[:2], dtype=bool)
    return _ellipse(n, hx, hy, h)


def shape_voxels(c: SceneConfig) -> np.ndarray:
    """The voxel array of a shape built from the scene's size (not 'voxels' or 'mesh')."""
    g, h = c.geometry, c.cell_size
    n = cube_counts(c.size, h)
    if n is None:
        raise ConfigError(f"size {_triple(c.size)} cm is not a whole number of cells of {h:g} cm")
    v = np.ones(n, dtype=bool)
    if g.kind == "box":
        return v
    if g.kind in ("cylinder", "bowl"):
        v &= _ellipse(n, n[0] * h / 2, n[1] * h / 2, h)[:, :, None]
        if g.kind == "bowl":
            v[:, :, _floor_cells(g, h):] &= ~_bowl_cavity(n, h, g.wall)[:, :, None]
        return v
    if g.kind == "brick_with_hole":
        axis = "xyz".index(g.hole_axis)
        b, c_ = [a for a in range(3) if a != axis]
        d = _hole(g, [n[b] * h, n[c_] * h])
        u = _centres(n[b]) * h - n[b] * h / 2
        w = _centres(n[c_]) * h - n[c_] * h / 2
        disc = u[:, None] ** 2 + w[None, :] ** 2 <= (d / 2) ** 2 + 1e-12
        v &= ~np.expand_dims(disc, axis)
        return v
    if g.kind == "l_shape":
        cx, cy, cz = _cut_cells(g, n, h)
        v[n[0] - cx:, n[1] - cy:, n[2] - cz:] = False
        return v
    raise ConfigError(f"geometry.kind '{g.kind}' is not a shape built from size")


# --- files -------------------------------------------------------------------------------

def read_voxel_file(path) -> np.ndarray:
    """A ``.npy`` boolean array (0/1 integers are taken too), 3-D; ConfigError otherwise."""
    path = Path(path)
    try:
        head = np.load(path, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise ConfigError(f"geometry.file {path.name}: not a numpy .npy array ({_first(exc)})") from None
    if head.ndim != 3:
        raise ConfigError(f"geometry.file {path.name}: needs a 3-D array (x, y, z), got shape "
                          f"{tuple(head.shape)}")
    if head.size > MAX_VOXELS:
        raise ConfigError(f"geometry.file {path.name}: {head.size:,} voxels; at most "
                          f"{MAX_VOXELS:,} are read")
    if head.dtype.kind not in "bui":
        raise ConfigError(f"geometry.file {path.name}: needs a boolean array, got dtype {head.dtype}")
    a = np.array(head)
    if a.dtype.kind != "b":
        if not np.isin(a, (0, 1)).all():
            raise ConfigError(f"geometry.file {path.name}: an integer array must hold only 0 and 1")
        a = a.astype(bool)
    return a


def _first(exc) -> str:
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


def read_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float, triangles (T, 3) int) of a closed mesh file (STL, OBJ, PLY),
    read with trimesh; ConfigError when trimesh is missing or the mesh is not closed."""
    path = Path(path)
    try:
        import trimesh
    except ImportError:
        raise ConfigError(f"geometry.kind 'mesh' reads {path.suffix} files with trimesh, which is "
                          "not installed: pip install 'tacrack[mesh]' (or save the body as a "
                          "voxel array, kind 'voxels')") from None
    if path.stat().st_size > MAX_MESH_BYTES:
        raise ConfigError(f"geometry.file {path.name} is larger than {MAX_MESH_BYTES >> 20} MiB")
    try:
        mesh = trimesh.load(str(path), force="mesh", process=True)
    except Exception as exc:  # noqa: BLE001 - any reader failure is one line
        raise ConfigError(f"geometry.file {path.name}: cannot read the mesh ({_first(exc)})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ConfigError(f"geometry.file {path.name}: no triangles in it")
    if not mesh.is_watertight:
        raise ConfigError(f"geometry.file {path.name}: the mesh is not closed (watertight): "
                          "its inside is undefined")
    v = np.asarray(mesh.vertices, dtype=np.float64)
    if not np.isfinite(v).all():
        raise ConfigError(f"geometry.file {path.name}: non-finite vertex coordinates")
    return v, np.asarray(mesh.faces, dtype=np.int64)


def voxelise(vertices, triangles, cell_size: float) -> np.ndarray:
    """Voxels of a closed triangle mesh: the mesh is moved so its bounding box starts at
    the origin; cube (i, j, k) is clay where its centre is inside (odd number of mesh
    crossings below it on the vertical line through it). Empty bottom layers are dropped,
    so the body rests on the table. Plain numpy."""
    x = np.asarray(vertices, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    if x.ndim != 2 or x.shape[1] != 3 or tri.ndim != 2 or tri.shape[1] != 3 or len(tri) == 0:
        raise ConfigError("a mesh needs (V, 3) vertices and (T, 3) triangles")
    h = float(cell_size)
    x = (x - x.min(axis=0)) / h  # in cells
    ext = x.max(axis=0)
    n = np.maximum(1, np.ceil(ext - 1e-9).astype(np.int64))
    if int(np.prod(n)) > MAX_VOXELS:
        raise ConfigError(f"the mesh is {_triple(ext * h)} cm: {int(np.prod(n)):,} cells of "
                          f"{h:g} cm; at most {MAX_VOXELS:,} (a larger cell_size, or geometry.scale)")
    p = x[tri]  # (T, 3, 3)
    a, b, c = p[:, 0], p[:, 1], p[:, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    keep = np.abs(area) > 1e-14
    a, b, c, area = a[keep], b[keep], c[keep], area[keep]
    flips = np.zeros((n[0], n[1], n[2] + 1), dtype=np.int64)
    lo = np.minimum(np.minimum(a, b), c)
    hi = np.maximum(np.maximum(a, b), c)
    # columns (i, j) whose sampling line x = i + 0.5 + tie, y = j + 0.5 + tie may cross a triangle
    i0 = np.clip(np.ceil(lo[:, 0] - 0.5 - _TIE[0]), 0, n[0]).astype(np.int64)
    i1 = np.clip(np.floor(hi[:, 0] - 0.5 - _TIE[0]), -1, n[0] - 1).astype(np.int64)
    j0 = np.clip(np.ceil(lo[:, 1] - 0.5 - _TIE[1]), 0, n[1]).astype(np.int64)
    j1 = np.clip(np.floor(hi[:, 1] - 0.5 - _TIE[1]), -1, n[1] - 1).astype(np.int64)
    ni, nj = np.maximum(i1 - i0 + 1, 0), np.maximum(j1 - j0 + 1, 0)
    count = ni * nj
    chunk = 1 << 20
    start = 0
    order = np.arange(len(a))
    while start < len(order):
        # triangles in batches whose candidate columns fit in memory
        csum = np.cumsum(count[start:])
        stop = start + max(1, int(np.searchsorted(csum, chunk, side="right")))
        sel = order[start:stop]
        reps = count[sel]
        t = np.repeat(sel, reps)
        if len(t):
            local = np.arange(len(t)) - np.repeat(np.cumsum(reps) - reps, reps)
            ii = i0[t] + local // nj[t]
            jj = j0[t] + local % nj[t]
            px, py = ii + 0.5 + _TIE[0], jj + 0.5 + _TIE[1]
            # barycentric coordinates of (px, py) in the projected triangle
            w_b = ((px - a[t, 0]) * (c[t, 1] - a[t, 1]) - (py - a[t, 1]) * (c[t, 0] - a[t, 0])) / area[t]
            w_c = ((b[t, 0] - a[t, 0]) * (py - a[t, 1]) - (b[t, 1] - a[t, 1]) * (px - a[t, 0])) / area[t]
            w_a = 1.0 - w_b - w_c
            inside = (w_a >= 0) & (w_b >= 0) & (w_c >= 0)
            t, ii, jj = t[inside], ii[inside], jj[inside]
            z = w_a[inside] * a[t, 2] + w_b[inside] * b[t, 2] + w_c[inside] * c[t, 2]
            # the crossing at z flips inside/outside for every centre k + 0.5 above it
            k = np.clip(np.ceil(z - 0.5), 0, n[2]).astype(np.int64)
            np.add.at(flips, (ii, jj, k), 1)
        start = stop
    v = (np.cumsum(flips, axis=2)[:, :, :-1] % 2).astype(bool)
    return _trim(v, keep_bottom=False)


def _trim(v: np.ndarray, *, keep_bottom: bool) -> np.ndarray:
    """Cut empty margins: along x and y, above the body, and (unless ``keep_bottom``)
    below it."""
    if not v.any():
        return v
    idx = [np.flatnonzero(v.any(axis=tuple(b for b in range(3) if b != a))) for a in range(3)]
    z0 = 0 if keep_bottom else idx[2][0]
    return v[idx[0][0]:idx[0][-1] + 1, idx[1][0]:idx[1][-1] + 1, z0:idx[2][-1] + 1]


# --- the body ----------------------------------------------------------------------------

def face_pieces(v: np.ndarray) -> int:
    """Pieces of the filled voxels, joined through shared faces."""
    idx = -np.ones(v.shape, dtype=np.int64)
    cells = np.flatnonzero(v.ravel())
    idx.ravel()[cells] = np.arange(len(cells))
    pairs = []
    for axis in range(3):
        a = [slice(None)] * 3
        b = [slice(None)] * 3
        a[axis], b[axis] = slice(None, -1), slice(1, None)
        both = v[tuple(a)] & v[tuple(b)]
        pairs.append(np.stack([idx[tuple(a)][both], idx[tuple(b)][both]], axis=1))
    e = np.concatenate(pairs) if pairs else np.zeros((0, 2), dtype=np.int64)
    lab = fragments(len(cells), e, np.ones(len(e), dtype=bool))
    return int(len(np.unique(lab)))


def check_body(v: np.ndarray, what: str) -> np.ndarray:
    """Refuse (ConfigError, one line) an empty body, one that does not touch the table
    (layer k = 0 empty) and one that is not a single face-connected piece."""
    if v.ndim != 3:
        raise ConfigError(f"{what}: needs a 3-D voxel array, got shape {v.shape}")
    if not v.any():
        raise ConfigError(f"{what}: the body is empty (no cell is filled)")
    if not v[:, :, 0].any():
        k = int(np.flatnonzero(v.any(axis=(0, 1)))[0])
        raise ConfigError(f"{what}: the body does not touch the table (z = 0): its lowest "
                          f"filled layer is z index {k} (drop the empty layers below it)")
    pieces = face_pieces(v)
    if pieces > 1:
        raise ConfigError(f"{what}: the body falls apart into {pieces} pieces (cells joined "
                          "through faces); a body must be one piece")
    return v


def body_voxels(config: SceneConfig, out_dir=None) -> np.ndarray:
    """The checked voxel array of the scene's body (reads its file, if any)."""
    g = config.geometry
    if g.kind in FILE_KINDS:
        path = locate(config, out_dir)
        v = _cached(path, config)
        return check_body(v, f"geometry.file {g.file}")
    if g.kind == "box":
        return shape_voxels(config)  # one piece on the table by construction
    return check_body(shape_voxels(config), f"geometry.kind '{g.kind}'")


_CACHE: dict = {}


def _cached(path: Path, config: SceneConfig) -> np.ndarray:
    """A file's voxels, read (or voxelised) once per file version and cell size."""
    st = path.stat()
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size, config.geometry, config.cell_size)
    if key not in _CACHE:
        if config.geometry.kind == "voxels":
            v = _trim(read_voxel_file(path), keep_bottom=True)
        else:
            vert, tri = read_mesh(path)
            v = voxelise(vert * config.geometry.scale, tri, config.cell_size)
        _CACHE.clear()  # one body at a time is plenty
        _CACHE[key] = v
    return _CACHE[key]


def voxel_counts(v: np.ndarray) -> dict[str, int]:
    """Nodes, springs and tets of the lattice of voxels ``v``, without building it."""
    p = np.pad(v, 1)
    # a node (corner) is used if one of its 8 cubes is filled; a cube edge if one of its 4;
    # a face (one diagonal spring each) if one of its 2
    corner = np.zeros(np.array(v.shape) + 1, dtype=bool)
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                corner |= p[dx:dx + v.shape[0] + 1, dy:dy + v.shape[1] + 1, dz:dz + v.shape[2] + 1]
    springs = 0
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        # edges along axis: cube-index range along axis, corner range along the others
        e = np.zeros([v.shape[a] if a == axis else v.shape[a] + 1 for a in range(3)], dtype=bool)
        for d1 in (0, 1):
            for d2 in (0, 1):
                s = [slice(1, v.shape[a] + 1) for a in range(3)]
                s[others[0]] = slice(d1, d1 + v.shape[others[0]] + 1)
                s[others[1]] = slice(d2, d2 + v.shape[others[1]] + 1)
                e |= p[tuple(s)]
        springs += int(e.sum())
        # faces normal to axis: cube ranges along the others, corner range along axis
        f = np.zeros([v.shape[a] + 1 if a == axis else v.shape[a] for a in range(3)], dtype=bool)
        for d in (0, 1):
            s = [slice(1, v.shape[a] + 1) for a in range(3)]
            s[axis] = slice(d, d + v.shape[axis] + 1)
            f |= p[tuple(s)]
        springs += int(f.sum())
    return {"nodes": int(corner.sum()), "springs": springs, "tets": 5 * int(v.sum())}


def counts(config: SceneConfig) -> dict[str, int]:
    """Nodes, springs and tets of the scene's body (``config.lattice_counts`` for shapes
    other than a box)."""
    return voxel_counts(body_voxels(config))


def resolved(config: SceneConfig, v: np.ndarray) -> SceneConfig:
    """The scene as the run saves it: a file's body gets its real bounding size."""
    if config.geometry.kind not in FILE_KINDS:
        return config
    size = tuple(float(s) * config.cell_size for s in v.shape)
    return dataclasses.replace(config, size=size).validate() if size != tuple(config.size) else config


def build_body(config: SceneConfig, out_dir=None) -> tuple[Lattice, SceneConfig]:
    """(lattice, the scene as run): the body's lattice; with ``out_dir`` a geometry file
    is copied into it, so the run's folder holds everything the run needs."""
    v = body_voxels(config, out_dir)
    if config.geometry.kind in FILE_KINDS and out_dir is not None:
        src = locate(config, out_dir)
        dst = Path(out_dir) / config.geometry.file
        os.makedirs(out_dir, exist_ok=True)
        if not dst.exists() or not os.path.samefile(src, dst):
            shutil.copyfile(src, dst)
    lattice = build_voxels(v, config.cell_size, density=config.clay.density)
    if config.geometry.jitter > 0:
        lattice = jittered(lattice, config.geometry.jitter, config.seed)
    return lattice, resolved(config, v)
