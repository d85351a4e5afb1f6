"""Moisture field (tacrack/physics/moisture.py; docs/moisture.md; issue 8, deliverable 1).

Each test names its reference and derives its tolerance. Lattices are small: the
whole file runs in well under a minute on the CPU.
"""
import dataclasses

import numpy as np
import pytest

from tacrack.physics.lattice import build_box
from tacrack.physics.material import PAPER_CLAY
from tacrack.physics.moisture import (BLOCK, MoistureField, MoistureParams, exposed_face_mask,
                                      plane_face_mask, shrink_ratio)

EPS = np.finfo(np.float64).eps
HOUR = 3600.0


def column(nz, length, h=None, **params):
    """A 1 x 1 cell column of height ``length`` evaporating from its top face only (the
    base and the sides sealed: a slab infinite in x and y, sealed below)."""
    h = length / nz if h is None else h
    lat = build_box((h, h, length), h, density=1.0)
    field = MoistureField(lat, MoistureParams(**params))
    field.set_evaporating_faces(plane_face_mask(lat, 2, length))
    return lat, field


def roundoff_bound(field, w_old, w_new, evaporated, dt):
    """Largest round-off in ``(water_before - water_after) - evaporated`` for one step.

    Exact arithmetic makes the imbalance vanish (the final sweep makes the residual's
    sum zero, and every spring term c_s (u_i - u_j) enters nodes i and j with
    opposite signs). In floating point each nodal residual r_i = b_i - (A u)_i of the
    sweep carries at most (terms + 2) eps times the sum of its terms' magnitudes,
    dt (|b_i| + d_i |u_i| + sum_e c_e |u_i - u_j|) with dt b_i ~ M_i w_old_i + dt q_i;
    the blocked water and flux sums carry at most (BLOCK + blocks) eps of their
    magnitudes. Both bounds are taken with u ~ w_new (they differ by the CG error)."""
    lat = field.lattice
    off, nbr, spr = lat.node_springs_csr()
    cond = field._cond.to_numpy()
    m = field.node_volume
    deg = np.diff(off)
    owner = np.repeat(np.arange(lat.node_count), deg)
    k_abs = np.bincount(owner, weights=cond[spr] * np.abs(w_new[owner] - w_new[nbr]),
                        minlength=lat.node_count)
    q = field._q.to_numpy()
    nodal = m * (np.abs(w_old) + 2 * np.abs(w_new)) + dt * (np.abs(q) + k_abs)
    sweep = float(((deg + 4) * nodal).sum()) * EPS
    blocks = (lat.node_count + BLOCK - 1) // BLOCK
    sums = (BLOCK + blocks) * EPS * (float(m @ np.abs(w_old)) + float(m @ np.abs(w_new)) + abs(evaporated))
    return sweep + sums


def test_mass_balance_with_cracks_and_sealed_base():
    """Reference: conservation. Water lost = water booked as evaporated, to round-off
    (bound derived in ``roundoff_bound``), with 20 % of the tets broken (they do not
    conduct; their walls evaporate), the base sealed, the default nonlinear D(w) and
    falling-rate evaporation, and steps of 1 h = 216 explicit limits h^2 / (6 D_wet)."""
    rng = np.random.default_rng(3)
    lat = build_box((1.2, 0.8, 0.4), 0.1, density=PAPER_CLAY.density)
    intact = rng.random(lat.tet_count) > 0.2
    evap = exposed_face_mask(lat, intact, sealed=plane_face_mask(lat, 2, 0.0))
    field = MoistureField(lat)
    field.set_conducting_tets(intact)
    field.set_evaporating_faces(evap)
    p = field.params
    # the nodal evaporating areas add up to the exposed faces' area
    assert field.evaporating_area() == pytest.approx(field.face_area[evap].sum(), rel=1e-13)
    water0 = field.water()
    worst = 0.0
    for _ in range(30):
        w_old, before = field.to_numpy(), field.water()
        info = field.step(HOUR)
        assert info["converged"] and info["cg_converged"]
        w_new = field.to_numpy()
        imbalance = (before - field.water()) - info["evaporated"]
        bound = roundoff_bound(field, w_old, w_new, info["evaporated"], HOUR)
        assert abs(imbalance) <= bound, (imbalance, bound)
        worst = max(worst, abs(imbalance) / bound)
        # independent check of what was booked: E g(w) over the exposed faces' thirds,
        # from numpy; the booking is the flux linearised at the last Picard iterate,
        # which differs by at most E a g' |w - w_k| <= E A picard_tol / (w_crit - w_res)
        a_node = np.zeros(lat.node_count)
        np.add.at(a_node, lat.face_nodes[evap].ravel(), np.repeat(field.face_area[evap] / 3.0, 3))
        direct = HOUR * p.evaporation_rate * float(a_node @ p.evaporation_factor(w_new))
        slack = HOUR * p.evaporation_rate * a_node.sum() * p.picard_tol / (
            p.critical_moisture - p.residual_moisture)
        assert abs(info["evaporated"] - direct) <= slack + 1e-12 * direct
    assert field.water() < 0.5 * water0  # it did dry (a balance of nothing proves nothing)
    assert (water0 - field.water()) - field.evaporated == pytest.approx(0.0, abs=1e-12 * water0)
    print(f"worst imbalance / round-off bound: {worst:.2e}")


