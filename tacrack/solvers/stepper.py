"""What a stepper is, and what the drying loop offers it.

A stepper moves the lattice through one drying step: the quasi-static relaxation
(``static.QuasiStatic``), the explicit integrator (``dynamic.ExplicitIntegrator``)
and the implicit one (``implicit.ImplicitIntegrator``) implement the same two
methods. Breaking is the loop's business: a stepper calls ``host.break_round()``
when springs may be past their threshold, and it decides nothing about fracture.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np


class Host(Protocol):
    """The drying loop as a stepper sees it (``tacrack.simulation.Simulation``)."""

    t: float
    """drying hour"""
    disturbed: np.ndarray
    """(N,) bool: nodes whose loads changed since the stepper last cleared it (ends of
    springs broken since, nodes whose base anchor slipped); a stepper may relax near
    them first"""

    def break_round(self) -> int:
        """Apply the fracture policy once; returns the springs broken or softened (0: none,
        or the cap)."""

    def fail_springs(self, springs: np.ndarray, *, count: bool = True) -> None:
        """These springs are past their threshold now (a relaxation that stalled
        mid-swing): break them (cohesive ones: soften, or break past their last tooth)."""

    def freeze_hinged(self) -> int:
        """Freeze pieces hanging by a hinge; returns nodes frozen."""

    def count(self, newton: int, cg: int) -> None:
        """Add solver iterations to the current frame's counters."""

    def notify(self, event: str, **info) -> None:
        """Tell the observers (benchmarks, tests) what happened."""

    def log(self, message: str) -> None: ...


class Stepper(Protocol):
    def settle(self, host: Host) -> None:
        """Before drying starts (the quasi-static stepper settles the body under gravity)."""

    def step(self, host: Host, hours: float) -> None:
        """Move the lattice through ``hours`` of drying whose spring values are already
        set; call ``host.break_round()`` where breaks are due."""


def make_stepper(mech, solver_config) -> Stepper:
    """The stepper a scene's ``solver.method`` names."""
    from tacrack.solvers.newton import NewtonSettings
    settings = NewtonSettings.from_config(solver_config)
    if solver_config.method == "static":
        from tacrack.solvers.static import QuasiStatic
        return QuasiStatic(mech, settings, local_relax=solver_config.local_relax,
                           break_reduction=solver_config.break_reduction)
    if solver_config.method == "dynamic":
        from tacrack.solvers.dynamic import ExplicitIntegrator
        return ExplicitIntegrator(mech, dt_factor=solver_config.dt_factor,
                                  damping=solver_config.damping, solver=solver_config)
    from tacrack.solvers.implicit import ImplicitIntegrator
    return ImplicitIntegrator(mech, dt_factor=solver_config.dt_factor, damping=solver_config.damping,
                              settings=settings, solver=solver_config)
