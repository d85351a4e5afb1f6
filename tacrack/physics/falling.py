"""A broken-off piece falling as one rigid body onto the floor below the table (plain numpy).

The piece is its nodes (points with masses); it no longer cracks. It falls under gravity
(along -z), may hit the table and tumble over its edge, and comes to rest on the floor.
Units: cm, g, s. The table is a solid box: top at ``z_top``, sides at the finite ones of
``x_min``, ``x_max``, ``y_min``, ``y_max``, down to the floor, the plane ``z = z_floor``.

Contacts are penalty springs with dampers, one per touching point of the piece: a point
below the floor is pushed up; a point inside the table box is pushed out through the
nearest face (the top, or a side at a finite bound). Every touching point gets the same
springs, scaled by the piece's whole mass M: normal ``kn = M w_c^2``, damper
``cn = 2 zeta M w_c``, so a corner hit is as stiff as a flat one; ``zeta`` is set so that
a point hitting alone under the centre of mass bounces back with the restitution
(``_damping_ratio``: calibrated on this very scheme; other hits are stiffer and more
damped, so they bounce less; backward Euler's own damping caps the bounce near 0.69,
whatever the restitution asked). A damper only pushes: a point
whose force would pull lets go. Friction is Coulomb's, regularised by a tangential spring
(``kn / 2``) and the same damper to an anchor point on the face: the point sticks while
the tangential force is under ``friction`` times the normal force, and its anchor slides
with it otherwise, so a piece stops sliding and does not creep.

Integration: a fixed substep; the velocities (of the centre of mass, and the angular
momentum) by linearly implicit Euler with the contacts' springs and dampers (one 6 x 6
solve, ``_solve``: stable at any number of contacts), the positions then by the new
velocities; the orientation is a unit quaternion turned by the exact rotation of the
step's angular velocity and renormalised each step. Same input, bit-identical output (no
randomness, fixed step, fixed order of operations).

Only point contacts are seen: an edge of the table cutting a face of the piece between
its points is not (the points are the lattice's nodes, a cell apart).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

inf = math.inf

CONTACT_OMEGA_RAD_S = 2000.0
"""contact frequency w_c [rad/s]: a touching point's normal spring is M w_c^2 (M the
piece's mass); a piece resting on n points sinks g / (n w_c^2) (2.5e-4 cm / n), one
hitting at speed v on one point under its centre of mass sinks about v / w_c"""
STEP_OMEGA_DT = 0.3
"""largest w_c dt of the substep (see ``_substeps``)"""
TANGENT_STIFFNESS_RATIO = 0.5
"""tangential (friction) spring over the normal one"""
REST_HOLD_S = 0.1
"""how long [s] the piece must stay slow while touching to count as at rest"""
_INERTIA_REG = 1e-9
"""regulariser of the inertia tensor: this fraction of its trace on each axis, plus"""
_INERTIA_LENGTH = 1e-4
"""the piece's mass times this length [cm] squared (keeps a single point's or a line's
tensor invertible; a point has no lever, so its spin never matters)"""
_ZETA_MAX = 20.0
"""damping ratio at restitution 0 (its bounce is under 0.01)"""
_MAX_SETS = 8
"""most solves per substep while the contacts' active sets change"""
_on_step = None
"""a test's probe: when set, called after every substep as ``_on_step(time_s, com, vcom,
L, omega, R)``"""
_X, _Y, _Z = np.eye(3)
_FRAMES = np.array([np.eye(3),               # 0: no contact (unused)
                    [_Z, _X, _Y],            # 1: floor
                    [_Z, _X, _Y],            # 2: table top
                    [_X, _Y, _Z],            # 3: side at x_max
                    [-_X, _Y, _Z],           # 4: side at x_min
                    [_Y, _X, _Z],            # 5: side at y_max
                    [-_Y, _X, _Z]])          # 6: side at y_min
"""contact frame of each surface, by surface id: rows the outward normal, two tangents"""


