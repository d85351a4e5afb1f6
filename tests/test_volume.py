"""The volume term (``clay.volume_stiffness``, ``tacrack.solvers.volume``).

References:
- The definition: psi_t = 1/2 kappa V_n (J0 - V / V_n)^2 below the onset, kappa = beta 1.8 k / h
  (the 5-tet lattice's Young's modulus). A body scaled uniformly by lambda about a point has
  every tet at J = lambda^3, so the tets' energy is 1/2 kappa V (J0 - lambda^3)^2 summed over
  the body's volume: round-off.
- Forces are minus the energy's gradient and the tangent is the forces' Jacobian: checked
  against central differences, whose error is O(eps^2) times the third derivative (the energy
  is a polynomial in x below the onset, the springs smooth away from zero length), so with
  eps = 1e-6 of the cell the relative error is far below the 1e-6 asked.
- The device-scalar PCG's fused tangent and the host one are the same loops: equal to
  round-off.
- A tet with a broken spring carries no volume term; beta = 0 builds nothing (the default
  path is the springs' alone, so every other test pins it).
"""
import numpy as np
import pytest

from tacrack.config import ConfigError
from tacrack.scenes import get_scene, with_changes
from tacrack.simulation import Simulation

TINY = get_scene("cube", "tiny")


def _sim(beta=2.0, onset=1.0, n=3, h=0.25, **extra):
    cfg = with_changes(TINY, size=(n * h,) * 3, cell_size=h, hours=0.0,
                       **{"clay.volume_stiffness": beta, "clay.volume_onset": onset,
                          "gravity": False, "drying.threshold_spread": 0.0,
                          "solver.preconditioner": "jacobi", **extra})
    return Simulation(cfg)


def _squeezed(sim, seed=1, amount=0.08):
    """Positions of a body squeezed (5 % smaller) and jiggled by ``amount`` of a cell, the
    held nodes where they are: most tets below the onset, none inverted."""
    rng = np.random.default_rng(seed)
    X = sim.model.x_rest
    c = X.mean(axis=0)
    x = c + 0.95 * (X - c) + amount * sim.lattice.cell_size * rng.standard_normal(X.shape)
    held = sim.state.node_fixed() != 0
    x[held] = X[held]
    return x


def test_uniform_compression_energy_is_the_closed_form():
    sim = _sim(beta=2.0, onset=1.0)
    X = sim.model.x_rest
    lam = 0.9
    x = X.mean(axis=0) + lam * (X - X.mean(axis=0))
    sim.state.set("x", x)
    sim.mech.geometry()
    got = sim.mech.volume.energy_sum()
    k = sim.state.dev["spring_k"].to_numpy()
    assert np.ptp(k) == 0.0  # 'full' weighting, nothing dried: one k
    kappa = 2.0 * 1.8 * k[0] / sim.lattice.cell_size
    want = 0.5 * kappa * sim.lattice.tet_volume.sum() * (1.0 - lam ** 3) ** 2
    assert abs(got - want) <= 1e-12 * want
    # stretched, nothing: the term acts in compression only
    sim.state.set("x", X.mean(axis=0) + 1.05 * (X - X.mean(axis=0)))
    sim.mech.geometry()
    assert sim.mech.volume.energy_sum() == 0.0


def test_onset_below_one_leaves_mild_compression_alone():
    """J0 = 0.8: lambda = 0.95 (J = 0.857) costs nothing, lambda = 0.9 (J = 0.729) costs
    1/2 kappa V (0.8 - 0.729)^2."""
    sim = _sim(beta=1.0, onset=0.8)
    X = sim.model.x_rest
    k = sim.state.dev["spring_k"].to_numpy()[0]
    kappa = 1.8 * k / sim.lattice.cell_size
    for lam, want in ((0.95, 0.0),
                      (0.9, 0.5 * kappa * sim.lattice.tet_volume.sum() * (0.8 - 0.9 ** 3) ** 2)):
        sim.state.set("x", X.mean(axis=0) + lam * (X - X.mean(axis=0)))
        sim.mech.geometry()
        assert abs(sim.mech.volume.energy_sum() - want) <= 1e-12 * max(want, 1.0)


def _energy(sim, x):
    sim.mech.geometry(x)
    return sim.mech.energy(x)


def test_forces_are_minus_the_energy_gradient():
    sim = _sim()
    st, mech = sim.state, sim.mech
    x = _squeezed(sim)
    st.set("x", x)
    mech.geometry()
    assert (mech.volume.coef.to_numpy()[:, 1] > 0).sum() > 0.5 * sim.lattice.tet_count
    mech.forces()
    f = mech.force.to_numpy()
    free = st.node_fixed() == 0
    rng = np.random.default_rng(2)
    v = rng.standard_normal(x.shape) * free[:, None]
    eps = 1e-6 * sim.lattice.cell_size
    xd = st.dev["x"]
    import taichi as ti
    trial = ti.Vector.ndarray(3, ti.f64, shape=len(x))
    trial.from_numpy(x + eps * v)
    ep = _energy(sim, trial)
    trial.from_numpy(x - eps * v)
    em = _energy(sim, trial)
    slope = (ep - em) / (2 * eps)
    assert abs(slope + (f * v).sum()) <= 1e-6 * abs(slope)
    # the volume term's share is not negligible: without it the slope differs
    sim0 = _sim(beta=0.0)
    sim0.state.set("x", x)
    sim0.mech.geometry()
    sim0.mech.forces()
    f0 = sim0.mech.force.to_numpy()
    assert abs((f0 * v).sum() - (f * v).sum()) > 0.05 * abs(slope)
    del xd


