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
