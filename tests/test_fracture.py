"""Fracture. References: a spring's threshold (MODEL.md section 5), the held surface's
onset 1/A = C(A) at t = 11.096 h (MODEL.md sections 3 and 9), determinism."""
import numpy as np
import pytest

from tacrack.config import DryingConfig, SceneConfig, SolverConfig, SupportConfig
from tacrack.physics.material import PAPER_CLAY
from tacrack.scenes import local_cube, with_changes
from tacrack.simulation import Simulation


def _one_cube(policy):
    cfg = SceneConfig(name="test", size=(0.5, 0.5, 0.5), cell_size=0.5, gravity=False,
                      drying=DryingConfig(threshold_spread=0.0),
                      solver=SolverConfig(fracture=policy)).validate()
    return Simulation(cfg)


@pytest.mark.parametrize("policy", ["sequential", "batch", "local"])
def test_springs_stretched_past_threshold_break_and_carry_no_force(policy):
    sim = _one_cube(policy)
    m = sim.mech
    x = m.x.to_numpy()
    top = x[:, 2] > 0.25
    # pull the top face up to 3x the cube height, held in z only: vertical edges stretch
    # by 3 and the side diagonals by 2.24, both past C(1) = 2.188
    x[top, 2] = 1.5
    m.x.from_numpy(x)
    sim.state.node_held[top] = 4
    sim.state.changed("node_held")
    sim.state.sync()
    sim.stepper.relax(sim)
    ratio = m.spring_ratio.to_numpy()
    over = np.nonzero(ratio > 1.0)[0]
    assert len(over) > 0
    first_pick = over[np.argmax(ratio[over])]
    sim.step(0.0)  # no drying at t = 0; relax and break until nothing is past threshold
    broken = ~sim.state.spring_alive
    assert set(over) <= set(np.nonzero(broken)[0])
    if policy == "sequential":
        assert sim.result.breaks[0].springs.tolist() == [first_pick]
        assert all(len(ev.springs) == 1 for ev in sim.result.breaks)
    elif policy == "batch":
        assert set(sim.result.breaks[0].springs.tolist()) == set(over.tolist())
    else:  # local: the worst first, then only springs at least one spring apart
        first = sim.result.breaks[0].springs.tolist()
        assert first[0] == first_pick
        lat = sim.lattice
        off, nbr, _ = lat.node_springs_csr()
        near = {a for s in first[:1] for n in lat.spring_nodes[s] for a in [n, *nbr[off[n]:off[n + 1]]]}
        for s in first[1:]:
            assert not set(lat.spring_nodes[s].tolist()) & near
    # every spring joining the top face to the base has broken: nothing holds the top
    # face down any more, so no spring carries force and the lattice stores no energy
    assert np.all(m.spring_tension.to_numpy()[broken] == 0.0)
    assert m.elastic_energy() < 1e-20
    assert np.abs(m.spring_tension.to_numpy()).max() < 1e-9


def test_held_thin_layer_first_breaks_at_11_1_h():
    # a thin layer on a base that does not dry (the interior), glued to the table, its
    # sides held against sideways motion (an infinite layer), no threshold spread: the
    # surface springs keep their length, stretch 1/A, and first break where
    # 1/A = C(A), t = 11.096 h, i.e. at the first drying step at or after it
    step = 0.05
    cfg = SceneConfig(name="layer", size=(1.0, 1.0, 0.5), cell_size=0.25, hours=11.3,
                      gravity=False, frame_every_h=5.0,
                      support=SupportConfig(kind="glued"),
                      drying=DryingConfig(threshold_spread=0.0, hold_sides=True),
                      solver=SolverConfig(drying_step_h=step, fracture="batch")).validate()
    res = Simulation(cfg).run()
    t_theory = PAPER_CLAY.time_of_ratio(PAPER_CLAY.onset_shrink_ratio())
    assert t_theory == pytest.approx(11.096, abs=1e-3)
    assert t_theory <= res.first_break_h < t_theory + step + 1e-9


