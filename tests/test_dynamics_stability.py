"""Stability and order of the time integrators (explicit symplectic Euler, implicit backward Euler).

References: the stable limit of symplectic Euler on a linear system is dt < 2/omega_max with
omega_max^2 the largest eigenvalue of M^-1 K (here from a dense eigen-solve of the assembled
tangent); a single spring with one end held is a harmonic oscillator u(t) = a cos(omega t),
omega = sqrt(k/m).
"""
import math
import re

import numpy as np
import pytest

from _helpers import make_mech
from tacrack.scenes import CUBE_SIZE_CM, local_cube, with_changes
from tacrack.simulation import Simulation
from tacrack.solvers.dynamic import DivergenceError, ExplicitIntegrator, critical_step
from _helpers import free_config, hold, spring_lattice


def small_cube(**changes):
    """The cube scene at 4^3 cubes (h = 1 cm): the tiny scene's physics, 8x fewer nodes."""
    return with_changes(local_cube("tiny"), cell_size=CUBE_SIZE_CM / 4, **changes)


def true_limit_ratio(mech) -> float:
    """(2 / omega_true) / dt_crit(Gershgorin), omega_true from the dense tangent."""
    from tacrack.bench.stability import true_omega_max
    mech.geometry()
    return (2.0 / true_omega_max(mech)) / critical_step(mech)


def test_gershgorin_step_is_below_the_true_limit():
    # Gershgorin's bound of lambda_max(M^-1 K) holds for any matrix; with every spring at
    # rest the tangent is sum k d d^T, whose row sums the kernel bounds: ratio >= 1. Above:
    # the kernel's bound is max_i 2 sum_s k_s / m_i (no contact here), and a unit vector on
    # node i's stiffest component gives lambda_max >= sum_s k_s d_c^2 / m_i >= sum_s k_s /
    # (3 m_i), so the bound is at most 6 lambda_max: ratio = sqrt(bound / lambda) <= sqrt(6).
    # That theorem holds for any correct bound, so it is not asserted; what can fail is the
    # kernel's bound itself, so it is recomputed here in numpy from the springs (max over free
    # nodes of 2 sum_s k_s / m_i) and must agree to rounding, as the ratio must with the dense
    # eigen-solve's (recomputed from that numpy bound).
    sim = Simulation(small_cube())
    m, st = sim.model, sim.state
    k = st.pull("spring_k") * st.spring_alive
    ksum = np.zeros(m.node_count)
    np.add.at(ksum, m.lattice.spring_nodes.ravel(), np.repeat(k, 2))
    free = st.node_fixed() != 7
    bound = (2.0 * ksum / m.lattice.node_mass)[free].max()
    assert critical_step(sim.mech) == pytest.approx(2.0 / math.sqrt(bound), rel=1e-12)
    from tacrack.bench.stability import true_omega_max
    r = true_limit_ratio(sim.mech)
    assert r == pytest.approx(math.sqrt(bound) / true_omega_max(sim.mech), rel=1e-12)


def _run_past_limit(tmp_path, energy_blowup=None):
    probe = Simulation(small_cube())
    ratio = true_limit_ratio(probe.mech)
    factor = 3.0 * ratio  # three times past the true stable step
    cfg = small_cube(hours=3.0, frame_every_h=0.25,
                     **{"solver.method": "dynamic", "solver.dt_factor": factor})
    sim = Simulation(cfg, out_dir=tmp_path)
    if energy_blowup is not None:
        sim.stepper.energy_blowup = energy_blowup
    with pytest.raises(DivergenceError) as info:
        sim.run()
    msg = str(info.value)
    # the message names the step and the predicted limit, and the ratio it ran at
    m = re.search(r"time step ([0-9.e+-]+) s against the predicted limit 2/omega_max = "
                  r"([0-9.e+-]+) s \(dt/dt_crit = ([0-9.]+)\)", msg)
    assert m, msg
    dt, limit, printed = (float(g) for g in m.groups())
    assert printed == pytest.approx(dt / limit, abs=0.01)
    assert printed > ratio  # beyond the true limit, not just the bound
    snaps = sorted((tmp_path / "snapshots").glob("frame_*.npz"))
    assert snaps, "the initial frame must have been written"
    for path in snaps:
        with np.load(path) as z:
            for key in z.files:
                a = z[key]
                if a.dtype.kind == "f":
                    assert np.isfinite(a).all(), (path.name, key)


def test_explicit_past_limit_stops_with_named_step_and_writes_no_nan(tmp_path):
    # with the scene's defaults: the integrator flags non-finite values, runaway kinetic
    # energy, or a node moving more than 0.2 h in one step (measured here: a stable run at
    # dt_factor 0.9 peaks at 1.2e-4 of the energy scale; this one throws nodes 10 cm)
    _run_past_limit(tmp_path)


def test_explicit_past_limit_is_caught_by_the_energy_bound_alone(tmp_path):
    # the energy scale (lifting the body by its height plus shrinking every spring 11 % at
    # the dry stiffness) bounds the potential energy drying and gravity can release, so a
    # kinetic energy above 1x that scale is impossible in a stable run; this run reaches 7.7x
    _run_past_limit(tmp_path, energy_blowup=1.0)


def _dynamic_run(adaptive, factor=0.9):
    cfg = small_cube(hours=25.0, frame_every_h=5.0,
                     **{"solver.method": "dynamic", "solver.dt_factor": factor,
                        "solver.adaptive_step": adaptive})
    sim = Simulation(cfg)
    steps = []
    orig = sim.stepper.update_step

    def update():
        orig()
        steps.append((sim.stepper.dt, sim.stepper.dt_crit))

    sim.stepper.update_step = update
    return sim, steps


