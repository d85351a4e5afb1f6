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

from dataclasses import dataclass

import numpy as np
import taichi as ti

from .camera import Camera

_EMPTY = np.int64(np.iinfo(np.int64).max)
_MAX_TRIANGLES = 2**31 - 1


@ti.func
def _edge_coeffs(ia, ib, xa: ti.f64, ya: ti.f64, xb: ti.f64, yb: ti.f64):
    # Edge function w(x, y) = a x + b y + c of the directed edge (ia -> ib), built
    # from its lower vertex id to its higher one and negated after (exact): two
    # triangles sharing an edge then evaluate bit-identical opposite values, so no
    # sample on a shared edge falls through a crack.
    sign = ti.f64(1.0)
    lx, ly, hx, hy = xa, ya, xb, yb
    if ia > ib:
        sign = ti.f64(-1.0)
        lx, ly, hx, hy = xb, yb, xa, ya
    a = -(hy - ly)
    b = hx - lx
    c = -(a * lx + b * ly)
    return ti.Vector([sign * a, sign * b, sign * c], dt=ti.f64)


@ti.kernel
def _raster(vert: ti.types.ndarray(dtype=ti.f64, ndim=2),
            tris: ti.types.ndarray(dtype=ti.i32, ndim=2),
            enabled: ti.types.ndarray(dtype=ti.i32, ndim=1),
            keys: ti.types.ndarray(dtype=ti.i64, ndim=1),
            width: ti.i32, height: ti.i32, perspective: ti.i32, cull: ti.i32):
    """vert (V, 3): sample-space x, y and q; q = 1/depth (perspective) or depth
    (orthographic); q <= 0 marks a vertex behind the near plane. cull != 0 drops
    triangles whose vertices run clockwise on screen (outward-oriented meshes:
    faces turned away from the camera). keys: (height * width,), row-major."""
    for t in range(tris.shape[0]):
        if enabled[t] != 0:
            i0, i1, i2 = tris[t, 0], tris[t, 1], tris[t, 2]
            x0, y0, q0 = vert[i0, 0], vert[i0, 1], vert[i0, 2]
            x1, y1, q1 = vert[i1, 0], vert[i1, 1], vert[i1, 2]
            x2, y2, q2 = vert[i2, 0], vert[i2, 1], vert[i2, 2]
            # rows grow downwards, so a counter-clockwise (front) face has area < 0;
            # cull = 1 drops area >= 0, cull = -1 drops area <= 0 (y-up maps)
            area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
            culled = (cull > 0 and area >= 0.0) or (cull < 0 and area <= 0.0)
            if q0 > 0.0 and q1 > 0.0 and q2 > 0.0 and area != 0.0 and not culled:
                e0 = _edge_coeffs(i1, i2, x1, y1, x2, y2)
                e1 = _edge_coeffs(i2, i0, x2, y2, x0, y0)
                e2 = _edge_coeffs(i0, i1, x0, y0, x1, y1)
                if area < 0.0:  # either winding covers its samples
                    e0, e1, e2 = -e0, -e1, -e2
                xmin = ti.max(ti.floor(ti.min(x0, x1, x2) - 0.5), 0.0)
                xmax = ti.min(ti.ceil(ti.max(x0, x1, x2) - 0.5), ti.cast(width - 1, ti.f64))
                ymin = ti.max(ti.floor(ti.min(y0, y1, y2) - 0.5), 0.0)
                ymax = ti.min(ti.ceil(ti.max(y0, y1, y2) - 0.5), ti.cast(height - 1, ti.f64))
                for py in range(ti.cast(ymin, ti.i32), ti.cast(ymax, ti.i32) + 1):
                    cy = ti.cast(py, ti.f64) + 0.5
                    r0 = e0[1] * cy + e0[2]
                    r1 = e1[1] * cy + e1[2]
                    r2 = e2[1] * cy + e2[2]
                    row = py * width
                    for px in range(ti.cast(xmin, ti.i32), ti.cast(xmax, ti.i32) + 1):
                        cx = ti.cast(px, ti.f64) + 0.5
                        w0 = e0[0] * cx + r0
                        w1 = e1[0] * cx + r1
                        w2 = e2[0] * cx + r2
                        if w0 >= 0.0 and w1 >= 0.0 and w2 >= 0.0:
                            s = w0 + w1 + w2
                            if s > 0.0:
                                q = (w0 * q0 + w1 * q1 + w2 * q2) / s
                                depth = q
                                if perspective != 0:
                                    depth = 1.0 / q
                                zbits = ti.bit_cast(ti.cast(depth, ti.f32), ti.i32)
                                key = (ti.cast(zbits, ti.i64) << 32) | ti.cast(t, ti.i64)
                                # a plain read skips the (slow) atomic for hidden samples;
                                # keys only decrease, and the atomic min decides every race
                                if key < keys[row + px]:
                                    ti.atomic_min(keys[row + px], key)