def test_broken_tets_are_barriers():
    """Reference: a layer of broken tets shares no intact tet between the node planes
    on its two sides, so nothing crosses it: below it w stays exactly 1 (bitwise),
    while with the layer intact the same nodes dry (the test can fail)."""
    h = 0.1
    lat = build_box((0.4, 0.4, 0.8), h, density=1.0)
    zc = lat.node_position[lat.tet_nodes, 2].mean(axis=1)
    layer = (zc > 0.3) & (zc < 0.4)
    z = lat.node_position[:, 2]
    below = z < 0.3 + 1e-9
    for broken in (True, False):
        field = MoistureField(lat)
        field.set_conducting_tets(~layer if broken else np.ones(lat.tet_count, dtype=bool))
        field.set_evaporating_faces(plane_face_mask(lat, 2, 0.8))
        for _ in range(10):
            field.step(2 * HOUR)
        w = field.to_numpy()
        if broken:
            assert np.all(w[below] == 1.0)
        else:
            assert w[below].max() < 0.99
        assert w[~below].max() < 0.9


def _robin_betas(bi, count=60):
    """Roots of beta tan(beta) = Bi, one in each (k pi, k pi + pi / 2)."""
    out = []
    for k in range(count):
        lo, hi = k * np.pi, k * np.pi + np.pi / 2
        for _ in range(100):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if mid * np.tan(mid) < bi else (lo, mid)
        out.append(0.5 * (lo + hi))
    return np.array(out)


def robin_series(zeta, tau, bi):
    """Slab sealed at zeta = 0, convective (Robin) face at zeta = 1, w(0) = 1, ambient 0:
    w = sum_n C_n cos(beta_n zeta) exp(-beta_n^2 tau), C_n = 4 sin b / (2 b + sin 2b)
    (Carslaw and Jaeger; Incropera's plane wall)."""
    b = _robin_betas(bi)
    c = 4 * np.sin(b) / (2 * b + np.sin(2 * b))
    return (c * np.cos(np.outer(zeta, b)) * np.exp(-b * b * tau)).sum(axis=1)


def _robin_error(nz, steps, taus=(0.1, 0.2, 0.5), length=1.0, d=1e-4, bi=1.0):
    # evaporation factor g = w / 2 for 0 < w < 2 (w_res = 0, w_crit = 2): flux = (E / 2) w,
    # a Robin condition with transfer coefficient E / 2 = Bi D / L
    lat, field = column(nz, length, diffusivity_wet=d, diffusivity_decay=0.0,
                        evaporation_rate=2 * bi * d / length, critical_moisture=2.0,
                        residual_moisture=0.0, picard_tol=1e-12, cg_rtol=1e-13)
    dt = taus[-1] * length ** 2 / d / steps
    z = lat.node_position[:, 2] / length
    errors = []
    for k in range(1, steps + 1):
        field.step(dt)
        tau = k * dt * d / length ** 2
        if np.isclose(tau, taus, rtol=0, atol=1e-12).any():
            errors.append(np.abs(field.to_numpy() - robin_series(z, tau, bi)).max())
    return np.array(errors)


