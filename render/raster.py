"""Headless triangle rasteriser in Taichi: visibility buffer, shading, supersampling.

The renderer knows meshes only: vertices, triangles, one colour per triangle.

Passes (each one module-level kernel over ndarrays, so it compiles once and
takes any image or mesh size):

1. ``_raster``: one parallel loop over triangles. Each triangle visits the
   samples inside its bounding box, tests them with edge functions and does an
   ``atomic_min`` on an int64 key = (float32 depth bits << 32) | triangle id.
   Depth is positive, so its bits order like the floats; the minimum does not
   depend on the order threads arrive in, so the image is deterministic, and
   equal depths resolve to the lower triangle id.
2. The same kernel fills a shadow map (orthographic, along the light) and a
   top-down coverage map of the body for the contact darkening on the table.
3. ``_shade``: one loop over output pixels; each averages its ssaa x ssaa
   samples (Lambert key light with shadow-map PCF, hemispheric ambient times the
   contact darkening, a weak headlight fill, flat normals).

Arithmetic inside the kernels is float64 with exactly representable literals,
so the pixels do not depend on the caller's ``ti.init(default_fp=...)``.
Taichi is never initialised here: the caller does ``ti.init``.
"""

import numpy as np
import taichi as ti

from .camera import Camera

_EMPTY = np.int64(np.iinfo(np.int64).max)
_MAX_TRIANGLES = 2**31 - 1


@ti.func
def _edge(ia: ti.i32, ib: ti.i32, xa: ti.f64, ya: ti.f64, xb: ti.f64, yb: ti.f64,
          px: ti.f64, py: ti.f64) -> ti.f64:
    # Evaluate every edge from its lower vertex id to its higher one and flip the
    # sign after: two triangles sharing an edge then get bit-identical opposite
    # values, so no sample on a shared edge falls through a crack.
    sign = 1.0
    lx, ly, hx, hy = xa, ya, xb, yb
    if ia > ib:
        sign = -1.0
        lx, ly, hx, hy = xb, yb, xa, ya
    return sign * ((hx - lx) * (py - ly) - (hy - ly) * (px - lx))


@ti.kernel
def _clear(keys: ti.types.ndarray(dtype=ti.i64, ndim=2), empty: ti.i64):
    for j, i in keys:
        keys[j, i] = empty


@ti.kernel
def _raster(vert: ti.types.ndarray(dtype=ti.f64, ndim=2),
            tris: ti.types.ndarray(dtype=ti.i32, ndim=2),
            enabled: ti.types.ndarray(dtype=ti.i32, ndim=1),
            keys: ti.types.ndarray(dtype=ti.i64, ndim=2),
            perspective: ti.i32):
    """vert (V, 3): sample-space x, y and q; q = 1/depth (perspective) or depth
    (orthographic); q <= 0 marks a vertex behind the near plane."""
    height = keys.shape[0]
    width = keys.shape[1]
    for t in range(tris.shape[0]):
        if enabled[t] != 0:
            i0, i1, i2 = tris[t, 0], tris[t, 1], tris[t, 2]
            x0, y0, q0 = vert[i0, 0], vert[i0, 1], vert[i0, 2]
            x1, y1, q1 = vert[i1, 0], vert[i1, 1], vert[i1, 2]
            x2, y2, q2 = vert[i2, 0], vert[i2, 1], vert[i2, 2]
            if q0 > 0.0 and q1 > 0.0 and q2 > 0.0:
                xmin = ti.max(ti.floor(ti.min(x0, x1, x2) - 0.5), 0.0)
                xmax = ti.min(ti.ceil(ti.max(x0, x1, x2) - 0.5), ti.cast(width - 1, ti.f64))
                ymin = ti.max(ti.floor(ti.min(y0, y1, y2) - 0.5), 0.0)
                ymax = ti.min(ti.ceil(ti.max(y0, y1, y2) - 0.5), ti.cast(height - 1, ti.f64))
                for py in range(ti.cast(ymin, ti.i32), ti.cast(ymax, ti.i32) + 1):
                    cy = ti.cast(py, ti.f64) + 0.5
                    for px in range(ti.cast(xmin, ti.i32), ti.cast(xmax, ti.i32) + 1):
                        cx = ti.cast(px, ti.f64) + 0.5
                        w0 = _edge(i1, i2, x1, y1, x2, y2, cx, cy)
                        w1 = _edge(i2, i0, x2, y2, x0, y0, cx, cy)
                        w2 = _edge(i0, i1, x0, y0, x1, y1, cx, cy)
                        s = w0 + w1 + w2
                        if s < 0.0:  # two-sided: accept either winding
                            w0, w1, w2, s = -w0, -w1, -w2, -s
                        if s > 0.0 and w0 >= 0.0 and w1 >= 0.0 and w2 >= 0.0:
                            q = (w0 * q0 + w1 * q1 + w2 * q2) / s
                            depth = q
                            if perspective != 0:
                                depth = 1.0 / q
                            zbits = ti.bit_cast(ti.cast(depth, ti.f32), ti.i32)
                            key = (ti.cast(zbits, ti.i64) << 32) | ti.cast(t, ti.i64)
                            ti.atomic_min(keys[py, px], key)


