"""drying.model = 'diffusion' in the drying loop. References: conservation of water
(lost = evaporated, also while cracks open and the evaporating surface changes), the
coupling rule A = A_lim + (1 - A_lim) clip(w, 0, 1) with A never rising, and the
moisture field's sealed faces (the dish's floor, the held sides)."""
import numpy as np
import pytest

from tacrack.scenes import get_scene, with_changes
from tacrack.simulation import Simulation


def _layer(**changes):
    return with_changes(get_scene("layer", "tiny"), **{"drying.model": "diffusion", **changes})


def test_water_balance_holds_while_cracks_open():
    sim = Simulation(_layer())
    w0 = sim.moisture.water()
    res = sim.run()
    assert res.frames[-1].broken_springs > 0  # the evaporating surface changed on the way
    lost = w0 - sim.moisture.water()
    # each step books exactly the flux of its solved system; the sums are of O(100) terms
    # of size <= water, so the balance closes to ~1e-13 of the water (we allow 1e-10)
    assert lost > 0.1 * w0
    assert abs(lost - sim.moisture.evaporated) <= 1e-10 * w0
    assert res.frames[-1].mean_moisture == pytest.approx(sim.moisture.water() / sim.moisture.node_volume.sum())


def _dried_before_breaking(**changes):
    """The tiny layer after 8 h (before its first break, 19 h): the run, each spring's mean
    nodal moisture and its A."""
    sim = Simulation(_layer(hours=8.0, **changes))
    sim.run()
    assert not sim.state.spring_broken.any()
    w = sim.state.pull("node_moisture")
    sn = sim.lattice.spring_nodes
    return sim, 0.5 * (w[sn[:, 0]] + w[sn[:, 1]]), sim.state.pull("spring_ratio_a")


def test_every_spring_follows_its_local_moisture():
    sim, w_spring, a = _dried_before_breaking()
    clay, sn = sim.config.clay, sim.lattice.spring_nodes
    expected = clay.shrink_limit + (1 - clay.shrink_limit) * np.clip(w_spring, 0, 1)
    # moisture only falls here, so A(w) is also the running minimum the kernel keeps
    assert np.allclose(a, expected, rtol=0, atol=1e-15)
    # the drying front has moved in: the floor's springs have dried too, less than the top
    z = sim.model.x_rest[:, 2]
    top = (z[sn[:, 0]] > 0.49) & (z[sn[:, 1]] > 0.49)
    floor = (z[sn[:, 0]] < 1e-9) & (z[sn[:, 1]] < 1e-9)
    assert a[floor].max() < 1.0 and a[top].mean() < a[floor].mean()


def test_springs_follow_the_papers_shrinkage_curve_of_their_moisture():
    """moisture.shrinkage_curve = 'paper': a spring at mean moisture w takes the paper's A(t)
    (the cubic 1 + a1 t + a2 t^2 + a3 t^3, MODEL.md section 3) at t = (1 - w) t_lim, t_lim the
    hour the cubic reaches 0.89; evaluated here from the coefficients, to round-off (the
    kernel's Horner form against the plain powers: a few ulp)."""
    sim, w_spring, a = _dried_before_breaking(**{"moisture.shrinkage_curve": "paper"})
    clay = sim.config.clay
    a3, a2, a1, a0 = clay.shrink_coefficients
    t = (1.0 - np.clip(w_spring, 0, 1)) * clay.limit_time()
    expected = np.maximum(a0 + a1 * t + a2 * t ** 2 + a3 * t ** 3, clay.shrink_limit)
    assert np.allclose(a, expected, rtol=0, atol=1e-14)
    assert a.min() < 0.999  # the curve was exercised, not only its wet end
    # the same moisture under the linear law shrinks the springs differently
    linear = clay.shrink_limit + (1 - clay.shrink_limit) * np.clip(w_spring, 0, 1)
    assert np.abs(a - linear).max() > 1e-3


def test_sealed_faces_do_not_evaporate():
    sim = Simulation(_layer(hours=0.0))
    # only the top face (4 x 4 cm) evaporates: the floor lies on the dish, the sides are cuts
    assert sim.moisture.evaporating_area() == pytest.approx(16.0, rel=1e-12)