def test_slab_against_series_solution():
    """Reference: the Fourier series of a slab with one convective face (Bi = 1, constant
    D), at tau = D t / L^2 = 0.1, 0.2, 0.5. P1 with lumped mass and backward Euler err by
    O(h^2 + dt); with dt ~ h^2 halving h must divide the error by about 4: we require a
    factor of at least 3 and a coarse error (h = L / 8, 40 steps) below 1e-2. A wrong
    boundary coefficient or stiffness would leave an error that does not shrink."""
    coarse = _robin_error(8, 40)
    fine = _robin_error(16, 160)
    assert len(coarse) == len(fine) == 3
    assert np.all(coarse < 1e-2), coarse
    assert np.all(fine <= coarse / 3), (coarse, fine)


def test_constant_rate_then_falling_rate():
    """Reference: Crank's constant-flux slab, w = 1 - q t / L - (q L / D) [(3 zeta^2 - 1) / 6
    - sum 2 (-1)^n / (n pi)^2 cos(n pi zeta) exp(-n^2 pi^2 tau)]. While the surface is wetter
    than w_crit the drying rate is E x area to round-off, and once the transient has
    died (t >= 2 h, tau >= 4.5) the profile is the quasi-steady parabola of spread
    q L / (2 D) = 0.008 (Biot number E L / D = 0.016: nearly uniform). P1 with lumped mass
    errs by O((q L / D) (h / L)^2) = 2.5e-4 on it (backward Euler is exact for the linear
    decline). Once the surface falls below w_crit the rate falls (the falling-rate period)."""
    length, d, e = 0.4, 1e-4, 4e-6
    h = length / 8
    lat, field = column(8, length, diffusivity_wet=d, diffusivity_decay=0.0, evaporation_rate=e,
                        critical_moisture=0.0, residual_moisture=-1.0)
    area = h * h
    assert field.evaporating_area() == pytest.approx(area, rel=1e-14)
    z = lat.node_position[:, 2] / length
    n = np.arange(1, 200)

    def exact(t):
        tau = d * t / length ** 2
        tail = (2 * (-1.0) ** n / (n * np.pi) ** 2 * np.cos(np.outer(z, n * np.pi))
                * np.exp(-(n * np.pi) ** 2 * tau)).sum(axis=1)
        return 1 - e * t / length - (e * length / d) * ((3 * z ** 2 - 1) / 6 - tail)

    dt, t, rates, surface = 0.5 * HOUR, 0.0, [], []
    for _ in range(80):
        before = field.water()
        field.step(dt)
        t += dt
        w = field.to_numpy()
        rates.append((before - field.water()) / dt / (e * area))
        surface.append(w[z == 1.0].min())
        if surface[-1] >= 0.0:
            assert rates[-1] == pytest.approx(1.0, abs=1e-10)
            if t >= 2 * HOUR:
                assert np.abs(w - exact(t)).max() <= (e * length / d) * (h / length) ** 2
                assert np.ptp(w) == pytest.approx(e * length / (2 * d), rel=0.05)
    rates, surface = np.array(rates), np.array(surface)
    assert (surface >= 0).sum() >= 40  # a long constant-rate period (24 h) ...
    assert surface[-1] < 0 and rates[-1] < 0.8  # ... then a falling rate
    assert np.all(np.diff(rates) <= 1e-10)


def test_implicit_steps_far_above_the_explicit_limit():
    """Reference: backward Euler on an M-matrix (every spring conductance >= 0) with
    lumped mass has no stability limit and keeps the discrete maximum principle: with
    steps of 10 h (2160 explicit limits h^2 / (6 D_wet) at h = 0.1 cm) and one of 1000 h,
    w stays finite, within [w_res, 1], never rises at any node (drying from uniform w),
    and the water balance holds."""
    lat = build_box((0.8, 0.8, 0.4), 0.1, density=PAPER_CLAY.density)
    field = MoistureField(lat)
    p = field.params
    field.set_evaporating_faces(exposed_face_mask(lat, sealed=plane_face_mask(lat, 2, 0.0)))
    assert 10 * HOUR / (0.1 ** 2 / (6 * p.diffusivity_wet)) > 2000
    g = field.tet_edge_geometry
    assert g.min() >= -1e-15  # the M-matrix property the test leans on
    water0 = field.water()
    w_prev = field.to_numpy()
    for dt in [10 * HOUR] * 6 + [1000 * HOUR]:
        info = field.step(dt)
        w = field.to_numpy()
        assert np.all(np.isfinite(w))
        assert info["converged"]
        assert w.min() >= p.residual_moisture - 1e-9 and w.max() <= 1.0 + 1e-12
        assert np.all(w <= w_prev + 1e-9)
        w_prev = w
    assert (water0 - field.water()) - field.evaporated == pytest.approx(0.0, abs=1e-12 * water0)
    # after 1000 h everything sits at the air-dry moisture, where evaporation stops
    assert w.max() == pytest.approx(p.residual_moisture, abs=1e-3)


