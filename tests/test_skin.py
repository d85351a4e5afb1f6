"""The dried skin of a physical depth (``drying.skin_depth``, tacrack.physics.skin).

References: closed-form geometry (the depth of a node of a box below its drying faces is its
distance to the nearest of them, the base on the table sealed; shortest paths along the
lattice's edges to a plane run along its axis, so the lattice metric gives it exactly), the
weights' definition evaluated by hand for the layers of a box, and the paper's model itself,
which the skin model must reproduce bit for bit at the paper's cell with S = h / 2."""
import numpy as np
import pytest

from tacrack.config import ConfigError
from tacrack.physics import skin
from tacrack.scenes import get_scene, with_changes
from tacrack.simulation import Simulation

TINY = get_scene("cube", "tiny")


def _box(n_cells: float, h: float, s: float, hours: float = 0.0, **more):
    cfg = with_changes(TINY, size=(n_cells * h,) * 3, cell_size=h, hours=hours,
                       **{"drying.skin_depth": s, **more})
    return Simulation(cfg)


def test_depths_are_the_distance_to_the_nearest_drying_face():
    """Depth below the five drying faces (the base sits on the table and is sealed), inf
    past depth_limit: exact to round-off (sums of h along an axis)."""
    h, s = 0.25, 0.4
    sim = _box(8, h, s)
    x = sim.model.x_rest
    lo, hi = x.min(0), x.max(0)
    dist = np.minimum.reduce([x[:, 0] - lo[0], hi[0] - x[:, 0], x[:, 1] - lo[1],
                              hi[1] - x[:, 1], hi[2] - x[:, 2]])
    limit = skin.depth_limit(s, h)
    want = np.where(dist <= limit + 1e-9, dist, np.inf)
    got = sim.state.node_skin_depth
    assert np.array_equal(np.isinf(got), np.isinf(want))
    fin = np.isfinite(want)
    assert fin.sum() > 0 and np.abs(got[fin] - want[fin]).max() < 1e-12
    assert limit == pytest.approx(s + 2 * h)


@pytest.mark.parametrize("h, s", [(0.25, 0.4), (0.125, 0.4), (0.4, 0.2)])
def test_weights_of_the_layers_under_the_top_face(h, s):
    """In-plane springs of the layer k cells under the top face, away from the side faces,
    weigh the share of [k h - h / 2, k h + h / 2] (cut at 0) inside [0, S]."""
    sim = _box(12, h, s)
    x, sn = sim.model.x_rest, sim.lattice.spring_nodes
    lo, hi = x.min(0), x.max(0)
    a, b = x[sn[:, 0]], x[sn[:, 1]]
    flat = np.abs(a[:, 2] - b[:, 2]) < 1e-9
    # farther than 4 cells from the sides: the top face is the nearest for layers 0..4
    inner = np.all((np.minimum(a[:, :2], b[:, :2]) > lo[:2] + 4 * h + 1e-9) &
                   (np.maximum(a[:, :2], b[:, :2]) < hi[:2] - 4 * h - 1e-9), axis=1)
    for k in range(5):
        on = flat & inner & (np.abs(hi[2] - a[:, 2] - k * h) < 1e-9)
        assert on.sum() > 0
        lo_k, hi_k = max(k * h - h / 2, 0.0), k * h + h / 2
        want = max(min(hi_k, s) - lo_k, 0.0) / (hi_k - lo_k)
        assert np.abs(sim.state.spring_skin[on] - want).max() < 1e-12, k
    # the springs of the exposed faces weigh 1 wherever S >= h / 2
    assert (sim.state.spring_skin[sim.state.spring_surface] == 1.0).all()


def test_at_the_papers_cell_with_half_a_cell_the_skin_is_the_papers_surface():
    """h = 0.4 cm, S = 0.2 cm: only the springs of exposed faces weigh anything, and the run
    is the surface model's bit for bit (positions and broken springs at 16 h, past onset)."""
    runs = []
    for s in (0.0, 0.2):
        sim = Simulation(with_changes(TINY, cell_size=0.4, hours=16.0,
                                      **{"drying.skin_depth": s}))
        res = sim.run()
        runs.append((sim.mech.x.to_numpy(), sim.state.spring_broken.copy(), res.first_break_h))
        if s:
            assert np.array_equal(sim.state.spring_skin > 0, sim.state.spring_surface)
    (x0, b0, t0), (x1, b1, t1) = runs
    assert b0.sum() > 0 and t0 == t1
    assert np.array_equal(b0, b1) and np.array_equal(x0, x1)