@ti.func
def _unpack_depth(key: ti.i64) -> ti.f64:
    return ti.cast(ti.bit_cast(ti.cast(key >> 32, ti.i32), ti.f32), ti.f64)


@ti.func
def _shadow_tap(smap: ti.template(), ix: ti.i32, iy: ti.i32, depth: ti.f64, empty: ti.i64) -> ti.f64:
    lit = ti.f64(1.0)
    if 0 <= ix < smap.shape[1] and 0 <= iy < smap.shape[0]:
        key = smap[iy, ix]
        if key != empty:
            if depth > _unpack_depth(key):
                lit = ti.f64(0.0)
    return lit


@ti.kernel
def _shade(keys: ti.types.ndarray(dtype=ti.i64, ndim=1),
           tri_color: ti.types.ndarray(dtype=ti.f64, ndim=2),
           tri_normal: ti.types.ndarray(dtype=ti.f64, ndim=2),
           prm: ti.types.ndarray(dtype=ti.f64, ndim=1),
           smap: ti.types.ndarray(dtype=ti.i64, ndim=2),
           amap: ti.types.ndarray(dtype=ti.f64, ndim=2),
           rgb: ti.types.ndarray(dtype=ti.u8, ndim=1),
           depth_out: ti.types.ndarray(dtype=ti.f32, ndim=1),
           width: ti.i32, height: ti.i32, ssaa: ti.template(), empty: ti.i64, inf: ti.f64,
           clear: ti.i32):
    """prm layout (float64):
    0-2 eye, 3-5 right, 6-8 up, 9-11 forward, 12 focal [samples],
    13-15 light direction (unit, towards the light), 16 key strength, 17 ambient,
    18 fill (headlight) strength, 19-21 background rgb,
    22 shadow on, 23-25 light-space u, 26-28 light-space v, 29 u0, 30 v0,
    31 shadow texel, 32 shadow depth offset, 33 bias [texels], 34 PCF step [texels],
    35 contact on, 36 x0, 37 y0, 38 contact texel, 39 ground z, 40 falloff height,
    41 contact strength, 42 ground plane on, 43-46 its x_min, x_max, y_min, y_max,
    47-49 its rgb, 50 its height.
    keys: (height*ssaa * width*ssaa,), rgb: (height * width * 3,), depth_out:
    (height * width,), all row-major (flat arrays index faster here than 2-D ones).
    ssaa is a template argument (one compiled kernel per value used, 1.5x faster).
    clear != 0 resets each key to empty after reading it, which leaves the buffer
    ready for the next frame at no extra pass over memory.

    Samples of one pixel that see the same triangle (or the ground) reuse the
    colour shaded at the first of them, as multisampling does: edges keep their
    ssaa x ssaa coverage, and the shading cost drops about ssaa^2 times."""
    ws_i = width * ssaa
    hs = ti.cast(height * ssaa, ti.f64)
    ws = ti.cast(ws_i, ti.f64)
    inv_n = 1.0 / ti.cast(ssaa * ssaa, ti.f64)
    # scalars loaded once, before the parallel loop (an ndarray read costs ns here)
    eye = ti.Vector([prm[0], prm[1], prm[2]], dt=ti.f64)
    right = ti.Vector([prm[3], prm[4], prm[5]], dt=ti.f64)
    up = ti.Vector([prm[6], prm[7], prm[8]], dt=ti.f64)
    fwd = ti.Vector([prm[9], prm[10], prm[11]], dt=ti.f64)
    inv_focal = 1.0 / prm[12]
    ldir = ti.Vector([prm[13], prm[14], prm[15]], dt=ti.f64)
    k_key, k_amb, k_fill = prm[16], prm[17], prm[18]
    bg = ti.Vector([prm[19], prm[20], prm[21]], dt=ti.f64)
    sh_on = prm[22]
    lu = ti.Vector([prm[23], prm[24], prm[25]], dt=ti.f64)
    lv = ti.Vector([prm[26], prm[27], prm[28]], dt=ti.f64)
    u0, v0, tex, soff, sbias = prm[29], prm[30], prm[31], prm[32], prm[33]
    inv_tex = 1.0 / tex
    st = ti.cast(prm[34], ti.i32)
    smap_h = ti.cast(smap.shape[0], ti.f64)
    smap_w = ti.cast(smap.shape[1], ti.f64)
    ao_on, ax0, ay0, atex = prm[35], prm[36], prm[37], prm[38]
    gz, fall_h, ao_k = prm[39], prm[40], prm[41]
    inv_atex = 1.0 / atex
    inv_fall = 1.0 / fall_h
    g_on = prm[42]
    gz_plane = prm[50]
    gx0, gx1, gy0, gy1 = prm[43], prm[44], prm[45], prm[46]
    gcol = ti.Vector([prm[47], prm[48], prm[49]], dt=ti.f64)
    inv_dz = 1.0 / (gz_plane - eye[2])
    for pix in range(width * height):
        j = pix // width
        i = pix - j * width
        acc = ti.Vector([0.0, 0.0, 0.0], dt=ti.f64)
        dmin = inf
        wmax = ti.f64(0.0)
        last_id = -3
        last_c = bg
        for sy in ti.static(range(ssaa)):  # unrolled: ssaa is a compile-time constant
            for sx in ti.static(range(ssaa)):
                jy = j * ssaa + sy
                ix = i * ssaa + sx
                key = keys[jy * ws_i + ix]
                if clear != 0:
                    keys[jy * ws_i + ix] = empty
                ray = (fwd + ((ti.cast(ix, ti.f64) + 0.5 - 0.5 * ws) * inv_focal) * right
                       + ((0.5 * hs - ti.cast(jy, ti.f64) - 0.5) * inv_focal) * up)
                z = inf
                base = bg
                n = ti.Vector([0.0, 0.0, 1.0], dt=ti.f64)
                sid = -1
                t = 0
                if key != empty:
                    t = ti.cast(key - ((key >> 32) << 32), ti.i32)
                    z = _unpack_depth(key)
                    sid = t
                wg = ti.f64(0.0)
                if g_on > 0.0:
                    # ground hit at depth zg = 1 / wg with wg = ray_z / (gz - eye_z) linear
                    # on screen; each test is multiplied through by wg > 0: no division
                    wg = ray[2] * inv_dz
                    if wg > 0.0 and wg * z > 1.0:
                        hx = eye[0] * wg + ray[0]  # hit point x times wg
                        hy = eye[1] * wg + ray[1]
                        if gx0 * wg <= hx <= gx1 * wg and gy0 * wg <= hy <= gy1 * wg:
                            sid = -2
                c = bg
                if sid >= 0:
                    dmin = ti.min(dmin, z)
                elif sid == -2:
                    wmax = ti.max(wmax, wg)
                if sid == last_id:
                    c = last_c
                elif sid != -1:
                    if sid >= 0:
                        base = ti.Vector([tri_color[t, 0], tri_color[t, 1], tri_color[t, 2]], dt=ti.f64)
                        n = ti.Vector([tri_normal[t, 0], tri_normal[t, 1], tri_normal[t, 2]], dt=ti.f64)
                    else:
                        base = gcol
                        z = 1.0 / wg
                    p = eye + z * ray
                    view = -ray / ray.norm()  # unit vector from p to the eye
                    if n.dot(view) < 0.0:  # two-sided lighting
                        n = -n
                    ndl = n.dot(ldir)
                    lit = ti.f64(0.0)
                    if ndl > 0.0:
                        lit = ti.f64(1.0)
                        if sh_on > 0.0:
                            fu = (p.dot(lu) - u0) * inv_tex
                            fv = (p.dot(lv) - v0) * inv_tex
                            # outside the map nothing casts: lit, no taps
                            if fu >= 0.0 and fv >= 0.0 and fu < smap_w and fv < smap_h:
                                tan_t = ti.min(ti.sqrt(ti.max(1.0 - ndl * ndl, 0.0)) / ndl, 4.0)
                                cu = ti.cast(ti.floor(fu), ti.i32)
                                cv = ti.cast(ti.floor(fv), ti.i32)
                                # slope-scaled bias: a tap 2*st texels away on a tilted face
                                # sees the face's own depth shifted by that distance * tan
                                d = soff - p.dot(ldir) - tex * (sbias + (2.0 * st + 1.0) * tan_t)
                                # corners first; only a penumbra sample pays for the 5x5 grid
                                c4 = (_shadow_tap(smap, cu - 2 * st, cv - 2 * st, d, empty)
                                      + _shadow_tap(smap, cu + 2 * st, cv - 2 * st, d, empty)
                                      + _shadow_tap(smap, cu - 2 * st, cv + 2 * st, d, empty)
                                      + _shadow_tap(smap, cu + 2 * st, cv + 2 * st, d, empty))
                                if c4 == 0.0 or c4 == 4.0:
                                    lit = c4 * 0.25
                                else:
                                    tot = ti.f64(0.0)
                                    for a in range(-2, 3):
                                        for b in range(-2, 3):
                                            tot += _shadow_tap(smap, cu + a * st, cv + b * st, d, empty)
                                    lit = tot / 25.0
                    occl = ti.f64(1.0)
                    if ao_on > 0.0:
                        ax = ti.cast(ti.floor((p[0] - ax0) * inv_atex), ti.i32)
                        ay = ti.cast(ti.floor((p[1] - ay0) * inv_atex), ti.i32)
                        if 0 <= ax < amap.shape[1] and 0 <= ay < amap.shape[0]:
                            h = ti.max(p[2] - gz, 0.0)
                            fall = ti.max(1.0 - h * inv_fall, 0.0)
                            occl = 1.0 - ao_k * amap[ay, ax] * fall * fall
                    sky = 0.75 + 0.25 * n[2]
                    shade = (k_amb * sky * occl + k_key * ndl * lit * (0.5 + 0.5 * occl)
                             + k_fill * ti.max(n.dot(view), 0.0) * occl)
                    c = base * shade
                last_id = sid
                last_c = c
                acc += c
        acc *= inv_n
        if wmax > 0.0:
            dmin = ti.min(dmin, 1.0 / wmax)
        for k in ti.static(range(3)):
            rgb[pix * 3 + k] = ti.cast(ti.floor(ti.min(ti.max(acc[k], 0.0), 1.0) * 255.0 + 0.5), ti.u8)
        depth_out[pix] = ti.cast(dmin, ti.f32)


