"""The rigid fall of a broken-off piece (tacrack.physics.falling). References: free fall's
parabola, the penalty contacts' static penetration (weight over the touching springs),
the energy bound of a release at rest, a rigid fit of a rigid motion, and contacts that
only dissipate."""
import math
import time

import numpy as np
import pytest

from tacrack.physics import falling as F
from tacrack.physics.falling import FallResult, Obstacles, fall, transform

G = 981.0
W_C = F.CONTACT_OMEGA_RAD_S
KDT = 1 / 120
DT = KDT / F._substeps(KDT)  # the substep of the default keyframe step
REST = 0.5                   # fall's default rest speed [cm/s]
AWAY = Obstacles(x_max=-100.0)  # the table far from the piece: only the floor below it


def block(nx, ny, nz, h=0.25, origin=(0.0, 0.0, 0.0)):
    """Points of an nx x ny x nz lattice, spacing h [cm], lowest corner at origin."""
    axes = [np.arange(n) * h for n in (nx, ny, nz)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3) + np.asarray(origin)


def rot(axis, angle):
    """Rotation matrix about a coordinate axis (0, 1, 2) by ``angle`` [rad]."""
    c, s = math.cos(angle), math.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def angle(R):
    """Rotation angle [deg] of R (from its cosine and sine: accurate at small angles too)."""
    axial = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    return math.degrees(math.atan2(float(np.linalg.norm(axial)), (np.trace(R) - 1.0) / 2.0))


def frames(res, p):
    """The points at every keyframe, (K, N, 3)."""
    return np.array([transform(p, res.com0, R, t) for R, t in zip(res.rotations, res.translations)])


def end_speed(res, p):
    """Largest point speed over the last keyframe step [cm/s] (a mean velocity: at most the
    largest instantaneous speed in that step)."""
    a, b = frames(res, p)[-2:]
    return float(np.sqrt(((b - a) ** 2).sum(axis=1)).max() / (res.times_s[-1] - res.times_s[-2]))


def tipping_slab():
    """A 4 x 2 x 0.5 cm slab lying on the top, its centre of mass 1 cm beyond the edge x = 0."""
    p = block(17, 9, 3)
    p[:, 0] += 1.0 - p[:, 0].mean()
    return p, np.full(len(p), 0.01), Obstacles(x_max=0.0)


def test_free_fall_follows_the_parabola_before_contact():
    """A 1 cm cube released with its lowest point 10 cm above the floor. Reference: z_com =
    z0 - g t^2 / 2. Semi-implicit Euler gives z_n = z0 - g dt^2 n (n + 1) / 2, i.e. the
    parabola minus g t dt / 2 exactly (0.0104 cm at contact, t = 0.143 s): the error must
    be that, to rounding (1e-9 cm: ~1e4 steps of 1e-16 relative error on 10 cm)."""
    p = block(5, 5, 5, origin=(0.0, 0.0, 6.0))
    res = fall(p, np.full(len(p), 0.02), AWAY)
    # keyframes before the first contact (a bounce can fall between keyframes, so from
    # the time the lowest point reaches the floor on the discrete parabola)
    t = res.times_s
    before = 6.0 - G * t ** 2 / 2 - G * t * DT / 2 > AWAY.z_floor
    assert before.sum() == 18  # t_contact = sqrt(2 * 10 / g) = 0.143 s
    t = t[before]
    z = res.com0[2] + res.translations[before, 2]
    err = z - (res.com0[2] - G * t ** 2 / 2)
    assert np.abs(err + G * t * DT / 2).max() < 1e-9
    assert np.abs(err).max() <= G * t.max() * DT / 2 + 1e-9
    # no torque, no spin: the rotation stays exactly the identity, nothing moves sideways
    assert all(np.array_equal(R, np.eye(3)) for R in res.rotations[before])
    assert np.abs(res.translations[before, :2]).max() == 0.0


def test_tilted_cube_comes_to_rest_flat_on_the_floor():
    """A 1 cm cube (5^3 points), tilted, dropped from 3 cm. Reference: at rest on a face its
    25 points carry the weight, each sinking g / (25 w_c^2) (9.8e-6 cm: M g over 25
    springs of M w_c^2); what is left moving (< the rest speed) swings the contact by at
    most rest_speed / w_c (2.5e-4 cm, the softest contact mode's amplitude)."""
    p = block(5, 5, 5)
    p = (p - p.mean(axis=0)) @ (rot(1, 0.3) @ rot(0, 0.5)).T
    p[:, 2] += AWAY.z_floor + 3.0 - p[:, 2].min()
    res = fall(p, np.full(len(p), 0.02), AWAY)
    assert res.at_rest and res.times_s[-1] < 1.0
    z = np.sort(res.final_points[:, 2])
    static = G / (25 * W_C ** 2)
    assert np.abs(z[:25] - (AWAY.z_floor - static)).max() <= REST / W_C
    assert z[25] > AWAY.z_floor + 0.2  # the next layer is a cell up: it lies on a face
    assert end_speed(res, p) < REST