@ti.func
def _unpack_depth(key: ti.i64) -> ti.f64:
    return ti.cast(ti.bit_cast(ti.cast(key >> 32, ti.i32), ti.f32), ti.f64)


@ti.func
def _shadow_tap(smap: ti.template(), ix: ti.i32, iy: ti.i32, depth: ti.f64, empty: ti.i64) -> ti.f64:
    lit = 1.0
    if 0 <= ix < smap.shape[1] and 0 <= iy < smap.shape[0]:
        key = smap[iy, ix]
        if key != empty:
            if depth > _unpack_depth(key):
                lit = 0.0
    return lit


@ti.kernel
def _shade(keys: ti.types.ndarray(dtype=ti.i64, ndim=2),
           tri_color: ti.types.ndarray(dtype=ti.f64, ndim=2),
           tri_normal: ti.types.ndarray(dtype=ti.f64, ndim=2),
           prm: ti.types.ndarray(dtype=ti.f64, ndim=1),
           smap: ti.types.ndarray(dtype=ti.i64, ndim=2),
           amap: ti.types.ndarray(dtype=ti.f64, ndim=2),
           rgb: ti.types.ndarray(dtype=ti.u8, ndim=3),
           depth_out: ti.types.ndarray(dtype=ti.f32, ndim=2),
           ssaa: ti.i32, empty: ti.i64, inf: ti.f64):
    """prm layout (float64):
    0-2 eye, 3-5 right, 6-8 up, 9-11 forward, 12 focal [samples],
    13-15 light direction (unit, towards the light), 16 key strength, 17 ambient,
    18 fill (headlight) strength, 19-21 background rgb,
    22 shadow on, 23-25 light-space u, 26-28 light-space v, 29 u0, 30 v0,
    31 shadow texel, 32 shadow depth offset, 33 bias [texels], 34 PCF step [texels],
    35 contact on, 36 x0, 37 y0, 38 contact texel, 39 ground z, 40 falloff height,
    41 contact strength."""
    hs = ti.cast(keys.shape[0], ti.f64)
    ws = ti.cast(keys.shape[1], ti.f64)
    inv_n = 1.0 / ti.cast(ssaa * ssaa, ti.f64)
    for j, i in depth_out:
        acc = ti.Vector([0.0, 0.0, 0.0], dt=ti.f64)
        dmin = inf
        for sy in range(ssaa):
            for sx in range(ssaa):
                jy = j * ssaa + sy
                ix = i * ssaa + sx
                key = keys[jy, ix]
                c = ti.Vector([prm[19], prm[20], prm[21]], dt=ti.f64)
                if key != empty:
                    t = ti.cast(key - ((key >> 32) << 32), ti.i32)
                    z = _unpack_depth(key)
                    dmin = ti.min(dmin, z)
                    eye = ti.Vector([prm[0], prm[1], prm[2]], dt=ti.f64)
                    right = ti.Vector([prm[3], prm[4], prm[5]], dt=ti.f64)
                    up = ti.Vector([prm[6], prm[7], prm[8]], dt=ti.f64)
                    fwd = ti.Vector([prm[9], prm[10], prm[11]], dt=ti.f64)
                    nx = (ti.cast(ix, ti.f64) + 0.5 - 0.5 * ws) / prm[12]
                    ny = (0.5 * hs - ti.cast(jy, ti.f64) - 0.5) / prm[12]
                    p = eye + z * (fwd + nx * right + ny * up)
                    n = ti.Vector([tri_normal[t, 0], tri_normal[t, 1], tri_normal[t, 2]], dt=ti.f64)
                    view = eye - p
                    view = view / ti.max(view.norm(), 1e-30)
                    if n.dot(view) < 0.0:
                        n = -n
                    ldir = ti.Vector([prm[13], prm[14], prm[15]], dt=ti.f64)
                    ndl = n.dot(ldir)
                    lit = 0.0
                    if ndl > 0.0:
                        lit = 1.0
                        if prm[22] > 0.0:
                            lu = ti.Vector([prm[23], prm[24], prm[25]], dt=ti.f64)
                            lv = ti.Vector([prm[26], prm[27], prm[28]], dt=ti.f64)
                            tex = prm[31]
                            fu = (p.dot(lu) - prm[29]) / tex
                            fv = (p.dot(lv) - prm[30]) / tex
                            tan_t = ti.min(ti.sqrt(ti.max(1.0 - ndl * ndl, 0.0)) / ndl, 4.0)
                            cu = ti.cast(ti.floor(fu), ti.i32)
                            cv = ti.cast(ti.floor(fv), ti.i32)
                            st = ti.cast(prm[34], ti.i32)
                            # slope-scaled bias: a tap 2*st texels away on a tilted face
                            # sees the face's own depth shifted by that distance * tan
                            d = prm[32] - p.dot(ldir) - tex * (prm[33] + (2.0 * st + 1.0) * tan_t)
                            # corners first; only a penumbra sample pays for the 5x5 grid
                            c4 = (_shadow_tap(smap, cu - 2 * st, cv - 2 * st, d, empty)
                                  + _shadow_tap(smap, cu + 2 * st, cv - 2 * st, d, empty)
                                  + _shadow_tap(smap, cu - 2 * st, cv + 2 * st, d, empty)
                                  + _shadow_tap(smap, cu + 2 * st, cv + 2 * st, d, empty))
                            if c4 == 0.0 or c4 == 4.0:
                                lit = c4 * 0.25
                            else:
                                tot = 0.0
                                for a in range(-2, 3):
                                    for b in range(-2, 3):
                                        tot += _shadow_tap(smap, cu + a * st, cv + b * st, d, empty)
                                lit = tot / 25.0
                    occl = 1.0
                    if prm[35] > 0.0:
                        ax = ti.cast(ti.floor((p[0] - prm[36]) / prm[38]), ti.i32)
                        ay = ti.cast(ti.floor((p[1] - prm[37]) / prm[38]), ti.i32)
                        if 0 <= ax < amap.shape[1] and 0 <= ay < amap.shape[0]:
                            h = ti.max(p[2] - prm[39], 0.0)
                            fall = ti.max(1.0 - h / prm[40], 0.0)
                            occl = 1.0 - prm[41] * amap[ay, ax] * fall * fall
                    sky = 0.75 + 0.25 * n[2]
                    shade = (prm[17] * sky * occl + prm[16] * ndl * lit * (0.5 + 0.5 * occl)
                             + prm[18] * ti.max(n.dot(view), 0.0) * occl)
                    c = ti.Vector([tri_color[t, 0], tri_color[t, 1], tri_color[t, 2]], dt=ti.f64) * shade
                acc += c
        acc *= inv_n
        for k in ti.static(range(3)):
            rgb[j, i, k] = ti.cast(ti.floor(ti.min(ti.max(acc[k], 0.0), 1.0) * 255.0 + 0.5), ti.u8)
        depth_out[j, i] = ti.cast(dmin, ti.f32)