def test_crack_walls_raise_weights_and_start_their_own_clocks():
    """Breaking a plane of springs through the middle of a box: the new wall's nodes are at
    depth 0, the depths kept up to date near the break equal the depths recomputed from
    scratch, springs that were dry (outer skin) keep their first clock and take the wall's
    as a second, and springs that were wet take the wall's as their first."""
    h, s = 0.25, 0.4
    sim = _box(8, h, s)
    st, lat = sim.state, sim.lattice
    x, sn = sim.model.x_rest, lat.spring_nodes
    before1, before2 = st.spring_skin.copy(), st.spring_skin2.copy()
    mid = 1.125  # between the node planes x = 1 and 1.25: every spring of that cell layer
    cut = np.nonzero(np.minimum(x[sn[:, 0], 0], x[sn[:, 1], 0]) < mid - 1e-9)[0]
    cut = cut[np.maximum(x[sn[cut, 0], 0], x[sn[cut, 1], 0]) > mid + 1e-9]
    st.t = 5.0
    sim.break_springs(cut)
    depth = st.node_skin_depth
    fresh = skin.node_depths(sn, lat.spring_rest_length, st.spring_alive, sim._skin._sources(),
                             sim._skin.limit)
    assert np.array_equal(np.isinf(depth), np.isinf(fresh))
    fin = np.isfinite(fresh)
    assert np.abs(depth[fin] - fresh[fin]).max() < 1e-12
    wall = (np.abs(x[:, 0] - (mid - h / 2)) < 1e-9) | (np.abs(x[:, 0] - (mid + h / 2)) < 1e-9)
    assert wall.sum() > 0 and (depth[wall] == 0.0).all()
    raised_first = (before1 == 0) & (st.spring_skin > 0)
    raised_later = (before1 > 0) & (st.spring_skin2 > before2)
    assert raised_first.sum() > 0 and raised_later.sum() > 0
    assert (st.spring_exposed_time[raised_first] == 5.0).all()
    assert (st.spring_exposed_time2[raised_later] == 5.0).all()
    assert (st.spring_exposed_time[before1 > 0] == 0.0).all()  # the outer skin's clock stays
    assert (st.spring_skin >= before1).all()  # weights never fall


def test_a_spring_dries_by_its_weight():
    """A = 1 - f (1 - A_paper(t)) for the first clock (closed form from the paper's cubic)."""
    h, s = 0.25, 0.4
    sim = _box(8, h, s, hours=0.0)
    sim.mech.dry(6.0, incremental=False)  # L = L0 A: A itself is read back
    f = sim.state.spring_skin
    a = sim.state.pull("spring_ratio_a")
    a_paper = float(sim.config.clay.shrink_ratio(6.0))
    part = (f > 0) & (f < 1)
    assert part.sum() > 0
    assert np.abs(a[part] - (1 - f[part] * (1 - a_paper))).max() < 1e-12
    assert np.abs(a[f == 1] - a_paper).max() < 1e-12 and (a[f == 0] == 1.0).all()


def test_skin_depth_is_refused_with_the_diffusion_model_and_below_zero():
    with pytest.raises(ConfigError, match="skin_depth"):
        with_changes(TINY, **{"drying.skin_depth": 0.2, "drying.model": "diffusion"}).validate()
    with pytest.raises(ConfigError, match="skin_depth"):
        with_changes(TINY, **{"drying.skin_depth": -0.1}).validate()


def test_the_skin_scene_file():
    """demos/cube_skin.json: the default cube with a 0.2 cm skin and the gauge threshold."""
    from pathlib import Path
    from tacrack import api
    cfg = api.load_scene(Path(__file__).parent.parent / "demos" / "cube_skin.json").validate()
    assert cfg.drying.skin_depth == 0.2 and cfg.drying.threshold_scaling == "gauge"
    assert cfg.drying.model == "surface" and cfg.cell_size == get_scene("cube").cell_size