@dataclass(frozen=True)
class Obstacles:
    """The table (a solid box from ``z_floor`` up to ``z_top``) and the floor [cm]."""

    z_top: float = 0.0
    """table top"""
    z_floor: float = -4.0
    """floor (an infinite plane), below the top"""
    x_min: float = -inf
    """table's bounds (each may be infinite; typically only ``x_max``, the edge, is not)"""
    x_max: float = inf
    y_min: float = -inf
    y_max: float = inf

    def __post_init__(self):
        for name in ("z_top", "z_floor"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"Obstacles.{name} must be finite, got {getattr(self, name)}")
        if not self.z_floor < self.z_top:
            raise ValueError(f"Obstacles: z_floor ({self.z_floor}) must be below "
                             f"z_top ({self.z_top})")
        for lo, hi in (("x_min", "x_max"), ("y_min", "y_max")):
            a, b = getattr(self, lo), getattr(self, hi)
            if not a < b:                            # NaN compares false too
                raise ValueError(f"Obstacles: {lo} ({a}) must be below {hi} ({b})")


@dataclass(frozen=True)
class FallResult:
    """The fall as keyframes of the rigid transform ``x_k = R_k (x0 - com0) + com0 + t_k``."""

    times_s: np.ndarray
    """(K,) keyframe times [s] from 0, spaced by the keyframe step; the last is the end"""
    rotations: np.ndarray
    """(K, 3, 3) rotations R_k"""
    translations: np.ndarray
    """(K, 3) translations t_k [cm] of the centre of mass"""
    com0: np.ndarray
    """(3,) initial centre of mass [cm]"""
    final_points: np.ndarray
    """(N, 3) the points at the last keyframe [cm]"""
    at_rest: bool
    """came to rest before ``max_time_s``"""

    def points_at(self, points0, time_s) -> np.ndarray:
        """The initial points ``points0`` (N, 3) [cm] moved to time ``time_s`` [s] (clamped to
        the keyframes' span): translation interpolated linearly, rotation spherically
        (quaternions) between the two keyframes around it; exactly the keyframe's transform
        at a keyframe time."""
        time_s = float(time_s)
        if not math.isfinite(time_s):
            raise ValueError(f"points_at: time must be finite, got {time_s}")
        times = self.times_s
        k = int(np.searchsorted(times, time_s, side="right")) - 1
        k = min(max(k, 0), len(times) - 1)
        if k == len(times) - 1 or time_s <= times[k]:
            return transform(points0, self.com0, self.rotations[k], self.translations[k])
        s = (time_s - times[k]) / (times[k + 1] - times[k])
        t = (1.0 - s) * self.translations[k] + s * self.translations[k + 1]
        q = _slerp(_mat_to_quat(self.rotations[k]), _mat_to_quat(self.rotations[k + 1]), s)
        return transform(points0, self.com0, _quat_to_mat(q), t)