def test_tangent_is_the_force_jacobian_and_both_pcg_paths_agree():
    import taichi as ti
    sim = _sim()
    st, mech = sim.state, sim.mech
    x = _squeezed(sim, seed=3)
    free = st.node_fixed() == 0
    rng = np.random.default_rng(4)
    v = rng.standard_normal(x.shape) * free[:, None]
    eps = 1e-6 * sim.lattice.cell_size
    fs = []
    for sign in (1.0, -1.0):
        st.set("x", x + sign * eps * v)
        mech.geometry()
        mech.forces()
        fs.append(mech.force.to_numpy())
    jac = -(fs[0] - fs[1]) / (2 * eps)
    st.set("x", x)
    mech.geometry()
    p = ti.Vector.ndarray(3, ti.f64, shape=len(x))
    q = ti.Vector.ndarray(3, ti.f64, shape=len(x))
    p.from_numpy(v)
    pq = mech.tangent_apply(p, q, 0.0)
    got = q.to_numpy()
    assert np.abs(got - jac).max() <= 1e-6 * np.abs(jac).max()
    assert abs(pq - (v * got).sum()) <= 1e-12 * abs(pq)
    # the device-scalar path's pass: the same q
    scal = ti.ndarray(ti.f64, shape=8)
    scal.from_numpy(np.zeros(8))
    q2 = ti.Vector.ndarray(3, ti.f64, shape=len(x))
    mech.tangent_apply_dev(p, q2, 0.0, scal)
    assert np.abs(q2.to_numpy() - got).max() <= 1e-12 * np.abs(got).max()
    # the clamped tangent drops the indefinite part and keeps the PSD one: symmetric,
    # p . K p >= 0 for the tets' part
    mech.clamp_tangent()
    assert mech.volume.exact == 0
    mech.tangent_apply(p, q, 0.0)
    w = rng.standard_normal(x.shape) * free[:, None]
    p2 = ti.Vector.ndarray(3, ti.f64, shape=len(x))
    p2.from_numpy(w)
    q3 = ti.Vector.ndarray(3, ti.f64, shape=len(x))
    mech.tangent_apply(p2, q3, 0.0)
    a, b = (w * q.to_numpy()).sum(), (v * q3.to_numpy()).sum()
    assert abs(a - b) <= 1e-10 * max(abs(a), abs(b))


def test_a_broken_spring_frees_its_tets():
    sim = _sim()
    st, mech = sim.state, sim.mech
    X = sim.model.x_rest
    st.set("x", X.mean(axis=0) + 0.9 * (X - X.mean(axis=0)))
    spring = int(sim.lattice.tet_springs[len(sim.lattice.tet_springs) // 2, 0])
    alive = st.pull("spring_alive").copy()
    alive[spring] = 0
    st.set("spring_alive", alive)
    st.sync()
    mech.geometry()
    e = mech.volume.energy.to_numpy()
    holds = (sim.lattice.tet_springs == spring).any(axis=1)
    assert holds.sum() >= 1
    assert np.all(e[holds] == 0.0) and np.all(e[~holds] > 0.0)


def test_settled_block_under_gravity_converges_with_the_term():
    """A glued 4-cell cube settles under gravity with the volume term through the solver's
    own Newton-PCG (device-scalar PCG): it converges, and the term makes the body stiffer,
    so it sags less than with springs alone."""
    sags = []
    for beta in (0.0, 1.0):
        sim = _sim(beta=beta, n=4, gravity=True)
        sim.run()
        x = sim.state.pull("x")
        sags.append(float((sim.model.x_rest[:, 2] - x[:, 2]).max()))
    assert sags[0] > 0.0
    assert 0.0 < sags[1] < sags[0]


def test_multigrid_and_block_jacobi_reach_the_same_equilibrium():
    """The preconditioner changes the path, not the equilibrium: a 6-cell cube settled under
    gravity with the volume term (tolerance 1e-8) through block-Jacobi and through the
    multigrid, whose cycle stays the springs' while the PCG's operator has the tets. The two
    solutions agree to the tolerance: the residual 1e-8 of the force scale over the stiffness
    moves a node by far less than 1e-6 of the sag."""
    xs, iters = [], []
    for pre in ("jacobi", "multigrid"):
        sim = _sim(beta=1.0, n=6, gravity=True,
                   **{"solver.preconditioner": pre, "solver.tolerance": 1e-8})
        sim.run()
        xs.append(sim.state.pull("x"))
        iters.append(sim.result.frames[0].cg_iterations)
    sag = float((sim.model.x_rest[:, 2] - xs[0][:, 2]).max())
    assert sag > 0.0
    assert np.abs(xs[0] - xs[1]).max() <= 1e-6 * sag
    assert iters[1] > 0


def test_beta_zero_builds_nothing_and_bad_combinations_say_so():
    assert _sim(beta=0.0).mech.volume is None
    with pytest.raises(ConfigError, match="volume_stiffness"):
        _sim(**{"solver.method": "dynamic"})
    with pytest.raises(ConfigError, match="volume_onset"):
        _sim(onset=1.5)
