"""Slower evaporation inside narrow cracks (``moisture.crack_boundary_layer``; the paper's
second future item). References: the fin solution of vapour diffusion in a slot, solved
here independently by finite differences; exact depths and openings of a cut whose
geometry is known; the water balance (lost = evaporated) with weighted faces."""
import math

import numpy as np
import pytest

from tacrack.physics.moisture import narrow_crack_factor
from tacrack.scenes import get_scene, with_changes
from tacrack.simulation import Simulation


def test_factor_is_the_fin_solution_of_vapour_in_a_slot():
    # vapour concentration c in a slot of width delta, walls at the surface's resistance
    # l / D_v: delta c'' = 2 (c - 1) / l (c normalised: 0 in the air at the mouth, 1 at
    # saturation), c(0) = 0, closed bottom c'(L) = 0 at L = 20 lambda. The wall flux over
    # the outer surface's is 1 - c. Second differences with dz = lambda / 200: the decay
    # rate is off by (dz / lambda)^2 / 12 = 2e-6 relative, so over z <= 5 lambda the flux
    # is within ~1e-5 of exp(-z / lambda); we allow 1e-4.
    delta, ell = 0.02, 2.0
    lam = math.sqrt(delta * ell / 2.0)
    m = 4000
    dz = 20.0 * lam / m
    k = 2.0 / (delta * ell) * dz * dz
    # unknowns c_1 .. c_m (c_0 = 0); row i: c_{i-1} - (2 + k) c_i + c_{i+1} = -k; ghost
    # c_{m+1} = c_{m-1} for the closed bottom
    main = np.full(m, -(2.0 + k))
    lower = np.ones(m - 1)
    upper = np.ones(m - 1)
    lower[-1] = 2.0
    rhs = np.full(m, -k)
    # Thomas algorithm
    for i in range(1, m):
        w = lower[i - 1] / main[i - 1]
        main[i] -= w * upper[i - 1]
        rhs[i] -= w * rhs[i - 1]
    c = np.zeros(m)
    c[-1] = rhs[-1] / main[-1]
    for i in range(m - 2, -1, -1):
        c[i] = (rhs[i] - upper[i] * c[i + 1]) / main[i]
    z = dz * np.arange(1, m + 1)
    near = z <= 5.0 * lam
    fd = 1.0 - c[near]
    ours = narrow_crack_factor(z[near], np.full(near.sum(), delta), ell)
    assert np.max(np.abs(ours - fd)) < 1e-4
    assert ours[-1] < 0.01  # the test reaches deep enough to see the decay


def test_factor_limits():
    z = np.array([0.0, 0.1, 0.1, np.inf, 0.0])
    d = np.array([0.0, 0.0, 0.01, 0.01, 0.05])
    f = narrow_crack_factor(z, d, 2.0)
    assert f[0] == 1.0 and f[4] == 1.0  # the mouth sees the air
    assert f[1] == 0.0  # closed below the mouth
    assert f[2] == pytest.approx(math.exp(-0.1 / 0.1))  # lambda = sqrt(0.01 * 2 / 2)
    assert f[3] == 0.0  # sealed from the air
    assert np.all(narrow_crack_factor(z, d, 0.0) == 1.0)  # off: the full rate everywhere


def _cut_layer(boundary_layer, delta):
    """The tiny layer (4 x 4 x 0.5 cm, h = 0.25, top face dries) cut through along the
    cell column 7 < x / h < 8 (every spring spanning it broken), the half beyond moved
    by ``delta`` in x: a crack of known opening whose walls reach the top face."""
    cfg = with_changes(get_scene("layer", "tiny"), hours=0.0,
                       **{"drying.model": "diffusion",
                          "moisture.crack_boundary_layer": boundary_layer})
    sim = Simulation(cfg)
    lat = sim.lattice
    h = lat.cell_size
    xr = sim.model.x_rest
    a, b = lat.spring_nodes.T
    lo, hi = np.minimum(xr[a, 0], xr[b, 0]), np.maximum(xr[a, 0], xr[b, 0])
    cut = np.nonzero((lo < 7.5 * h) & (hi > 7.5 * h))[0]
    sim.break_springs(cut)
    x = sim.state.pull("x").copy()
    x[xr[:, 0] > 7.5 * h, 0] += delta
    sim.state.set("x", x)
    sim.moisture.update_masks()
    return sim


def test_crack_walls_get_the_factor_of_their_depth_and_opening():
    ell, delta = 2.0, 0.01
    sim = _cut_layer(ell, delta)
    lat, st = sim.lattice, sim.state
    h = lat.cell_size
    xr = sim.model.x_rest
    mask = (st.face_intact_tets == 1) & sim.model.face_dries
    weight = sim.moisture.crack_wall_weights(mask)
    wall = mask & (lat.face_tet_count == 2)
    fx = xr[lat.face_nodes[wall], 0]
    # the walls are the faces on the planes x = 7 h and x = 8 h
    assert wall.sum() > 0
    assert np.allclose(fx, np.round(fx[:, :1] / h) * h) and set(np.round(fx[:, 0] / h)) == {7.0, 8.0}
    # depth: from the top face (z = 0.5) straight up the wall, T - z exactly (every path to
    # the top must climb T - z and no spring is shorter than its climb); opening: the cell
    # edges along x across the gap are delta longer than their rest length h
    depth = (0.5 - xr[lat.face_nodes[wall], 2]).mean(axis=1)
    lam = math.sqrt(delta * ell / 2.0)
    assert np.allclose(weight[wall], np.exp(-depth / lam), rtol=1e-9, atol=1e-15)
    assert np.all(weight[mask & (lat.face_tet_count == 1)] == 1.0)  # the top face
    # the evaporating area falls by the walls' lost share
    full = sim.moisture.face_area[mask].sum()
    expected = full - (sim.moisture.face_area[wall] * (1.0 - weight[wall])).sum()
    assert sim.moisture.evaporating_area() == pytest.approx(expected, rel=1e-12)
    assert sim.moisture.evaporating_area() < full - 0.5 * sim.moisture.face_area[wall].sum()


def test_a_wider_crack_evaporates_deeper_and_off_means_the_full_rate():
    narrow = _cut_layer(2.0, 0.005).moisture.evaporating_area()
    wide = _cut_layer(2.0, 0.05).moisture.evaporating_area()
    off = _cut_layer(0.0, 0.05)
    lat, st = off.lattice, off.state
    mask = (st.face_intact_tets == 1) & off.model.face_dries
    assert narrow < wide < off.moisture.evaporating_area()
    assert off.moisture.evaporating_area() == pytest.approx(off.moisture.face_area[mask].sum(), rel=1e-12)


def test_water_balance_holds_with_narrow_cracks():
    cfg = with_changes(get_scene("layer", "tiny"),
                       **{"drying.model": "diffusion", "moisture.crack_boundary_layer": 2.0})
    sim = Simulation(cfg)
    w0 = sim.moisture.water()
    res = sim.run()
    assert res.frames[-1].broken_springs > 0
    mask = (sim.state.face_intact_tets == 1) & sim.model.face_dries
    # the walls evaporate less than their area: the weights were in use
    assert sim.moisture.evaporating_area() < sim.moisture.face_area[mask].sum()
    lost = w0 - sim.moisture.water()
    # as tests/test_drying_diffusion.py: each step books its solved system's flux
    assert lost > 0.1 * w0
    assert abs(lost - sim.moisture.evaporated) <= 1e-10 * w0