def transform(points0, com0, R, t) -> np.ndarray:
    """``R (x0 - com0) + com0 + t`` for each row x0 of ``points0`` (N, 3) [cm], computed as
    ``x0 + (R - I)(x0 - com0) + t`` so that the identity returns the points exactly."""
    p = np.asarray(points0, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    c = np.asarray(com0, dtype=np.float64)
    return p + (p - c) @ (R - np.eye(3)).T + np.asarray(t, dtype=np.float64)


def _bounce(zeta: float, wh: float) -> float:
    """Restitution of this scheme's contact law at damping ratio ``zeta`` and ``w_c dt =
    wh``: a point of mass 1 on one contact (spring w_c^2 = 1 / wh^2 in steps), no gravity,
    hitting at speed 1; the speed it leaves with."""
    kn, cn, h = 1.0, 2.0 * zeta, wh                  # time in units of 1 / w_c
    z, v = 0.0, -1.0
    for _ in range(100000):
        d = -z
        if d > 0.0:
            vt = (v + h * kn * d) / (1.0 + h * (cn + h * kn))
            v = vt if kn * (d - h * vt) - cn * vt >= 0.0 else v
        z += h * v
        if z >= 0.0:
            return max(v, 0.0)
    return 0.0


def _damping_ratio(restitution: float, wh: float) -> float:
    """The damping ratio whose bounce (``_bounce``) keeps the fraction ``restitution`` of
    the speed, by bisection (the bounce falls as the damping grows; ``_ZETA_MAX`` at 0).

    This is calibrated for a point touching alone under the centre of mass (effective mass
    M, frequency w_c). A point off that line has a smaller effective mass m: frequency and
    damping ratio both grow by sqrt(M / m); n points hitting flat, by sqrt(n): either way
    the bounce is smaller. So the restitution bounds the normal bounce from above."""
    lo, hi = 0.0, _ZETA_MAX
    if restitution <= _bounce(hi, wh):
        return hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if _bounce(mid, wh) > restitution:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _substeps(keyframe_dt_s: float) -> int:
    """Substeps per keyframe, so that ``w_c dt <= STEP_OMEGA_DT`` and the keyframe step is
    a whole number of them.

    The step from the stiffness and the mass: a point touching alone under the centre of
    mass is an oscillator of frequency sqrt(kn / M) = w_c (kn = M w_c^2, so whatever the
    piece's mass). The implicit velocity step is stable at any stiffness (a point off that
    line, or n points at once, are stiffer: frequency up to sqrt(n M / m_eff) w_c), so the
    step is set for accuracy, on the softest contact: at w_c dt <= 0.3 its bounce (half a
    period, pi / w_c) takes >= 10 steps, and backward Euler's own damping (about w_c dt / 2
    added to zeta) is small and calibrated away (``_damping_ratio``). A point at 140 cm/s
    (a 10 cm drop) moves 0.02 cm a step, a tenth of a lattice cell. In free flight the
    step is semi-implicit Euler: the centre of mass's height lags the exact parabola by
    exactly ``g t dt / 2``."""
    return max(1, int(math.ceil(keyframe_dt_s * CONTACT_OMEGA_RAD_S / STEP_OMEGA_DT - 1e-9)))


def _check_inputs(points, masses, velocities, obstacles, scalars):
    p = np.asarray(points, dtype=np.float64)
    m = np.asarray(masses, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"fall: points must have shape (N, 3) with N >= 1, got {p.shape}")
    if m.shape != (len(p),):
        raise ValueError(f"fall: masses must have shape ({len(p)},), got {m.shape}")
    if not np.isfinite(p).all():
        raise ValueError("fall: points must be finite (NaN or inf found)")
    if not (np.isfinite(m).all() and (m > 0).all()):
        raise ValueError("fall: masses must be finite and > 0")
    v = None
    if velocities is not None:
        v = np.asarray(velocities, dtype=np.float64)
        if v.shape != p.shape:
            raise ValueError(f"fall: velocities must have shape {p.shape}, got {v.shape}")
        if not np.isfinite(v).all():
            raise ValueError("fall: velocities must be finite (NaN or inf found)")
    if not isinstance(obstacles, Obstacles):
        raise ValueError(f"fall: obstacles must be an Obstacles, got {type(obstacles).__name__}")
    for name, value, ok in scalars:
        if not (math.isfinite(value) and ok(value)):
            raise ValueError(f"fall: bad {name}: {value}")
    return p, m, v


def fall(points, masses, obstacles, *, gravity=981.0, velocities=None, friction=0.5,
         restitution=0.1, max_time_s=5.0, rest_speed_cm_s=0.5, keyframe_dt_s=1 / 120) -> FallResult:
    """The rigid fall of the piece ``points`` (N, 3) [cm] with ``masses`` (N,) [g] past
    ``obstacles``, under ``gravity`` [cm/s^2] along -z.

    ``velocities`` (N, 3) [cm/s]: the initial motion is their mass-weighted rigid fit (the
    same linear and angular momentum); zero if None. ``friction``: Coulomb coefficient;
    ``restitution``: the bounce's speed ratio, in [0, 1). The fall stops at the first
    keyframe where the fastest point (its speed bounded by |v| + |w| r_max) has stayed
    under ``rest_speed_cm_s`` for ``REST_HOLD_S`` while touching, or at ``max_time_s``
    [s]; the final pose is the integrated one. Keyframes every ``keyframe_dt_s`` [s].
    ValueError (one line) on bad input."""
    p0, m, v0 = _check_inputs(points, masses, velocities, obstacles, (
        ("gravity", float(gravity), lambda x: True),
        ("friction", float(friction), lambda x: x >= 0),
        ("restitution", float(restitution), lambda x: 0 <= x < 1),
        ("max_time_s", float(max_time_s), lambda x: x >= 0),
        ("rest_speed_cm_s", float(rest_speed_cm_s), lambda x: x > 0),
        ("keyframe_dt_s", float(keyframe_dt_s), lambda x: x > 0),
    ))
    ob = obstacles
    M = float(m.sum())
    com0 = (m[:, None] * p0).sum(axis=0) / M
    rb = p0 - com0                                   # body-frame offsets (R = I at t = 0)
    r2 = (rb * rb).sum(axis=1)
    I_body = np.eye(3) * float((m * r2).sum()) - (m[:, None] * rb).T @ rb
    reg = _INERTIA_REG * float(np.trace(I_body)) + M * _INERTIA_LENGTH ** 2
    I_body = I_body + reg * np.eye(3)
    r_max = float(np.sqrt(r2.max()))
    rbT = np.ascontiguousarray(rb.T)

    vcom = np.zeros(3)
    L = np.zeros(3)
    if v0 is not None:
        vcom = (m[:, None] * v0).sum(axis=0) / M
        L = (m[:, None] * np.cross(rb, v0 - vcom)).sum(axis=0)

    g = np.array([0.0, 0.0, -float(gravity)])
    n_sub = _substeps(float(keyframe_dt_s))
    kdt = float(keyframe_dt_s)
    h = kdt / n_sub
    wc = CONTACT_OMEGA_RAD_S
    zeta = _damping_ratio(float(restitution), wc * h)
    law = _Law(kn=M * wc * wc, cn=2.0 * zeta * M * wc, kt=TANGENT_STIFFNESS_RATIO * M * wc * wc,
               mu=float(friction))
    k_max = int(math.floor(float(max_time_s) / kdt + 1e-9))
    rest_steps = int(math.ceil(REST_HOLD_S / h - 1e-9))
    rest_speed = float(rest_speed_cm_s)
    geo = (float(ob.z_top), float(ob.z_floor), float(ob.x_min), float(ob.x_max),
           float(ob.y_min), float(ob.y_max))

    sid_prev = np.zeros(len(p0), dtype=np.int8)      # surface each point touched last step
    anchor = np.zeros_like(p0)                       # friction anchors (world) [cm]
    com = com0.copy()
    q = np.array([1.0, 0.0, 0.0, 0.0])
    R = np.eye(3)
    rots = [R.copy()]
    trans = [np.zeros(3)]
    quiet = 0
    at_rest = False
    for k in range(1, k_max + 1):
        for j in range(n_sub):
            Iw = R @ I_body @ R.T
            cont = _contacts(rbT, R, com, geo, sid_prev, anchor)
            if cont is None:                         # free flight: L is kept
                vcom = vcom + h * g
                omega = np.linalg.solve(Iw, L)
                touching = False
            else:
                vcom, omega = _solve(cont, M, Iw, vcom, L, g, h, law, anchor)
                L = Iw @ omega
                touching = True
            com = com + h * vcom
            q = _turn(q, omega, h)
            R = _quat_to_mat(q)
            speed = math.sqrt(float(vcom @ vcom)) + math.sqrt(float(omega @ omega)) * r_max
            quiet = quiet + 1 if (touching and speed < rest_speed) else 0
            if _on_step is not None:
                _on_step(((k - 1) * n_sub + j + 1) * h, com, vcom, L, omega, R)
        if not (np.isfinite(com).all() and np.isfinite(q).all()):
            raise RuntimeError("fall: the integration diverged (non-finite state)")
        rots.append(R.copy())
        trans.append(com - com0)
        if quiet >= rest_steps:
            at_rest = True
            break
    times = np.arange(len(rots), dtype=np.float64) * kdt
    rotations = np.array(rots)
    translations = np.array(trans)
    final = transform(p0, com0, rotations[-1], translations[-1])
    return FallResult(times_s=times, rotations=rotations, translations=translations,
                      com0=com0, final_points=final, at_rest=at_rest)


@dataclass(frozen=True)
class _Law:
    """Contact law per touching point: normal spring [dyn/cm] and damper [dyn s/cm],
    tangential spring [dyn/cm] (the tangential damper is the normal one), Coulomb
    coefficient."""

    kn: float
    cn: float
    kt: float
    mu: float


def _contacts(rbT, R, com, geo, sid_prev, anchor):
    """The touching points: (indices, offsets from the centre of mass (n, 3), contact frames
    (n, 3, 3: rows the outward normal and two tangents), depths (n,), tangential offsets
    from their anchors (n, 2)), or None. Updates the friction state: ``sid_prev`` (surface
    touched, 0 for none) and ``anchor`` (a new contact, or one on another surface, anchors
    where it is)."""
    z_top, z_floor, x_min, x_max, y_min, y_max = geo
    P = R @ rbT + com[:, None]                       # (3, N) the points now
    x, y, z = P
    below = z < z_floor
    hit = below | ((z < z_top) & (x > x_min) & (x < x_max) & (y > y_min) & (y < y_max))
    c = np.flatnonzero(hit)
    if len(c) == 0:
        sid_prev[:] = 0
        return None
    p = P[:, c].T
    x, y, zc, below = p[:, 0], p[:, 1], p[:, 2], below[c]
    # depth through each face of the box (inf at an infinite bound); the nearest wins,
    # the top first on a tie; below the floor, the floor
    D = np.stack((z_top - zc, x_max - x, x - x_min, y_max - y, y - y_min), axis=1)
    face = D.argmin(axis=1)
    depth = np.where(below, z_floor - zc, D[np.arange(len(c)), face])
    sid = np.where(below, 1, face + 2).astype(np.int8)
    frames = _FRAMES[sid]
    new = sid_prev[c] != sid
    if new.any():
        anchor[c[new]] = p[new]
    sid_prev[:] = 0
    sid_prev[c] = sid
    s = np.einsum("nkj,nj->nk", frames[:, 1:], p - anchor[c])
    return c, p - com, frames, depth, s


def _solve(cont, M, Iw, vcom, L, g, h, law, anchor):
    """One linearly implicit Euler step of the velocities with the contacts: the new
    velocity of the centre of mass [cm/s] and angular velocity [rad/s].

    Each touching point i (offset r_i, depth d_i, tangential offset s_i from its anchor)
    pushes with its springs and dampers at the step's end, linearised: in its contact
    frame ``f_n = kn (d_i - h v_n) - cn v_n`` and ``f_t = -kt (s_i + h v_t) - cn v_t``, v
    the point's new velocity ``v + w x r_i``. With W_i the (3 x 6) map from u = (v, w) to
    that velocity in the contact frame, this is one 6 x 6 linear system:
    ``(M6 + h sum W_i^T diag(a_i) W_i) u = (M v, L) + h ((M g, 0) + sum W_i^T f0_i)``,
    M6 = diag(M I, I_world), a_i = (cn + h kn, cn + h kt, cn + h kt) and f0_i = (kn d_i,
    -kt s_i) the forces' parts known at the step's start. Backward Euler is stable at any
    stiffness, so the springs can be stiff for the whole piece's mass on one point and
    still hold many points at once.

    Active sets, all points first pushing and sticking: a point whose f_n comes out
    negative (a pull) leaves the system; a sticking one whose |f_t| exceeds ``mu f_n``
    slips: its tangential spring and damper are replaced by Coulomb's force ``mu f_n``
    along that trial f_t, with f_n the step's end value (linear in u, so in the same
    solve: an f_n from the previous solve would overshoot when the sets change); a
    slipping one whose friction turns its sliding round sticks again. Solved again until
    no set changes, at most ``_MAX_SETS`` times (the last solve stands). A slipping
    point's anchor then slides so that its spring alone carries the slip force; a pulling
    one's spring is dropped (its anchor follows it)."""
    c, r, frames, depth, s = cont
    n = len(c)
    kn, cn, kt, mu = law.kn, law.cn, law.kt, law.mu
    r0, r1, r2 = r[:, 0, None], r[:, 1, None], r[:, 2, None]
    e0, e1, e2 = frames[:, :, 0], frames[:, :, 1], frames[:, :, 2]
    W = np.stack((e0, e1, e2, r1 * e2 - r2 * e1, r2 * e0 - r0 * e2, r0 * e1 - r1 * e0),
                 axis=2).reshape(3 * n, 6)          # rows (e, r x e), e the frame's rows
    m6 = np.zeros((6, 6))
    m6[0, 0] = m6[1, 1] = m6[2, 2] = M
    m6[3:, 3:] = Iw
    base = np.concatenate((M * vcom + (h * M) * g, L))
    Wr = W.reshape(n, 3, 6)
    a_n, a_t = cn + h * kn, cn + h * kt
    # the normal springs and dampers, and the normal part of the known forces
    A_n = m6 + (h * a_n) * (Wr[:, 0].T @ Wr[:, 0])
    b_n = base + (h * kn) * (Wr[:, 0].T @ depth)
    W_t = Wr[:, 1:].reshape(2 * n, 6)
    active = np.ones(n, dtype=bool)
    stick = np.full(n, mu > 0)
    slip_dir = np.zeros((n, 2))
    for _ in range(_MAX_SETS):
        on = active & stick
        slipping = active & ~stick
        if active.all():
            A, b = A_n.copy(), b_n.copy()
        else:
            Wa = Wr[active, 0]
            A = m6 + (h * a_n) * (Wa.T @ Wa)
            b = base + (h * kn) * (Wa.T @ depth[active])
        if on.any():
            wt = np.repeat(on, 2)
            A += (h * a_t) * (W_t[wt].T @ W_t[wt])
            b -= (h * kt) * (W_t[wt].T @ s[on].ravel())
        if slipping.any():
            # Coulomb's force mu f_n along the slip direction, f_n taken at the step's end:
            # linear in the new velocities, so solved with them
            gs = np.einsum("nk,nkj->nj", slip_dir[slipping], Wr[slipping, 1:])
            A += (h * mu * a_n) * (gs.T @ Wr[slipping, 0])
            b += (h * mu * kn) * (gs.T @ depth[slipping])
        u = np.linalg.solve(A, b)
        vl = (W @ u).reshape(n, 3)
        fn = kn * (depth - h * vl[:, 0]) - cn * vl[:, 0]
        ft = -kt * (s + h * vl[:, 1:]) - cn * vl[:, 1:]
        vt = vl[:, 1:]
        pull = active & (fn < 0.0)
        mag = np.sqrt(ft[:, 0] ** 2 + ft[:, 1] ** 2)
        over = on & ~pull & (mag > mu * fn)
        # a slipping point whose friction turned its sliding round sticks instead
        back = slipping & ~pull & ((vt * slip_dir).sum(axis=1) > 0.0)
        if not (pull.any() or over.any() or back.any()):
            break
        active &= ~pull
        stick = (stick & ~over) | back
        slip_dir[over] = ft[over] / mag[over, None]
    # anchors: a sticking point keeps its own; a slipping one's slides so that the spring
    # at the step's end, -kt (s + h v_t), carries the slip force mu f_n; a point that lets
    # go (no push) drops its spring: its anchor moves to where the point ends
    slipping = active & ~stick
    f_end = np.where(slipping[:, None], (mu * np.maximum(fn, 0.0))[:, None] * slip_dir / kt, 0.0)
    moved = ~(active & stick)
    if moved.any():
        shift = s[moved] + h * vl[moved, 1:] + f_end[moved]
        anchor[c[moved]] += np.einsum("nk,nkj->nj", shift, frames[moved, 1:])
    return u[:3], u[3:]


def _turn(q, omega, dt):
    """The unit quaternion ``q`` (w, x, y, z) turned by the rotation ``omega dt`` (world
    frame), renormalised; unchanged when ``omega`` is zero."""
    wx, wy, wz = float(omega[0]), float(omega[1]), float(omega[2])
    w = math.sqrt(wx * wx + wy * wy + wz * wz)
    if w == 0.0:
        return q
    half = 0.5 * w * dt
    s = math.sin(half) / w
    a0, a1, a2, a3 = math.cos(half), wx * s, wy * s, wz * s
    b0, b1, b2, b3 = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    out = np.array([a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
                    a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
                    a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
                    a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0])
    return out / math.sqrt(float(out @ out))


def _quat_to_mat(q) -> np.ndarray:
    """Rotation matrix of the unit quaternion ``q`` (w, x, y, z)."""
    w, x, y, z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _mat_to_quat(R) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of the rotation matrix ``R`` (Shepperd's branches: the
    largest of the four squared components is taken from the diagonal)."""
    R = np.asarray(R, dtype=np.float64)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    d = (tr, R[0, 0], R[1, 1], R[2, 2])
    i = int(np.argmax(d))
    if i == 0:
        s = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        q = (0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s)
    elif i == 1:
        s = 2.0 * math.sqrt(max(1.0 + R[0, 0] - R[1, 1] - R[2, 2], 0.0))
        q = ((R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s)
    elif i == 2:
        s = 2.0 * math.sqrt(max(1.0 - R[0, 0] + R[1, 1] - R[2, 2], 0.0))
        q = ((R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s)
    else:
        s = 2.0 * math.sqrt(max(1.0 - R[0, 0] - R[1, 1] + R[2, 2], 0.0))
        q = ((R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s)
    q = np.array(q)
    return q / math.sqrt(float(q @ q))


def _slerp(q0, q1, s) -> np.ndarray:
    """Spherical interpolation of unit quaternions, the shorter way round."""
    dot = float(q0 @ q1)
    if dot < 0.0:
        q1, dot = -q1, -dot
    if dot > 0.9995:                                 # nearly equal: normalised lerp
        q = q0 + s * (q1 - q0)
        return q / math.sqrt(float(q @ q))
    th = math.acos(min(dot, 1.0))
    sn = math.sin(th)
    return (math.sin((1.0 - s) * th) / sn) * q0 + (math.sin(s * th) / sn) * q1