_scratch: dict = {}


def _buffer(name: str, shape: tuple, dtype) -> np.ndarray:
    """Reusable numpy scratch buffer (not a Taichi field): frames of one size share it."""
    buf = _scratch.get(name)
    if buf is None or buf.shape != shape or buf.dtype != dtype:
        buf = np.empty(shape, dtype=dtype)
        _scratch[name] = buf
    return buf


def _face_normals(v: np.ndarray, tris: np.ndarray) -> np.ndarray:
    a, b, c = v[tris[:, 0]], v[tris[:, 1]], v[tris[:, 2]]
    n = np.cross(b - a, c - a)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    out = np.zeros_like(n)
    ok = length[:, 0] > 0
    out[ok] = n[ok] / length[ok]
    out[~ok] = (0.0, 0.0, 1.0)
    return out


def _ortho_basis(ldir: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(ldir[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(ldir, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(ldir, u)


def _box_blur(a: np.ndarray, r: int, axis: int) -> np.ndarray:
    if r <= 0:
        return a
    pad = [(0, 0), (0, 0)]
    pad[axis] = (r + 1, r)
    c = np.cumsum(np.pad(a, pad), axis=axis)
    n = a.shape[axis]
    hi = np.take(c, np.arange(2 * r + 1, 2 * r + 1 + n), axis=axis)
    lo = np.take(c, np.arange(0, n), axis=axis)
    return (hi - lo) / (2 * r + 1)


def render_mesh(vertices, triangles, face_colors, camera: Camera, *,
                light_dir=(-0.45, -0.6, 1.0), ambient: float = 0.38, key: float = 0.62,
                fill: float = 0.12, ssaa: int = 2, background=(0.93, 0.94, 0.96),
                shadows: bool = True, shadow_resolution: int = 1024, shadow_softness: float = 1.5,
                ground_z: float | None = None, contact_strength: float = 0.55,
                contact_radius: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Render a triangle mesh; returns (rgb uint8 (H, W, 3), depth float32 (H, W)).

    vertices (V, 3) float; triangles (T, 3) int; face_colors (T, 3) float in [0, 1]
    (display values, one per triangle). ``light_dir`` points towards the key light
    (normalised here). Shading = colour * (ambient * sky * contact + key * max(n.l, 0)
    * shadow + fill * max(n.v, 0)), with flat, two-sided normals. ``ssaa`` x ``ssaa``
    samples per pixel are averaged. ``depth`` is the nearest sample's view depth per
    pixel, +inf on background.

    ``ground_z``: height of the table top. Triangles with a vertex above it cast the
    key-light shadow and the contact darkening; the darkening falls on points within
    ``contact_radius`` (default: 12 % of the body's horizontal size) of the body's
    footprint and fades with height above the table over the same distance. Without
    ``ground_z`` every triangle casts a shadow and there is no contact darkening.
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    tris = np.ascontiguousarray(triangles, dtype=np.int32).reshape(-1, 3)
    colors = np.ascontiguousarray(face_colors, dtype=np.float64).reshape(-1, 3)
    if len(colors) != len(tris):
        raise ValueError(f"need one colour per triangle: {len(colors)} colours, {len(tris)} triangles")
    if len(tris) > _MAX_TRIANGLES:
        raise ValueError("too many triangles for 32-bit ids")
    if len(tris) and (tris.min() < 0 or tris.max() >= len(v)):
        raise ValueError("triangle index out of range")
    ssaa = int(ssaa)
    if ssaa < 1:
        raise ValueError(f"ssaa must be >= 1, got {ssaa}")
    W, H = camera.width, camera.height
    Ws, Hs = W * ssaa, H * ssaa
    ldir = np.asarray(light_dir, dtype=np.float64)
    ldir = ldir / np.linalg.norm(ldir)

    # camera pass: project vertices (numpy), then rasterise
    right, up, fwd = camera.basis()
    rel = v - np.asarray(camera.eye, float)
    z = rel @ fwd
    f = camera.focal_px(ssaa)
    proj = np.empty((len(v), 3), dtype=np.float64)
    front = z > camera.near
    zs = np.where(front, z, 1.0)
    proj[:, 0] = 0.5 * Ws + f * (rel @ right) / zs
    proj[:, 1] = 0.5 * Hs - f * (rel @ up) / zs
    proj[:, 2] = np.where(front, 1.0 / zs, -1.0)
    keys = _buffer("keys", (Hs, Ws), np.int64)
    all_on = np.ones(len(tris), dtype=np.int32)
    _clear(keys, _EMPTY)
    if len(tris):
        _raster(proj, tris, all_on, keys, 1)

    prm = np.zeros(42, dtype=np.float64)
    prm[0:3], prm[3:6], prm[6:9], prm[9:12], prm[12] = camera.eye, right, up, fwd, f
    prm[13:16], prm[16], prm[17], prm[18] = ldir, key, ambient, fill
    prm[19:22] = background

    if ground_z is not None and len(tris):
        casts = (v[tris, 2].max(axis=1) > ground_z + 1e-9 * (1.0 + abs(ground_z))).astype(np.int32)
    else:
        casts = all_on
    caster_nodes = np.unique(tris[casts != 0]) if len(tris) else np.zeros(0, np.int32)

    smap = np.full((1, 1), _EMPTY, dtype=np.int64)
    if shadows and len(caster_nodes):
        lu, lv = _ortho_basis(ldir)
        cu, cv = v[caster_nodes] @ lu, v[caster_nodes] @ lv
        extent = max(cu.max() - cu.min(), cv.max() - cv.min(), 1e-9)
        res = int(shadow_resolution)
        pad = 4 + 4 * int(np.ceil(shadow_softness))
        tex = extent / (res - 2 * pad)
        u0, v0 = cu.min() - pad * tex, cv.min() - pad * tex
        offset = float((v[caster_nodes] @ ldir).max()) + 2.0 * tex
        sproj = np.empty((len(v), 3), dtype=np.float64)
        sproj[:, 0] = (v @ lu - u0) / tex
        sproj[:, 1] = (v @ lv - v0) / tex
        sproj[:, 2] = offset - v @ ldir
        smap = _buffer("smap", (res, res), np.int64)
        _clear(smap, _EMPTY)
        _raster(sproj, tris, casts, smap, 0)
        prm[22] = 1.0
        prm[23:26], prm[26:29], prm[29], prm[30] = lu, lv, u0, v0
        prm[31], prm[32], prm[33], prm[34] = tex, offset, 1.5, max(1.0, round(shadow_softness))

    amap = np.zeros((1, 1), dtype=np.float64)
    if ground_z is not None and contact_strength > 0 and len(caster_nodes):
        cxy = v[caster_nodes, :2]
        lo, hi = cxy.min(axis=0), cxy.max(axis=0)
        size = float(max((hi - lo).max(), 1e-9))
        radius = 0.12 * size if contact_radius is None else float(contact_radius)
        res = 256
        tex = (size + 4.0 * radius) / res
        x0, y0 = lo - 2.0 * radius - tex
        aw = int(np.ceil((hi[0] - lo[0] + 4 * radius) / tex)) + 3
        ah = int(np.ceil((hi[1] - lo[1] + 4 * radius) / tex)) + 3
        aproj = np.empty((len(v), 3), dtype=np.float64)
        aproj[:, 0] = (v[:, 0] - x0) / tex
        aproj[:, 1] = (v[:, 1] - y0) / tex
        aproj[:, 2] = v[:, 2].max() + 1.0 - v[:, 2]
        akeys = _buffer("akeys", (ah, aw), np.int64)
        _clear(akeys, _EMPTY)
        _raster(aproj, tris, casts, akeys, 0)
        cover = (akeys != _EMPTY).astype(np.float64)
        r = max(1, int(round(0.5 * radius / tex)))
        for _ in range(2):  # two box passes: a tent filter of half-width ~radius
            cover = _box_blur(_box_blur(cover, r, 0), r, 1)
        amap = np.ascontiguousarray(cover)
        prm[35], prm[36], prm[37], prm[38] = 1.0, x0, y0, tex
        prm[39], prm[40], prm[41] = ground_z, max(radius, 1e-9), contact_strength

    rgb = np.empty((H, W, 3), dtype=np.uint8)
    depth = np.empty((H, W), dtype=np.float32)
    _shade(keys, colors if len(colors) else np.zeros((1, 3)), _face_normals(v, tris) if len(tris)
           else np.zeros((1, 3)), prm, smap, amap, rgb, depth, ssaa, _EMPTY, np.inf)
    return rgb, depth


def visibility(vertices, triangles, camera: Camera, *, ssaa: int = 1) -> np.ndarray:
    """Triangle id seen by each sample, int32 (H*ssaa, W*ssaa), -1 for none (for tests)."""
    v = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    tris = np.ascontiguousarray(triangles, dtype=np.int32).reshape(-1, 3)
    xy, z = camera.project(v, scale=ssaa)
    front = z > camera.near
    proj = np.stack([np.where(front, xy[:, 0], 0), np.where(front, xy[:, 1], 0),
                     np.where(front, 1.0 / np.where(front, z, 1.0), -1.0)], axis=1)
    keys = np.empty((camera.height * ssaa, camera.width * ssaa), dtype=np.int64)
    _clear(keys, _EMPTY)
    _raster(np.ascontiguousarray(proj), tris, np.ones(len(tris), np.int32), keys, 1)
    out = (keys & np.int64(0xFFFFFFFF)).astype(np.int32)
    out[keys == _EMPTY] = -1
    return out