def _broken_after(seed, hours=13.0):
    cfg = with_changes(local_cube("tiny"), seed=seed, hours=hours)
    sim = Simulation(cfg)
    res = sim.run()
    return res.broken_set(), sim.mech.x.to_numpy()


def test_same_seed_same_cracks():
    a, xa = _broken_after(1)
    b, xb = _broken_after(1)
    c, _ = _broken_after(2)
    assert len(a) > 0
    assert a == b
    assert np.array_equal(xa, xb)  # bit for bit: forces are gathered, sums are blocked
    assert a != c  # and the seed matters


def test_crossing_springs_and_fracture_energy_scaling():
    """Reference: the lattice itself (count the springs crossing a plane between node
    layers) and G = sum 1/2 k (eps L)^2 / area, with k ~ h: G ~ h at a fixed critical
    strain, constant with the sqrt(h_ref / h) scaling (MODEL.md section 10)."""
    from tacrack.model import threshold_gain
    from tacrack.physics.fracture import CROSSING_PER_CELL, fracture_energy_per_area
    from tacrack.physics.lattice import build_box
    h = 0.5
    lat = build_box((3.0, 2.0, 2.0), h, density=1.0)
    x = lat.node_position[lat.spring_nodes]
    plane = 1.5 + 0.5 * h
    crosses = (x[:, :, 0].min(axis=1) < plane) & (x[:, :, 0].max(axis=1) > plane)
    lengths = np.linalg.norm(x[crosses, 1] - x[crosses, 0], axis=1) / h
    # interior cells only see the bulk count: compare the totals over the 4 x 4 cells of
    # the plane, where boundary edges are shared by fewer cubes (2 x 2 cm at h = 0.5: the
    # cube edges are the (4+1)^2 grid lines, the diagonals one per face per cell row)
    edges = int(np.isclose(lengths, 1.0).sum())
    diags = int(np.isclose(lengths, np.sqrt(2)).sum())
    assert edges == 5 * 5 and diags == 2 * 4 * 5
    assert edges / 16 == pytest.approx(CROSSING_PER_CELL[0][1], rel=0.6)
    assert diags / 16 == pytest.approx(CROSSING_PER_CELL[1][1], rel=0.3)
    clay = PAPER_CLAY
    for a in (1.0, clay.shrink_limit):
        g = [fracture_energy_per_area(clay, hh, a) for hh in (0.4, 0.2, 0.1)]
        assert g[1] / g[0] == pytest.approx(0.5) and g[2] / g[0] == pytest.approx(0.25)
        cfg = local_cube("tiny")
        cfg = with_changes(cfg, **{"drying.threshold_scaling": "energy"})
        ge = [fracture_energy_per_area(clay, hh, a, threshold_gain(cfg, hh)) for hh in (0.4, 0.2, 0.1)]
        assert ge[1] == pytest.approx(ge[0]) and ge[2] == pytest.approx(ge[0])
        assert ge[0] == pytest.approx(g[0])  # the paper's cell is the reference


def test_gauge_chains_are_straight_and_cut_by_breaks():
    """Reference: the definition (a chain of collinear springs centred on the spring, the
    closest odd multiple of L0 to the gauge length, cut short by the body's surface), and
    at the paper's cell (h = 0.4 cm, gauge 0.4 cm) the gauge is the spring itself, so
    'gauge' gives the same run as 'fixed' there."""
    from tacrack.physics.fracture import chains_through, gauge_chains
    from tacrack.physics.lattice import build_box
    lat = build_box((2.0, 1.0, 1.0), 0.1, density=1.0)
    a, b, rest, off, members = gauge_chains(lat, 0.4)[:5]
    x, sn, L0 = lat.node_position, lat.spring_nodes, lat.spring_rest_length
    d_chain, d_spring = x[b] - x[a], x[sn[:, 1]] - x[sn[:, 0]]
    cos = np.einsum("ij,ij->i", d_chain, d_spring) / (rest * L0)
    assert np.allclose(cos, 1.0)
    count = np.diff(off)
    assert np.allclose(rest, count * L0)  # the chain is its members end to end
    inner = (x[sn].min(axis=1) > 0.35).all(axis=1) & (x[sn].max(axis=1) < 0.65).all(axis=1)
    edge = np.isclose(L0, 0.1)
    assert (count[inner & edge] == 5).all() and (count[inner & ~edge] == 3).all()
    # a spring's chain holds the spring; cutting a member finds every chain through it
    s = np.nonzero(inner & edge)[0][0]
    assert s in members[off[s]:off[s + 1]]
    through = chains_through(off, members, np.array([s]))
    assert s in through and len(through) == 5
    # at the paper's cell the gauge is the spring: same breaks as the fixed threshold
    runs = []
    for scaling in ("fixed", "gauge"):
        cfg = with_changes(local_cube("tiny"), cell_size=0.4, size=(3.2, 3.2, 3.2), hours=14.0,
                           **{"drying.threshold_scaling": scaling})
        runs.append(Simulation(cfg).run().broken_set())
    assert runs[0] == runs[1] and len(runs[0]) > 0


