"""f32 storage of what the tangent product streams (``solver.tangent_precision = 'f32'``).

Reference: the same arithmetic in f64 storage. Storing a value v in f32 rounds it to
v (1 + e) with |e| <= 2^-24 (round to nearest), and every sum stays f64, so the bounds
below follow from counting the rounded factors in each term (f64 rounding, ~1e-16, is
far below them)."""
import numpy as np
import pytest
import taichi as ti

from _helpers import dry_all_uniformly, free_config, hold
from tacrack.config import SceneConfig, SolverConfig
from tacrack.model import build_model
from tacrack.physics.lattice import build_box
from tacrack.solvers.ops import Mechanics
from tacrack.solvers.static import relax
from tacrack.state import new_state

U32 = 2.0 ** -24
"""unit roundoff of f32"""


def _dried_glued_box():
    """A 2 x 2 x 1 cm box at h = 0.25, glued base, gravity, every spring dried 15 h: the
    glued base keeps the shrinkage from being a similarity, so springs are stretched and
    compressed in every direction (ha of both signs)."""
    cfg = free_config((2.0, 2.0, 1.0), 0.25, gravity=True)
    lat = build_box(cfg.size, cfg.cell_size, density=cfg.clay.density)
    model = build_model(lat, cfg)
    state = new_state(model)
    m32 = Mechanics(model, state, precision="f32")
    m64 = Mechanics(model, state, precision="f64")
    hold(m64, (model.x_rest[:, 2] < 1e-9).astype(np.int32) * 7)
    dry_all_uniformly(m64, 15.0)
    return model, m32, m64, lat.spring_nodes


def test_storage_is_f32_and_the_tangent_product_within_its_rounding_bound():
    model, m32, m64, sn = _dried_glued_box()
    relax(m64, tolerance=1e-6)  # a strained equilibrium: tensions of both signs
    m32.geometry()
    m64.geometry()
    assert m32.spring_dir.to_numpy().dtype == np.float32
    assert m32.spring_ha.to_numpy().dtype == np.float32
    rng = np.random.default_rng(3)
    p_np = rng.standard_normal((model.node_count, 3))
    p = ti.Vector.ndarray(3, ti.f64, shape=model.node_count)
    p.from_numpy(p_np)
    q32 = ti.Vector.ndarray(3, ti.f64, shape=model.node_count)
    q64 = ti.Vector.ndarray(3, ti.f64, shape=model.node_count)
    m32.tangent_apply(p, q32, 0.0)
    m64.tangent_apply(p, q64, 0.0)
    diff = np.linalg.norm(q32.to_numpy() - q64.to_numpy(), axis=1)
    # per spring term ha dp + hb d (d . dp): ha rounded once (<= u |ha| |dp|), hb once and
    # d twice (|d| = 1, each component within u): <= 3 u |hb| |dp| to first order; 4 u
    # covers the second-order terms. A node's bound is the sum over its springs.
    ha, hb = m64.spring_ha.to_numpy(), m64.spring_hb.to_numpy()
    dp = np.linalg.norm(p_np[sn[:, 0]] - p_np[sn[:, 1]], axis=1)
    term = (np.abs(ha) + 4.0 * np.abs(hb)) * dp * U32
    bound = np.zeros(model.node_count)
    np.add.at(bound, sn[:, 0], term)
    np.add.at(bound, sn[:, 1], term)
    held = model.x_rest[:, 2] < 1e-9
    assert np.all(diff[held] == 0.0)  # held rows are zero in both
    assert np.all(diff <= bound + 1e-14 * np.abs(q64.to_numpy()).sum(axis=1))
    assert diff.max() > 0.0  # the rounding is there: the storage really is f32


def test_f32_equilibrium_meets_the_tolerance_under_f64_forces():
    """The f32 relaxation's stopping test uses forces along f32-rounded directions; at its
    positions the exact (f64) residual exceeds its own by at most the directions' rounding:
    per node sum |t_s| |dd_s| with |dd_s| <= sqrt(3) u."""
    tol = 1e-6
    model, m32, m64, sn = _dried_glued_box()
    r32 = relax(m32, tolerance=tol)
    assert r32.residual <= tol
    res32, scale32 = m32.forces()
    m64.geometry()
    res64, scale64 = m64.forces()
    t = np.abs(m64.spring_tension.to_numpy())
    per_node = np.zeros(model.node_count)
    np.add.at(per_node, sn[:, 0], t * np.sqrt(3.0) * U32)
    np.add.at(per_node, sn[:, 1], t * np.sqrt(3.0) * U32)
    free = model.x_rest[:, 2] >= 1e-9
    delta = np.sqrt(np.mean(per_node[free] ** 2))
    assert res64 <= res32 + delta  # so the exact residual meets tol + delta / scale
    assert res64 != res32  # the directions really are rounded
    assert abs(scale64 / scale32 - 1.0) < 1e-5
    # and the f64 relaxation from the f32 one's rest needs at most a step or two more
    r64 = relax(m64, tolerance=tol)
    assert r64.newton_iterations <= 2


def test_unknown_precision_is_refused():
    with pytest.raises(ValueError, match="tangent_precision"):
        SceneConfig(name="t", size=(1.0, 1.0, 1.0), cell_size=0.5,
                    solver=SolverConfig(tangent_precision="f16")).validate()


@pytest.mark.parametrize("precision", ["f64", "f32"])
def test_clamping_the_tangent_in_place_equals_the_clamped_geometry_bit_for_bit(precision):
    """Reference: ``geometry(clamp=True)`` (the whole pass, ha = k max(0, 1 - L/l), hb = k -
    ha). ``clamp_tangent`` after the exact ``geometry()`` at the same positions must store
    the same ha and hb, bit for bit, in both storages; the strained box has compressed
    springs (ha < 0), so the clamp has work to do."""
    model, m32, m64, _ = _dried_glued_box()
    relax(m64, tolerance=1e-6)
    m = m32 if precision == "f32" else m64
    m.geometry()
    exact = m.spring_ha.to_numpy()
    assert (exact < 0).sum() > 10 and (exact > 0).sum() > 10
    m.clamp_tangent()
    ha, hb = m.spring_ha.to_numpy(), m.spring_hb.to_numpy()
    m.geometry(clamp=True)
    assert np.array_equal(ha, m.spring_ha.to_numpy())
    assert np.array_equal(hb, m.spring_hb.to_numpy())
    assert np.all(ha >= 0) and not np.array_equal(ha, exact)
