"""Dynamic mode: damped explicit (symplectic Euler) integration of the lattice.

The drying clock runs ``drying_speedup`` times faster than the simulated
clock, so a run covers the drying hours in a tractable number of steps. The
step is ``dt_factor * 2 / omega_max`` with omega_max bounded by Gershgorin's
theorem from the current stiffest spring and lightest node (it shrinks about
3.4x as the surface dries, since K grows 11.8x). Divergence (non-finite values
or runaway kinetic energy) stops the run with an error that names the step and
the limit.
"""
from __future__ import annotations

import math

import numpy as np

from tacrack.model import Model
from tacrack.solvers import kernels as K


class DivergenceError(RuntimeError):
    """Explicit integration blew up."""


def omega_max_bound(model: Model) -> float:
    """Gershgorin upper bound of the largest angular frequency [rad/s]."""
    w2 = K.gershgorin_omega2(model.node_mass, model.node_fixed, model.node_anchor_k,
                             model.csr_offset, model.csr_spring, model.spring_k,
                             model.spring_alive, model.contact_k, model.partial)
    return math.sqrt(max(w2, 0.0))


def critical_step(model: Model) -> float:
    """Predicted stable limit 2 / omega_max [s] (a lower bound of the true limit);
    inf when no node is free."""
    w = omega_max_bound(model)
    return 2.0 / w if w > 0 else math.inf


def default_damping(model: Model) -> float:
    """Mass-proportional damping rate [1/s] that critically damps the body's lowest
    mode, estimated as a quarter-wave along its height: omega_1 = pi c / (2 H),
    c = sqrt(E / rho), E = 1.8 k / h (the 5-tet lattice's bulk modulus along an axis)."""
    lat = model.lattice
    k = float(model.config.clay.stiffness(1.0, lat.cell_size))
    e_mod = 1.8 * k / lat.cell_size
    c = math.sqrt(e_mod / lat.density)
    size = max(model.config.size)
    return 2.0 * math.pi * c / (2.0 * size)


class ExplicitIntegrator:
    """State of a damped explicit run over a model."""

    def __init__(self, model: Model, *, dt_factor: float, damping: float | None = None,
                 energy_blowup: float = 1e6):
        """``damping``: mass-proportional rate [1/s]; None = ``default_damping``, 0 = none.
        ``energy_blowup``: kinetic energy, over the energy scale below, that counts as
        divergence."""
        self.model = model
        self.dt_factor = dt_factor
        self.damping = default_damping(model) if damping is None else float(damping)
        self.energy_blowup = energy_blowup
        self.dt_crit = critical_step(model)
        self.dt = dt_factor * self.dt_crit
        self.steps = 0
        self.kinetic = 0.0
        lat = model.lattice
        # energy scale for the blow-up test: lifting the whole body by its own height
        # plus the work of shrinking every spring by 11 % at the dry stiffness
        k_dry = float(model.config.clay.stiffness(model.config.clay.shrink_limit, lat.cell_size))
        self.energy_scale = (lat.node_mass.sum() * max(model.gravity, 1.0) * max(model.config.size)
                             + 0.5 * k_dry * float(((0.11 * lat.spring_rest_length) ** 2).sum()))

    def update_step(self):
        """Recompute the critical step from the current stiffness (the adaptive step)."""
        self.dt_crit = critical_step(self.model)
        self.dt = self.dt_factor * self.dt_crit

    def advance(self, seconds: float, *, hour: float):
        """Integrate for ``seconds`` of simulated time at the current step."""
        m = self.model
        n = max(1, int(math.ceil(seconds / self.dt))) if math.isfinite(self.dt) else 1
        dt = seconds / n
        h = m.lattice.cell_size
        for i in range(n):
            m.geometry()
            m.forces()
            self.kinetic, vmax = K.explicit_step(m.x, m.v, m.force, m.node_mass, m.node_fixed, dt,
                                                 self.damping, m.partial)
            self.steps += 1
            # divergence: non-finite values, runaway energy, or a node moving more than a
            # fifth of a cell in one step (nothing physical here moves that fast; an
            # unstable mode does within a few steps of starting to grow)
            if (not math.isfinite(self.kinetic) or self.kinetic > self.energy_blowup * self.energy_scale
                    or vmax * dt > 0.2 * h):
                raise DivergenceError(
                    f"explicit integration diverged at {hour:.2f} h (step {self.steps}): time step "
                    f"{dt:.3e} s against the predicted limit 2/omega_max = {self.dt_crit:.3e} s "
                    f"(dt/dt_crit = {dt / self.dt_crit:.2f}); use --dt-factor below 1 "
                    f"(now {self.dt_factor}) or --solver static")
        m.geometry()
        return n