def test_adaptive_step_stays_stable_over_the_drying_curve():
    sim, steps = _dynamic_run(True)
    res = sim.run()
    assert res.frames[-1].time_h == pytest.approx(25.0)
    assert np.isfinite(sim.mech.x.to_numpy()).all()
    # the step follows the stiffening: always 0.9 of the current bound, which shrinks as
    # the skin's K rises (K(0.89)/K(1) = 11.8, so dt_crit shrinks by up to sqrt(11.8) = 3.4)
    dts = np.array(steps)
    assert np.allclose(dts[:, 0], 0.9 * dts[:, 1])
    shrink = dts[0, 1] / dts[-1, 1]
    assert shrink <= math.sqrt(11.8) + 1e-9
    # and the step is the Gershgorin bound recomputed in numpy from the final springs:
    # dt_crit = 2 / sqrt(max_i sum_s 2 k_s / m_i) over free nodes, alive springs
    lat, st = sim.lattice, sim.state
    alive, k = st.spring_alive, st.pull("spring_k")
    row = np.zeros(lat.node_count)
    for c in (0, 1):
        np.add.at(row, lat.spring_nodes[alive, c], 2.0 * k[alive])
    sim.stepper.update_step()
    bound = (row / lat.node_mass)[st.node_fixed() != 7].max()
    assert sim.stepper.dt_crit == pytest.approx(2.0 / math.sqrt(bound), rel=1e-12)
    assert shrink > 1.5  # the skin stiffened (K(0.89) / K(1) = 11.8 on its springs)


def test_fixed_wet_step_diverges_once_the_skin_stiffens():
    # the control of the test above: the same run without adaptation must fail, else
    # the adaptive test would prove nothing
    # the wet lattice's true limit is 1.78 dt_crit (dense eigen-solve, 4^3 cubes): a fixed
    # step of 1.6 dt_crit(wet) is stable at first and must fail once the skin's stiffness
    # has cut the limit by more than 1.78 / 1.6 = 1.11x
    sim, _ = _dynamic_run(False, factor=1.6)
    sim.stepper.energy_blowup = 1.0  # the physical threshold (see the test above)
    with pytest.raises(DivergenceError):
        sim.run()
    assert sim.t > 1.0  # it ran while the skin was still wet


def oscillator(mass=2.0, length=1.0, amplitude=0.01):
    lat = spring_lattice(length, masses=(1.0, mass))
    cfg = free_config((1, 1, 1), length)
    mech = make_mech(lat, cfg)
    hold(mech, np.array([7, 0]))
    x = lat.node_position.copy()
    x[1, 2] += amplitude
    mech.x.from_numpy(x)
    k = float(cfg.clay.stiffness(1.0, length))
    return mech, math.sqrt(k / mass), amplitude, x


def _error_at(mech, x0, omega, amp, t_end, n, integrator):
    mech.x.from_numpy(x0)
    mech.v.from_numpy(np.zeros((2, 3)))
    integrator.dt = t_end / n
    integrator.advance(t_end, hour=0.0)
    u = mech.x.to_numpy()[1, 2] - (x0[1, 2] - amp)
    return abs(u - amp * math.cos(omega * t_end))


@pytest.mark.parametrize("kind", ["explicit", "implicit"])
def test_integrator_converges_at_first_order(kind):
    mech, omega, amp, x0 = oscillator()
    period = 2 * math.pi / omega
    t_end = 1.3 * period
    if kind == "explicit":
        integ = ExplicitIntegrator(mech, dt_factor=0.5, damping=0.0)
    else:
        from tacrack.solvers.implicit import ImplicitIntegrator
        integ = ImplicitIntegrator(mech, dt_factor=0.5, damping=0.0, tolerance=1e-9)
    ns = [200, 400, 800, 1600]
    errs = [_error_at(mech, x0, omega, amp, t_end, n, integ) for n in ns]
    orders = [math.log2(errs[i] / errs[i + 1]) for i in range(len(ns) - 1)]
    # both methods are first order: e = C dt + O(dt^2), so the observed order of a halving
    # is 1 + O(omega dt); at the finest pair omega dt = 2 pi 1.3 / 800 = 0.01, so the
    # band 1 +- 0.1 leaves a 10x margin for the second-order term and the constant's
    # phase dependence
    assert abs(orders[-1] - 1.0) < 0.1, (errs, orders)
    assert errs[-1] < 0.05 * amp


def test_implicit_stays_stable_far_past_the_explicit_limit():
    from tacrack.solvers.implicit import ImplicitIntegrator
    mech, omega, amp, x0 = oscillator()
    integ = ImplicitIntegrator(mech, dt_factor=1000.0, damping=0.0, tolerance=1e-12)
    # the Gershgorin kernel counts 2k per spring (as if both ends moved): with one end held
    # its bound is omega^2 <= 2k/m, so dt_crit = sqrt(2)/omega, sqrt(2) below the true 2/omega
    assert integ.dt == pytest.approx(1000 * math.sqrt(2) / omega, rel=1e-9)
    mech.x.from_numpy(x0)
    integ.advance(50 * integ.dt, hour=0.0)
    # backward Euler multiplies a mode by 1 / (1 + i omega dt), modulus (1 + (omega dt)^2)^-1/2
    # = 5e-4 per step here: the
    # oscillation must have decayed, not grown
    u = mech.x.to_numpy()[1, 2] - (x0[1, 2] - amp)
    assert np.isfinite(u) and abs(u) < 1e-6 * amp