@ti.kernel
def _normals(vert: ti.types.ndarray(dtype=ti.f64, ndim=2),
             tris: ti.types.ndarray(dtype=ti.i32, ndim=2),
             out: ti.types.ndarray(dtype=ti.f64, ndim=2)):
    """Unit face normals (counter-clockwise winding); +z for a degenerate triangle."""
    for t in range(tris.shape[0]):
        i0, i1, i2 = tris[t, 0], tris[t, 1], tris[t, 2]
        a = ti.Vector([vert[i0, 0], vert[i0, 1], vert[i0, 2]], dt=ti.f64)
        b = ti.Vector([vert[i1, 0], vert[i1, 1], vert[i1, 2]], dt=ti.f64)
        c = ti.Vector([vert[i2, 0], vert[i2, 1], vert[i2, 2]], dt=ti.f64)
        n = (b - a).cross(c - a)
        length = n.norm()
        if length > 0.0:
            n = n / length
        else:
            n = ti.Vector([0.0, 0.0, 1.0], dt=ti.f64)
        for k in ti.static(range(3)):
            out[t, k] = n[k]


_scratch: dict = {}
_clean: set = set()


def _buffer(name: str, shape: tuple, dtype) -> np.ndarray:
    """Reusable numpy scratch buffer (not a Taichi field): frames of one size share it."""
    buf = _scratch.get(name)
    if buf is None or buf.shape != shape or buf.dtype != dtype:
        buf = np.empty(shape, dtype=dtype)
        _scratch[name] = buf
        _clean.discard(name)
    return buf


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


