"""A base that slips (support.base_shear_strength): the capped friction anchor is a
conservative force law, the return mapping keeps every anchor at or below its cap, and
the relaxed lattice is in equilibrium with it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tacrack.physics import supports
from tacrack.scenes import SOLVER_DEFAULT, get_scene, with_changes
from tacrack.simulation import Simulation


def _layer(tau: float, hours: float = 22.0):
    # the local policy these tests were written with (the layer breaks sequentially now);
    # what they check, the anchors' force law and caps, does not depend on the policy
    return with_changes(get_scene("layer", "tiny"), size=(2.0, 2.0, 0.5), hours=hours,
                        solver=SOLVER_DEFAULT,
                        **{"support.kind": "resting", "support.base_shear_strength": tau})


def test_capped_anchor_force_is_minus_the_energy_gradient():
    """Reference: a conservative force law, F = -dE/dx. Anchors are offset so that some
    pull below their cap and some at it. The energy is only C1 (the table contact's and
    the cap's second derivatives jump), so a central difference that crosses a kink errs
    by O(k eps |v|^2), not O(eps^2): with eps = 1e-8 cm that is below 1e-6 of F . v, and
    the rounding of E (1e-14 of ~1e3 erg over 2 eps) below 1e-6 too: tolerance 1e-5."""
    sim = Simulation(_layer(2000.0))
    m, st = sim.model, sim.state
    rng = np.random.default_rng(1)
    base = np.nonzero(m.node_anchor_k > 0)[0]
    anchor = st.pull("node_anchor")
    reach = m.node_anchor_cap[base] / m.node_anchor_k[base]  # offset at which the cap is reached
    ang = rng.uniform(0, 2 * np.pi, len(base))
    offs = (reach * rng.uniform(0.3, 3.0, len(base)))[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
    anchor[base, :2] += offs
    st.set("node_anchor", anchor)
    pull = m.node_anchor_k[base] * np.linalg.norm(offs, axis=1)
    capped = pull > m.node_anchor_cap[base]
    assert 0.2 < capped.mean() < 0.95  # both regimes present
    x0 = st.pull("x") + rng.normal(size=anchor.shape) * 1e-4  # off the rest state
    fixed = st.node_fixed()
    free = np.stack([(fixed >> c) & 1 == 0 for c in range(3)], axis=1)  # free components
    v = rng.normal(size=x0.shape) * free
    st.set("x", x0)
    sim.mech.geometry()
    sim.mech.forces()
    f = sim.mech.force.to_numpy()
    eps = 1e-8

    def energy(x):
        st.set("x", x)
        sim.mech.geometry()
        return sim.mech.energy()
    de = (energy(x0 + eps * v) - energy(x0 - eps * v)) / (2 * eps)
    st.set("x", x0)
    assert de == pytest.approx(-(f * v).sum(), rel=1e-5)


def test_slip_anchors_return_mapping():
    """After the return mapping every anchor's elastic pull is at most its cap, the ones
    that slipped pull exactly the cap, and the pull's direction is unchanged."""
    rng = np.random.default_rng(2)
    n = 200
    x = rng.normal(size=(n, 3))
    anchor = x + rng.normal(size=(n, 3)) * 0.1
    k = np.full(n, 50.0)
    cap = rng.uniform(0.5, 5.0, size=n)
    new, slipped = supports.slip_anchors(x, anchor, k, cap)
    d0, d1 = x[:, :2] - anchor[:, :2], x[:, :2] - new[:, :2]
    p0, p1 = k * np.linalg.norm(d0, axis=1), k * np.linalg.norm(d1, axis=1)
    assert np.array_equal(slipped, p0 > cap)
    assert np.all(p1 <= cap * (1 + 1e-12))
    assert np.allclose(p1[slipped], cap[slipped], rtol=1e-12)
    assert np.array_equal(new[~slipped], anchor[~slipped])
    unit0 = d0[slipped] / np.linalg.norm(d0[slipped], axis=1)[:, None]
    unit1 = d1[slipped] / np.linalg.norm(d1[slipped], axis=1)[:, None]
    assert np.allclose(unit0, unit1, atol=1e-12)
    assert np.array_equal(new[:, 2], anchor[:, 2])


def test_a_slipping_base_ends_in_equilibrium_within_its_caps():
    """A layer drying on a weak bond: its anchors slip, none pulls more than its cap once
    the step is done, and moving the anchors after a relaxation leaves every node force as
    the relaxation left it (to rounding: 1e-9 of the force scale), so the equilibrium
    NewtonPCG reached (its own tests) stands."""
    cfg = _layer(300.0)
    sim = Simulation(cfg)
    change = []

    def after_relax(event, **info):
        if event != "relax":
            return
        sim.mech.geometry()
        _, scale = sim.mech.forces()
        before = sim.mech.force.to_numpy()
        if sim.slip_round():
            sim.mech.geometry()
            sim.mech.forces()
            change.append(np.abs(sim.mech.force.to_numpy() - before).max() / scale)
    sim.observers.append(after_relax)
    sim.run()
    assert change and max(change) <= 1e-9
    m, st = sim.model, sim.state
    assert sim.ever_slipped.sum() > 0
    x, anchor = st.pull("x"), st.pull("node_anchor")
    pull = m.node_anchor_k * np.linalg.norm(x[:, :2] - anchor[:, :2], axis=1)
    assert np.all(pull <= m.node_anchor_cap * (1 + 1e-9))


def test_an_unbreakable_bond_changes_nothing():
    """base_shear_strength = inf is the resting support as it was (bit for bit); a finite
    one far above any load leaves every anchor where it was."""
    runs = []
    for tau in (math.inf, 1e12):
        sim = Simulation(_layer(tau, hours=21.0))
        sim.run()
        runs.append(sim)
    a, b = runs
    assert np.array_equal(a.state.pull("x"), b.state.pull("x"))
    assert np.array_equal(b.state.pull("node_anchor"), b.model.x_rest)
    assert not b.ever_slipped.any()


def test_a_per_area_base_stiffness_is_the_same_base_at_any_h():
    """support.base_shear_stiffness k_s [dyn/cm^3]: an anchor gets k_s times its share of
    the base area, so the base's stiffness per area, summed over the nodes, is k_s times
    the base's area at every h (exactly, up to rounding)."""
    for h in (0.5, 0.25):
        cfg = with_changes(_layer(math.inf), cell_size=h,
                           **{"support.base_shear_stiffness": 2.0e7})
        sim = Simulation(cfg)
        area = cfg.size[0] * cfg.size[1]
        assert sim.model.node_anchor_k.sum() == pytest.approx(2.0e7 * area, rel=1e-12)
        share = supports.base_area(sim.lattice, sim.model.x_rest, sim.model.table_x_max)
        assert np.allclose(sim.model.node_anchor_k, 2.0e7 * share, rtol=1e-12, atol=0)