LINE = np.stack([np.linspace(-1, 1, 9), np.zeros(9), np.ones(9)], axis=1)


@pytest.mark.parametrize("points", [np.array([[0.0, 0.0, 1.0]]), LINE])
def test_a_single_point_or_a_line_falls_and_rests(points):
    """Degenerate pieces (one node; collinear nodes: a singular inertia tensor, regularised)
    thrown sideways. Reference: at rest on the floor the n points carry the weight: each
    sinks g / (n w_c^2), within rest_speed / w_c as above."""
    n = len(points)
    v = np.tile([20.0, 5.0, 0.0], (n, 1))
    res = fall(points, np.full(n, 0.1), AWAY, velocities=v)
    assert res.at_rest
    z = res.final_points[:, 2]
    assert np.abs(z - (AWAY.z_floor - G / (n * W_C ** 2))).max() <= REST / W_C
    assert np.isfinite(res.rotations).all()
    assert np.allclose(res.rotations[-1] @ res.rotations[-1].T, np.eye(3), atol=1e-12)


def test_slab_on_the_table_stays():
    """A 2 x 2 x 0.5 cm slab lying on the top, its centre of mass 3 cm inside the edge.
    Reference: released touching at rest, its 81 bottom points (springs n kn in all) can
    sink at most 2 M g / (n kn) = 2 g / (81 w_c^2) (energy: M g d = n kn d^2 / 2 with no
    damping; the dampers only lower it), 6.1e-6 cm; at rest it sinks g / (81 w_c^2) within
    rest_speed / w_c. Nothing pushes it sideways or turns it (to rounding)."""
    p = block(9, 9, 3, origin=(-4.0, -1.0, 0.0))
    ob = Obstacles(x_max=1.0)
    res = fall(p, np.full(len(p), 0.01), ob)
    assert res.at_rest
    static = G / (81 * W_C ** 2)
    moved = frames(res, p) - p
    assert np.abs(moved).max() <= 2 * static * (1 + 1e-9)
    assert np.abs(moved[:, :, :2]).max() < 1e-12
    assert max(angle(R) for R in res.rotations) < 1e-9
    low = res.final_points[:, 2].min()
    assert abs(low - (ob.z_top - static)) <= REST / W_C
    assert end_speed(res, p) < REST


def test_overhanging_slab_tips_off_the_edge_and_rests_on_the_floor():
    """The slab 1 cm beyond the edge (it overhangs by 3 of its 4 cm) tips about the edge,
    tumbles down and rests on the floor beyond the edge. References: the floor bound of
    the rest test (the lowest point within g / w_c^2 + rest_speed / w_c below the floor:
    one point carrying all the weight, plus the residual swing); nothing is left inside
    the table (a point inside it is pushed out; deeper than the same bound would be a
    penetration)."""
    p, m, ob = tipping_slab()
    res = fall(p, m, ob)
    assert max(angle(R) for R in res.rotations) > 30.0
    assert res.at_rest
    final = res.final_points
    com = (m[:, None] * final).sum(axis=0) / m.sum()
    assert com[0] > ob.x_max
    tol = G / W_C ** 2 + REST / W_C
    assert ob.z_floor - tol <= final[:, 2].min() <= ob.z_floor
    inside = (final[:, 0] < ob.x_max - tol) & (final[:, 2] < ob.z_top - tol)
    assert not inside.any()
    assert end_speed(res, p) < REST


@pytest.mark.parametrize("friction", [0.2, 0.5, 1.5])
def test_mechanical_energy_never_rises(friction, monkeypatch):
    """Kinetic + M g z_com at every substep, for the tipping slab (table top, edge, side,
    floor; sticking and slipping). Reference: its start value. The contacts' springs hold
    back energy but only give back what they took; their dampers and friction dissipate;
    backward Euler adds damping; free flight's semi-implicit Euler loses M g^2 dt^2 / 2 a
    step. So only rounding can rise above it: ~1e-16 relative on terms up to M g H (H the
    table's height) over ~1e4 steps; tolerance 1e-9 M g H."""
    p, m, ob = tipping_slab()
    M = m.sum()
    E = []
    monkeypatch.setattr(F, "_on_step", lambda t, com, v, L, w, R: E.append(
        0.5 * M * float(v @ v) + 0.5 * float(w @ L) + M * G * com[2]))
    res = fall(p, m, ob, friction=friction, max_time_s=0.6)
    E0 = M * G * res.com0[2]
    H = ob.z_top - ob.z_floor
    assert len(E) > 1000
    assert max(E) - E0 <= 1e-9 * M * G * H
    assert min(E) < E0 - 0.5 * M * G * H  # it did fall (the centre of mass drops ~3.75 cm)