def _quarter_plate_rms(params, dt_h, h=0.2):
    """The quarter plate (5 x 1 x 0.4 cm, base and symmetry planes sealed) at cell h dried
    0-25 h in steps of dt_h: (RMS of its volume-weighted mean A(w) against the paper's A(t),
    its evaporating area)."""
    lat = build_box((5.0, 1.0, 0.4), h, density=PAPER_CLAY.density)
    sealed = plane_face_mask(lat, 2, 0.0) | plane_face_mask(lat, 1, 0.0) | plane_face_mask(lat, 0, 0.0)
    field = MoistureField(lat, params)
    field.set_evaporating_faces(exposed_face_mask(lat, sealed=sealed))
    steps = int(round(25.0 / dt_h))
    a = [field.mean_shrink_ratio()]
    for _ in range(steps):
        field.step(dt_h * HOUR)
        a.append(field.mean_shrink_ratio())
    t = np.arange(steps + 1) * dt_h
    return np.sqrt(np.mean((np.array(a) - PAPER_CLAY.shrink_ratio(t)) ** 2)), field.evaporating_area()


def test_plate_follows_the_paper_shrinkage_with_the_defaults():
    """Reference: the paper's A(t) (the 10 x 2 x 0.4 cm plate, cubic clamped at 0.89).
    The defaults were fitted so that the plate's volume-weighted mean of A(w) follows it
    with RMS 0.0029 over 0-25 h at h = 0.1 and 0.05 cm (docs/moisture.md); here the
    quarter plate (symmetry planes sealed) at h = 0.2 cm, 0.25 h steps, must stay within
    the issue's 0.003."""
    rms, area = _quarter_plate_rms(MoistureParams(), dt_h=0.25)
    assert area == pytest.approx(5.0 + 5 * 0.4 + 1 * 0.4, rel=1e-13)
    assert rms <= 0.003, rms


def test_the_papers_shrinkage_curve_ends_and_shape():
    """Reference: the paper's cubic A(t) (MODEL.md section 3) read against the water lost,
    w = 1 - t / t_lim: A(1) = 1 and A(0) = A(t_lim) = 0.89 (t_lim = 21.03 h, where the cubic
    meets the shrink limit), clipped outside [0, 1] like the linear law; it is monotone in w
    and shrinks more slowly per water lost than the linear law (slope 0.11) at both ends,
    faster in the middle: the paper's initial rate is its slowest and its curve flattens at
    the limit."""
    clay = PAPER_CLAY
    assert clay.limit_time() == pytest.approx(21.03, abs=0.01)
    ends = shrink_ratio([1.0, 1.3, 0.0, -0.5], clay, "paper")
    assert ends == pytest.approx([1.0, 1.0, 0.89, 0.89], abs=1e-12)
    w = np.linspace(0.0, 1.0, 2001)
    a = shrink_ratio(w, clay, "paper")
    assert np.all(np.diff(a) >= -1e-15)
    a3, a2, a1, a0 = clay.shrink_coefficients
    t = (1.0 - w[1:-1]) * clay.limit_time()
    assert a[1:-1] == pytest.approx(a0 + a1 * t + a2 * t ** 2 + a3 * t ** 3, abs=1e-14)
    lin = shrink_ratio(w, clay)
    slope = np.diff(a) / np.diff(w)  # dA/dw on each interval, at its midpoint wm
    wm = 0.5 * (w[1:] + w[:-1])
    assert np.all(slope[wm > 0.9] < 0.11) and np.all(slope[wm < 0.1] < 0.11)
    assert slope.max() > 0.11 and np.all(np.diff(lin) / np.diff(w) == pytest.approx(0.11))
    with pytest.raises(ValueError, match="shrinkage curve"):
        shrink_ratio(0.5, clay, "cubic")


