"""The paper's measured clay (MODEL.md section 3). Reference: the paper's formulas,
evaluated by hand; tolerances are the rounding of the printed values."""
import math

import numpy as np
import pytest

from tacrack.physics.material import PAPER_CLAY as clay, threshold_spread


def test_shrink_ratio_values():
    assert clay.shrink_ratio(0.0) == 1.0
    # 0.000014*8000 - 0.00041*400 - 0.0028*20 + 1 = 0.892 exactly (to rounding)
    assert clay.shrink_ratio(20.0) == pytest.approx(0.892, abs=1e-12)


def test_shrink_limit_reached_at_21_03_h_and_kept():
    t_lim = clay.limit_time()
    assert t_lim == pytest.approx(21.03, abs=0.005)  # printed to 2 decimals
    # the cubic has its minimum 0.8889 at 22.5 h and rises after: A must not follow it
    t = np.linspace(t_lim, 80.0, 500)
    assert np.all(clay.shrink_ratio(t) == 0.89)
    assert float(clay.shrink_ratio(t_lim - 0.05)) > 0.89
    # monotone non-increasing over the whole curve
    a = clay.shrink_ratio(np.linspace(0, 80, 2001))
    assert np.all(np.diff(a) <= 0)


def test_stiffness_values():
    assert clay.stiffness(1.0) == pytest.approx(2.07e4, rel=1e-12)
    assert clay.stiffness(0.89) == pytest.approx(2.44e5, rel=5e-4)  # 2.4407e5 printed as 2.44e5


def test_stiffness_scales_with_cell_size():
    # k(h) = K(A) h / h_ref keeps E = 1.8 k / h constant
    assert clay.stiffness(1.0, 0.2) == pytest.approx(2.07e4 / 2, rel=1e-12)


def test_critical_elongation_values():
    assert clay.critical_elongation(1.0) == pytest.approx(2.188, abs=5e-4)
    # the formula gives 1.08846; the issue prints 1.089 (MODEL.md: 1.089): within 1e-3
    assert clay.critical_elongation(0.95) == pytest.approx(1.089, abs=1e-3)
    assert clay.critical_elongation(0.89) == pytest.approx(1.0507, abs=5e-5)


def test_onset_of_held_surface_is_11_1_h():
    # MODEL.md section 3: 1/A first exceeds C(A) at A = 0.9376, t = 11.1 h
    a = clay.onset_shrink_ratio()
    assert a == pytest.approx(0.9376, abs=5e-5)
    assert clay.time_of_ratio(a) == pytest.approx(11.096, abs=1e-3)


def test_threshold_spread_is_seeded_and_bounded():
    a = threshold_spread(1000, 0.1, seed=3)
    b = threshold_spread(1000, 0.1, seed=3)
    c = threshold_spread(1000, 0.1, seed=4)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a.min() >= -0.1 and a.max() <= 0.1
    assert np.all(threshold_spread(10, 0.0, seed=1) == 0.0)
    with pytest.raises(ValueError):
        threshold_spread(10, -0.1, seed=1)


# --- the spread with a correlation length (drying.spread_length) --------------------------

def _midpoints(h):
    from tacrack.physics.lattice import build_box
    lat = build_box((2.0, 2.0, 0.5), h, density=1.0)
    sn = lat.spring_nodes
    return lat, 0.5 * (lat.node_position[sn[:, 0]] + lat.node_position[sn[:, 1]])


def test_correlated_spread_shares_draws_within_its_length_and_keeps_the_marginal():
    """Reference: xi uniform in [-s, s] per block (mean 0, variance s^2 / 3); springs whose
    midpoints fall in one block of the fixed grid share it, so the number of distinct values
    is the number of blocks the body touches, whatever h is."""
    from tacrack.physics.material import correlated_spread, threshold_spread
    s, length = 0.1, 0.4
    counts = {}
    for h in (0.125, 0.0625):
        lat, mid = _midpoints(h)
        xi = correlated_spread(mid, s, 7, length)
        assert np.all(np.abs(xi) <= s)
        values = np.unique(xi)
        counts[h] = len(values)
        # blocks of 0.4 cm over a 2 x 2 x 0.5 cm body, grid shifted: 5-6 x 5-6 x 2-3 of them
        assert 5 * 5 * 2 <= len(values) <= 6 * 6 * 3
        # neighbouring springs (sharing a node) mostly share a draw; i.i.d. ones never do
        sn = lat.spring_nodes
        first = {}
        same = tot = 0
        for k, (a, b) in enumerate(sn[:4000]):
            for n in (a, b):
                if n in first:
                    tot += 1
                    same += xi[first[n]] == xi[k]
                else:
                    first[n] = k
        iid = threshold_spread(len(sn), s, 7)
        assert same / tot > 0.5 and len(np.unique(iid)) == len(sn)
    assert counts[0.125] == counts[0.0625]  # the same blocks at both resolutions
    # the marginal over many blocks: mean 0 and variance s^2/3 within 5 standard errors
    rng_mid = np.random.default_rng(0).random((200000, 3)) * 40.0
    draws = np.unique(correlated_spread(rng_mid, s, 3, 0.4))
    n = len(draws)
    assert n > 50000
    assert abs(draws.mean()) < 5 * s / np.sqrt(3 * n)
    assert abs(draws.var() - s * s / 3) < 5 * s * s * np.sqrt(4 / 45 / n)  # var of U^2: 4 s^4 / 45
    # same seed, same field; another seed, another one
    _, mid = _midpoints(0.125)
    assert np.array_equal(correlated_spread(mid, s, 7, length), correlated_spread(mid, s, 7, length))
    assert not np.array_equal(correlated_spread(mid, s, 7, length), correlated_spread(mid, s, 8, length))


def test_model_takes_the_correlated_spread_only_when_asked():
    from tacrack.model import build_model
    from tacrack.physics.material import correlated_spread, threshold_spread
    from tacrack.scenes import local_cube, with_changes
    from tacrack.physics.geometry import build_body
    cfg = with_changes(local_cube("tiny"), size=(2.0, 2.0, 2.0))
    lat, cfg = build_body(cfg.validate(), None)
    m = build_model(lat, cfg)
    assert np.array_equal(m.spring_spread, threshold_spread(lat.spring_count, 0.1, cfg.seed))
    cfg2 = with_changes(cfg, **{"drying.spread_length": 0.4})
    m2 = build_model(lat, cfg2.validate())
    sn = lat.spring_nodes
    mid = 0.5 * (lat.node_position[sn[:, 0]] + lat.node_position[sn[:, 1]])
    assert np.array_equal(m2.spring_spread, correlated_spread(mid, 0.1, cfg.seed, 0.4))
