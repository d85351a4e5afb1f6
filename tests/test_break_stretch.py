"""The stretch a spring's threshold is compared with (``drying.break_stretch``).

References: the definitions (docs/model.md, "The break criterion"). With natural length
L0 A, rest L and length l, 'natural' reads l / (L0 A), 'elastic' 1 + (l - L) / (L0 A) (the
tension k (l - L) over what a spring pulled from its natural length to the same stretch
carries), 'either' the larger; over a gauge chain the rests' drift is its members' L - L0 A,
each counted as much as the chain holds it (a part spring by its fraction), over the chain's
natural length. Read through the solver's own geometry kernel at prescribed positions and
rests, so the tolerance is round-off (a few ulps of numbers of order 1). And the identity the
definitions imply: under the total law L = L0 A at every step, so the three criteria break the
same springs at the same hours."""
import numpy as np
import pytest

from tacrack.config import ConfigError
from tacrack.scenes import get_scene, with_changes
from tacrack.simulation import Simulation

TINY = get_scene("cube", "tiny")


def _sim(mode, h=0.25, n_cells=8, **extra):
    cfg = with_changes(TINY, size=(n_cells * h,) * 3, cell_size=h, hours=0.0,
                       **{"drying.break_stretch": mode, "drying.threshold_spread": 0.0,
                          "gravity": False, **extra})
    return Simulation(cfg)


def _read(sim, x, rest):
    """The criterion times the threshold at positions x and rests ``rest`` (A = 1: nothing
    has dried), at the springs that can break."""
    sim.state.set("x", x)
    sim.state.set("spring_rest", rest)
    sim.mech.geometry()
    ratio = sim.mech.ratio()
    return ratio * sim.state.dev["spring_threshold"].to_numpy(), ratio > 0


@pytest.mark.parametrize("mode", ["natural", "elastic", "either"])
def test_each_criterion_reads_its_definition(mode):
    """x = (1 + eps) X and rests drifted by delta L0 (delta of both signs, spring by spring):
    natural 1 + eps, elastic 1 + eps - delta, either 1 + eps - min(delta, 0)."""
    sim = _sim(mode)
    X, L0 = sim.model.x_rest, sim.lattice.spring_rest_length
    eps = 0.02
    delta = 0.03 * np.sin(np.arange(len(L0)) * 0.7)  # -0.03 .. 0.03
    got, br = _read(sim, (1.0 + eps) * X, L0 * (1.0 + delta))
    want = {"natural": 1.0 + eps + 0 * delta, "elastic": 1.0 + eps - delta,
            "either": 1.0 + eps - np.minimum(delta, 0.0)}[mode]
    assert br.sum() > 0.5 * len(L0)
    assert np.abs(got[br] - want[br]).max() < 1e-12


@pytest.mark.parametrize("fit", ["nearest", "exact"])
def test_a_gauge_chain_reads_its_members_drift(fit):
    """h = 0.1 with a 0.4 cm gauge: chains of 5 whole springs ('nearest') or 3 whole and two
    in part ('exact'). One spring's rest drifted by d: every intact chain that holds it, by
    weight w (1 whole, its fraction in part), reads 1 + eps - w d / (chain's rest), a chain
    without it 1 + eps; with a uniform relative drift delta every chain reads 1 + eps - delta,
    as the spring itself would."""
    sim = _sim("elastic", h=0.1, n_cells=12,
               **{"drying.threshold_scaling": "gauge", "drying.gauge_fit": fit})
    st, X, L0 = sim.state, sim.model.x_rest, sim.lattice.spring_rest_length
    eps = 0.01
    # a uniform relative drift
    got, br = _read(sim, (1.0 + eps) * X, L0 * 0.98)
    assert np.abs(got[br] - (1.0 + eps + 0.02)).max() < 1e-12
    # one spring's: an edge in the middle of the body, held by many chains
    g = sim._gauge
    mid = 0.5 * (X[sim.lattice.spring_nodes[:, 0]] + X[sim.lattice.spring_nodes[:, 1]])
    target = int(np.argmin(np.linalg.norm(mid - X.mean(axis=0), axis=1) + (L0 > 0.1 + 1e-9)))
    d = 0.004
    rest = L0.copy()
    rest[target] += d
    got, br = _read(sim, (1.0 + eps) * X, rest)
    weight = np.zeros(len(L0))
    owner = np.repeat(np.arange(len(L0)), np.diff(g.offsets))
    hold = g.members == target
    weight[owner[hold]] = g.weight[hold]
    want = 1.0 + eps - weight * d / st.spring_gauge_rest
    assert (weight[br] > 0).sum() >= 3 and ((weight[br] > 0) & (weight[br] < 1)).any() == (fit == "exact")
    assert np.abs(got[br] - want[br]).max() < 1e-12


def test_under_the_total_law_the_criteria_break_the_same_springs():
    """The total law sets L = L0 A at every drying step, so no rest drifts and the three
    criteria are one: the same breaks at the same hours (the tiny cube, 25 h)."""
    runs = {}
    for mode in ("natural", "elastic", "either"):
        cfg = with_changes(TINY, **{"drying.stiffness_law": "total", "drying.break_stretch": mode})
        sim = Simulation(cfg)
        sim.run()
        runs[mode] = [(b.time_h, sorted(b.springs.tolist())) for b in sim.result.breaks]
    assert len(runs["natural"]) >= 10
    assert runs["elastic"] == runs["natural"] and runs["either"] == runs["natural"]


def test_an_unknown_criterion_is_a_config_error():
    with pytest.raises(ConfigError, match="break_stretch"):
        with_changes(TINY, **{"drying.break_stretch": "strain"})