def test_plate_follows_the_paper_shrinkage_with_the_papers_curve():
    """Reference: the paper's A(t). With the shrinkage curve read from A(t) itself
    (``curve = 'paper'``) the plate's fit no longer needs uniform drying: at the low
    diffusivity D = 3e-6 cm^2/s (constant, E = 3.7701e-6 cm/s refitted on this quarter
    plate at h = 0.2, docs/moisture.md 'The shrinkage curve'), a third of the lowest D the
    linear curve allows, the RMS over 0-25 h is 0.0027; the issue's bound is 0.003. With the
    linear curve the same law misses it (negative control: 0.0045)."""
    rms = {curve: _quarter_plate_rms(MoistureParams(diffusivity_wet=3e-6, diffusivity_decay=0.0,
                                                   evaporation_rate=3.7701e-6,
                                                   shrinkage_curve=curve), dt_h=0.1)[0]
           for curve in ("paper", "linear")}
    assert rms["paper"] <= 0.003, rms
    assert rms["linear"] > 0.004, rms


def test_spring_moisture_and_shrink_ratio():
    """Reference: MODEL.md section 10 (shrinkage linear in the water lost down to the
    shrink limit, none below): A(1) = 1, A(0.5) = 0.945, A(w <= 0) = 0.89; a spring's
    moisture is the mean of its two nodes'."""
    import taichi as ti
    assert shrink_ratio([1.0, 1.2, 0.5, 0.0, -0.4]) == pytest.approx([1.0, 1.0, 0.945, 0.89, 0.89], abs=1e-15)
    lat = build_box((0.6, 0.4, 0.4), 0.2, density=1.0)
    field = MoistureField(lat)
    w = np.random.default_rng(1).uniform(-0.5, 1.0, lat.node_count)
    field.set_moisture(w)
    sn = ti.ndarray(ti.i32, shape=lat.spring_nodes.shape)
    sn.from_numpy(lat.spring_nodes)
    out = ti.ndarray(ti.f64, shape=(lat.spring_count,))
    field.spring_moisture(sn, out)
    mean = 0.5 * (w[lat.spring_nodes[:, 0]] + w[lat.spring_nodes[:, 1]])
    assert np.array_equal(out.to_numpy(), mean)
    field.spring_shrink_ratio(sn, out)
    assert out.to_numpy() == pytest.approx(shrink_ratio(mean, PAPER_CLAY), abs=1e-15)
    paper = MoistureField(lat, MoistureParams(shrinkage_curve="paper"))
    paper.set_moisture(w)
    paper.spring_shrink_ratio(sn, out)
    assert out.to_numpy() == pytest.approx(shrink_ratio(mean, PAPER_CLAY, "paper"), abs=1e-14)


def test_steps_are_bit_reproducible():
    """Reference: blocked serial reductions and per-node gathers, no float atomics."""
    lat = build_box((0.8, 0.6, 0.4), 0.1, density=1.0)
    runs = []
    for _ in range(2):
        field = MoistureField(lat)
        for _ in range(5):
            field.step(HOUR)
        runs.append((field.to_numpy(), field.evaporated))
    assert np.array_equal(runs[0][0], runs[1][0]) and runs[0][1] == runs[1][1]


def test_params_are_checked_and_defaults_are_published_values():
    """D(w) of the defaults stays within the published 1e-5..1e-4 cm^2/s for clay bodies
    (to 10 %) over the shrinkage range 0 <= w <= 1, and falls as the clay dries."""
    p = MoistureParams()
    d = p.diffusivity(np.linspace(0, 1, 11))
    assert np.all(np.diff(d) > 0) and d.max() <= 1e-4 and d.min() >= 0.9e-5
    assert p.evaporation_factor(p.critical_moisture) == 1.0 and p.evaporation_factor(p.residual_moisture) == 0.0
    for bad in (dict(diffusivity_wet=0.0), dict(diffusivity_decay=-1.0), dict(evaporation_rate=-1e-6),
                dict(critical_moisture=-1.0, residual_moisture=-0.5), dict(picard_tol=0.0)):
        with pytest.raises(ValueError):
            dataclasses.replace(p, **bad)
    lat = build_box((0.4, 0.4, 0.4), 0.2, density=1.0)
    field = MoistureField(lat)
    with pytest.raises(ValueError):
        field.set_conducting_tets(np.ones(3, dtype=bool))
    with pytest.raises(ValueError):
        field.step(0.0)