@dataclass(frozen=True)
class Ground:
    """A horizontal table top drawn analytically (per sample, a ray-plane hit), so a
    large table costs no rasterisation. Limits may be infinite."""

    z: float = 0.0
    """height of the top"""
    x_min: float = -np.inf
    x_max: float = np.inf
    y_min: float = -np.inf
    y_max: float = np.inf
    color: tuple = (0.55, 0.42, 0.30)
    """display rgb in [0, 1]"""


def render_mesh(vertices, triangles, face_colors, camera: Camera, *,
                light_dir=(-0.45, -0.6, 1.0), ambient: float = 0.38, key: float = 0.62,
                fill: float = 0.12, ssaa: int = 2, background=(0.93, 0.94, 0.96),
                ground: Ground | None = None, ground_z: float | None = None,
                shadows: bool = True, shadow_resolution: int = 768, shadow_softness: float = 1.5,
                contact_strength: float = 0.55, contact_radius: float | None = None,
                cull_backfaces: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Render a triangle mesh; returns (rgb uint8 (H, W, 3), depth float32 (H, W)).

    vertices (V, 3) float; triangles (T, 3) int, counter-clockwise seen from outside
    (needed only for ``cull_backfaces``; pass False for open or unoriented meshes);
    face_colors (T, 3) float in [0, 1] (display values, one per triangle).
    ``light_dir`` points towards the key light (normalised here). Shading =
    colour * (ambient * sky * contact + key * max(n.l, 0) * shadow * (1+contact)/2
    + fill * max(n.v, 0) * contact), with flat, two-sided normals and sky = 0.75 +
    0.25 n_z. ``ssaa`` x ``ssaa`` samples per pixel are averaged. ``depth`` is
    the nearest sample's view depth per pixel, +inf on background.

    ``ground`` draws a table top (see Ground); ``ground_z`` (default ground.z)
    is the height above which triangles cast the key-light shadow (shadow map
    along the light, 5x5 PCF) and the contact darkening: a blurred top-down
    footprint of the body darkens points within ``contact_radius`` (default 12 %
    of the body's horizontal size) of it, fading with height above ground_z over
    the same distance. With neither, every triangle casts a shadow and there is
    no contact darkening.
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
    if ground_z is None and ground is not None:
        ground_z = float(ground.z)
    W, H = camera.width, camera.height
    Ws, Hs = W * ssaa, H * ssaa
    ldir = np.asarray(light_dir, dtype=np.float64)
    ldir = ldir / np.linalg.norm(ldir)

    # camera pass: project vertices (numpy), then rasterise
    right, up, fwd = camera.basis()
    f = camera.focal_px(ssaa)
    keys = _buffer("keys", (Hs, Ws), np.int64)
    if "keys" not in _clean:  # a new buffer, or a frame that did not finish
        keys.fill(_EMPTY)
    _clean.discard("keys")
    all_on = np.ones(len(tris), dtype=np.int32)
    if len(tris):
        _raster(_project(v, camera, ssaa), tris, all_on, keys.reshape(-1), Ws, Hs, 1,
                int(bool(cull_backfaces)))

    prm = np.zeros(51, dtype=np.float64)
    prm[[31, 38, 40]] = 1.0  # texel sizes and falloff of unused maps: keep reciprocals finite
    prm[0:3], prm[3:6], prm[6:9], prm[9:12], prm[12] = camera.eye, right, up, fwd, f
    prm[13:16], prm[16], prm[17], prm[18] = ldir, key, ambient, fill
    prm[19:22] = background
    if ground is not None:
        prm[42] = 1.0
        prm[43:47] = ground.x_min, ground.x_max, ground.y_min, ground.y_max
        prm[47:50] = ground.color
        prm[50] = ground.z
        if ground.z == camera.eye[2]:
            prm[42] = 0.0  # eye in the plane: the table top is seen edge-on

    if ground_z is not None and len(tris):
        above = v[:, 2] > ground_z + 1e-9 * (1.0 + abs(ground_z))
        casts = (above[tris[:, 0]] | above[tris[:, 1]] | above[tris[:, 2]]).astype(np.int32)
    else:
        casts = all_on
    mark = np.zeros(len(v), dtype=bool)
    mark[tris[casts != 0].ravel()] = True
    caster_nodes = np.flatnonzero(mark)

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
        smap.fill(_EMPTY)
        _raster(sproj, tris, casts, smap.reshape(-1), res, res, 0, -int(bool(cull_backfaces)))
        prm[22] = 1.0
        prm[23:26], prm[26:29], prm[29], prm[30] = lu, lv, u0, v0
        prm[31], prm[32], prm[33], prm[34] = tex, offset, 1.5, max(1.0, round(shadow_softness))

    amap = np.zeros((1, 1), dtype=np.float64)
    if ground_z is not None and contact_strength > 0 and len(caster_nodes):
        cxy = v[caster_nodes, :2]
        lo, hi = cxy.min(axis=0), cxy.max(axis=0)
        size = float(max((hi - lo).max(), 1e-9))
        radius = 0.12 * size if contact_radius is None else float(contact_radius)
        tex = (size + 4.0 * radius) / 256
        x0, y0 = lo - 2.0 * radius - tex
        aw = int(np.ceil((hi[0] - lo[0] + 4 * radius) / tex)) + 3
        ah = int(np.ceil((hi[1] - lo[1] + 4 * radius) / tex)) + 3
        aproj = np.empty((len(v), 3), dtype=np.float64)
        aproj[:, 0] = (v[:, 0] - x0) / tex
        aproj[:, 1] = (v[:, 1] - y0) / tex
        aproj[:, 2] = v[:, 2].max() + 1.0 - v[:, 2]
        akeys = _buffer("akeys", (ah, aw), np.int64)
        akeys.fill(_EMPTY)
        _raster(aproj, tris, casts, akeys.reshape(-1), aw, ah, 0, 0)
        cover = (akeys != _EMPTY).astype(np.float64)
        r = max(1, int(round(0.5 * radius / tex)))
        for _ in range(2):  # two box passes: a tent filter of half-width ~radius
            cover = _box_blur(_box_blur(cover, r, 0), r, 1)
        amap = np.ascontiguousarray(cover)
        prm[35], prm[36], prm[37], prm[38] = 1.0, x0, y0, tex
        prm[39], prm[40], prm[41] = ground_z, max(radius, 1e-9), contact_strength

    rgb = np.empty(H * W * 3, dtype=np.uint8)
    depth = np.empty(H * W, dtype=np.float32)
    normals = np.empty((max(len(tris), 1), 3), dtype=np.float64)
    normals[0] = (0.0, 0.0, 1.0)
    if len(tris):
        _normals(v, tris, normals)
    _shade(keys.reshape(-1), colors if len(colors) else np.zeros((1, 3)), normals, prm, smap, amap,
           rgb, depth, W, H, ssaa, _EMPTY, np.inf, 1)
    _clean.add("keys")
    return rgb.reshape(H, W, 3), depth.reshape(H, W)


def _project(v: np.ndarray, camera: Camera, ssaa: int) -> np.ndarray:
    """(V, 3) sample-space x, y and 1/depth; 1/depth = -1 behind the near plane."""
    xy, z = camera.project(v, scale=ssaa)
    front = z > camera.near
    proj = np.empty((len(v), 3), dtype=np.float64)
    proj[:, 0] = np.where(front, xy[:, 0], 0.0)
    proj[:, 1] = np.where(front, xy[:, 1], 0.0)
    proj[:, 2] = np.where(front, 1.0 / np.where(front, z, 1.0), -1.0)
    return proj


def visibility(vertices, triangles, camera: Camera, *, ssaa: int = 1,
               cull_backfaces: bool = False) -> np.ndarray:
    """Triangle id seen by each sample, int32 (H*ssaa, W*ssaa), -1 for none (for tests)."""
    v = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    tris = np.ascontiguousarray(triangles, dtype=np.int32).reshape(-1, 3)
    keys = np.full((camera.height * ssaa, camera.width * ssaa), _EMPTY, dtype=np.int64)
    _raster(_project(v, camera, ssaa), tris, np.ones(len(tris), np.int32), keys.reshape(-1),
            keys.shape[1], keys.shape[0], 1, int(bool(cull_backfaces)))
    out = (keys & np.int64(0xFFFFFFFF)).astype(np.int32)
    out[keys == _EMPTY] = -1
    return out
