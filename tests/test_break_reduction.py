"""Break rounds relaxed by a fraction (``solver.break_reduction``, tacrack.solvers.static).

References: the relaxation's own convergence test, RMS(net force over free nodes) <=
tolerance x RMS(force scale) (tacrack.solvers.newton), recomputed here in numpy from the
state (``numpy_balance``, the model written out again) at the end of every drying step; a
break relaxation's stopping rule as the setting states it (the relative residual at most
max(tolerance, fraction x its starting value)); the fracture rule (no intact spring past its
threshold, ratio <= 1, when a step ends)."""
import numpy as np
import pytest

from tacrack.config import ConfigError
from tacrack.scenes import CUBE_SIZE_CM, get_scene, with_changes
from tacrack.simulation import Simulation
from _helpers import numpy_balance

FRACTION = 0.1


def _cube(n, hours, **changes):
    """The cube with its default solver (sequential breaking, 0.1 h, multigrid)."""
    return with_changes(get_scene("cube", "tiny"), cell_size=CUBE_SIZE_CM / n, hours=hours,
                        frame_every_h=hours, **changes)


def _record(sim):
    relaxations = []
    sim.observers.append(lambda ev, **info: relaxations.append(
        (info["role"], list(info["result"].history))) if ev == "relax" else None)
    return relaxations


def test_every_step_ends_balanced_and_below_threshold_with_loose_break_rounds():
    """A 12-cube to 13 h (onset about 11 h): the break rounds' relaxations stop at the
    fraction of their starting residual, some of them above the tolerance (the loose path
    ran), and every step still ends at the tolerance with no spring past its threshold (the last
    solve's own test, recomputed in numpy with its scale: the larger of its values at the
    solve's start and end)."""
    cfg = _cube(12, 13.0, **{"solver.break_reduction": FRACTION})
    tol = cfg.solver.tolerance
    sim = Simulation(cfg)
    relaxations = _record(sim)
    newton, start_scale = sim.stepper.newton, []
    solve = newton.solve

    def solve_noting_the_start(*args, **kw):  # the solve's own scale at its start (numpy)
        start_scale.append(numpy_balance(sim)[1])
        return solve(*args, **kw)

    newton.solve = solve_noting_the_start
    sim.stepper.settle(sim)
    t, dt, ended = 0.0, cfg.solver.drying_step_h, 0
    while t < cfg.hours - 1e-9:
        t = round(t + dt, 9)
        sim.step(t)
        alive = sim.state.spring_alive
        assert sim.mech.ratio()[alive].max() <= 1.0
        res, scale = numpy_balance(sim)  # the last solve's test, scale the larger of start and end
        assert res <= tol * max(scale, start_scale[-1]) * (1 + 1e-9)
        ended += 1
    breaks = [h for role, h in relaxations if role == "break"]
    checks = [h for role, h in relaxations if role == "check"]
    assert len(breaks) >= 10 and checks
    for h in breaks:
        assert h[-1] <= max(tol, FRACTION * h[0])
    assert sum(h[-1] > tol for h in breaks) >= len(breaks) // 2  # loose: most stop above it
    assert all(h[-1] <= tol for h in checks)
    assert ended == round(cfg.hours / dt)


def test_loose_break_rounds_take_fewer_newton_steps_and_break_alike():
    """The same 12-cube to 13 h with and without the setting: fewer Newton iterations in
    the break rounds and checks together than in the break rounds alone (the point of it),
    the same onset, and the broken count within a quarter (the chart at 24^3 measures the
    statistics against the converged reference: docs/benchmarks.md)."""
    out = {}
    for fraction in (None, FRACTION):
        sim = Simulation(_cube(12, 13.0, **{"solver.break_reduction": fraction}))
        relaxations = _record(sim)
        res = sim.run()
        newton = sum(len(h) - 1 for role, h in relaxations if role in ("break", "check"))
        out[fraction] = (newton, len(res.broken_set()), res.first_break_h)
    (n_off, broken_off, onset_off), (n_on, broken_on, onset_on) = out[None], out[FRACTION]
    assert broken_off >= 10
    assert n_on < 0.8 * n_off
    assert onset_on == onset_off
    assert abs(broken_on - broken_off) <= 0.25 * broken_off


def test_same_seed_same_cracks_with_loose_break_rounds():
    runs = []
    for _ in range(2):
        sim = Simulation(_cube(12, 12.0, **{"solver.break_reduction": FRACTION}))
        res = sim.run()
        runs.append((res, sim.state.pull("x")))
    (r1, x1), (r2, x2) = runs
    assert len(r1.breaks) == len(r2.breaks) > 0
    for e1, e2 in zip(r1.breaks, r2.breaks):
        assert e1.time_h == e2.time_h and np.array_equal(e1.springs, e2.springs)
    assert np.array_equal(x1, x2)


@pytest.mark.parametrize("bad", [0.0, 1.0, -0.1, "fast"])
def test_break_reduction_must_be_a_fraction(bad):
    with pytest.raises(ConfigError, match="break_reduction"):
        _cube(8, 1.0, **{"solver.break_reduction": bad})


def test_break_reduction_and_local_relaxation_are_not_combined():
    with pytest.raises(ConfigError, match="break_reduction and solver.local_relax"):
        _cube(8, 1.0, **{"solver.break_reduction": 0.1, "solver.local_relax": True})