def test_still_joined_implies_the_same_pieces():
    """Reference: removing an edge whose ends keep another path between them splits no
    connected component. Random removals on a small lattice: whenever ``still_joined`` says
    the ends of every removed spring share an alive neighbour, ``fragments`` is unchanged;
    cutting every spring of a node is a split it must not call joined."""
    from tacrack.physics.lattice import build_box
    from tacrack.physics.topology import fragments, still_joined
    lat = build_box((1.5, 1.5, 1.0), 0.25, density=1.0)
    sn, n = lat.spring_nodes, lat.node_count
    csr = lat.node_springs_csr()
    rng = np.random.default_rng(5)
    alive = np.ones(lat.spring_count, dtype=bool)
    joined_seen = split_seen = 0
    for _ in range(300):
        before = fragments(n, sn, alive)
        dead = rng.choice(np.nonzero(alive)[0], size=rng.integers(1, 6), replace=False)
        alive[dead] = False
        after = fragments(n, sn, alive)
        if still_joined(csr, sn, alive, dead):
            joined_seen += 1
            assert np.array_equal(before, after)
        if not np.array_equal(before, after):
            split_seen += 1
    assert joined_seen > 10 and split_seen > 0  # both branches met
    node = 40
    alive = np.ones(lat.spring_count, dtype=bool)
    own = np.nonzero((sn[:, 0] == node) | (sn[:, 1] == node))[0]
    alive[own] = False
    assert not still_joined(csr, sn, alive, own)


def test_local_policy_takes_a_spring_whose_neighbours_are_all_blocked():
    """The local policy at radius 2 on a graph where the second spring's ends (5, 6) are
    three springs from the first one (0, 1) but every neighbour of them (2, 3) is within two:
    its first ring is empty. Both springs are taken (they are 3 springs apart, more than the
    radius), as for any other far-apart pair; this used to raise 'need at least one array
    to concatenate' (a layer at onset, thousands of springs past threshold at once)."""
    from types import SimpleNamespace

    from tacrack.physics.fracture import local
    springs = np.array([(0, 1), (0, 7), (7, 2), (2, 5), (1, 8), (8, 3), (3, 6), (5, 6)])
    n = 9
    nbrs = [sorted({int(b) for a, b in springs if a == i} | {int(a) for a, b in springs
                                                               if b == i}) for i in range(n)]
    off = np.cumsum([0] + [len(x) for x in nbrs])
    csr = (off, np.concatenate(nbrs).astype(np.int64))
    lattice = SimpleNamespace(node_count=n, spring_nodes=springs)
    ratio = np.zeros(len(springs))
    ratio[0], ratio[7], ratio[3] = 2.0, 1.5, 1.2  # spring 3 = (2, 5): within the first's ball
    over = np.array([0, 3, 7])
    assert local(ratio, over, lattice, csr, radius=2).tolist() == [0, 7]
    # radius 3: nodes 5 and 6 are within it, so only the first spring is taken
    assert local(ratio, over, lattice, csr, radius=3).tolist() == [0]