def test_rigid_fit_of_initial_velocities():
    """Velocities of a rigid motion (v0 + w x r) on a cube in free flight. Reference: the
    fit returns that motion: the centre of mass moves v0 t (and the parabola, with its lag
    g t dt / 2 of the free-fall test), the cube turns by |w| t about w. The regulariser
    slows the turn by its share of the inertia (M (1e-4 cm)^2 + 1e-9 tr I over I = M / 4
    cm^2: 4.3e-8 relative); tolerance 1e-7 relative, plus 1e-12 rad of rounding."""
    p = block(5, 5, 5)
    p -= p.mean(axis=0)
    v0, w = np.array([10.0, -5.0, 20.0]), np.array([3.0, -4.0, 12.0])
    v = v0 + np.cross(w, p)
    p[:, 2] += 30.0
    res = fall(p, np.full(len(p), 0.02), AWAY, velocities=v, max_time_s=0.1)
    t = res.times_s
    expect = v0 * t[:, None]
    expect[:, 2] -= G * t ** 2 / 2 + G * t * DT / 2
    assert np.abs(res.translations - expect).max() < 1e-9
    turned = np.radians([angle(R) for R in res.rotations])
    exact = np.linalg.norm(w) * t
    assert np.abs(turned - exact).max() <= 1e-7 * exact.max() + 1e-12
    # about w: w is the rotation's axis
    assert np.allclose(res.rotations[-1] @ w, w, atol=1e-9)


def test_deterministic_and_points_at():
    """Same input, bit-identical output; ``points_at`` at a keyframe is that keyframe's
    ``transform`` exactly, at time 0 the input exactly; between keyframes a rigid motion
    (distances kept to rounding)."""
    p, m, ob = tipping_slab()
    a = fall(p, m, ob, max_time_s=0.3)
    b = fall(p, m, ob, max_time_s=0.3)
    for name in ("times_s", "rotations", "translations", "com0", "final_points"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.at_rest == b.at_rest
    assert isinstance(a, FallResult)
    assert np.allclose(np.diff(a.times_s), KDT, rtol=0, atol=1e-12) and a.times_s[0] == 0.0
    assert np.array_equal(a.points_at(p, 0.0), p)
    for k in (1, 7, len(a.times_s) - 1):
        assert np.array_equal(a.points_at(p, a.times_s[k]),
                              transform(p, a.com0, a.rotations[k], a.translations[k]))
    assert np.array_equal(a.points_at(p, a.times_s[-1] + 1.0), a.final_points)
    mid = a.points_at(p, 0.5 * (a.times_s[10] + a.times_s[11]))
    i, j = np.arange(0, len(p), 7), np.arange(3, len(p), 7)[: len(np.arange(0, len(p), 7))]
    i = i[: len(j)]
    d0 = np.linalg.norm(p[i] - p[j], axis=1)
    assert np.abs(np.linalg.norm(mid[i] - mid[j], axis=1) - d0).max() < 1e-9
    lo, hi = a.points_at(p, a.times_s[10]), a.points_at(p, a.times_s[11])
    span = np.linalg.norm(hi - lo, axis=1).max()
    assert np.linalg.norm(mid - 0.5 * (lo + hi), axis=1).max() <= span


P1 = np.zeros((4, 3))
M1 = np.ones(4)


@pytest.mark.parametrize("call", [
    lambda: fall(np.array([[0.0, 0.0, np.nan]] * 4), M1, AWAY),
    lambda: fall(P1, np.array([1.0, 0.0, 1.0, 1.0]), AWAY),
    lambda: fall(P1, -M1, AWAY),
    lambda: fall(P1, np.ones(3), AWAY),
    lambda: fall(np.zeros((4, 2)), M1, AWAY),
    lambda: fall(P1, M1, AWAY, velocities=np.zeros((3, 3))),
    lambda: fall(P1, M1, AWAY, friction=-1.0),
    lambda: fall(P1, M1, AWAY, restitution=1.0),
    lambda: fall(P1, M1, AWAY, keyframe_dt_s=0.0),
    lambda: Obstacles(z_top=0.0, z_floor=0.0),
    lambda: Obstacles(z_top=0.0, z_floor=1.0),
    lambda: Obstacles(z_floor=-math.inf),
    lambda: Obstacles(x_min=1.0, x_max=0.0),
    lambda: Obstacles(y_max=math.nan),
])
def test_bad_input_is_refused_with_one_line(call):
    with pytest.raises(ValueError) as e:
        call()
    assert "\n" not in str(e.value) and str(e.value)


def test_a_2000_point_piece_settles_quickly():
    """A 5 x 2.5 x 2.5 cm block (2,000 points) overhanging the edge by 1.5 cm of its centre
    of mass tips off and comes to rest on the floor, in well under 2 s of CPU (measured
    ~0.5 s)."""
    p = block(20, 10, 10)
    p[:, 0] += 1.5 - p[:, 0].mean()
    t0 = time.process_time()
    res = fall(p, np.full(len(p), 0.01), Obstacles(x_max=0.0))
    cpu = time.process_time() - t0
    assert len(p) == 2000 and res.at_rest
    assert res.final_points[:, 2].min() >= -4.0 - G / W_C ** 2 - REST / W_C
    assert cpu < 2.0
