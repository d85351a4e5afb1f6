"""Quasi-static relaxation: Newton's method with a matrix-free block-Jacobi PCG.

Why this method (MODEL.md section 9): the scenes need 30+ cubes a side (10^5
unknowns), every break needs a re-solve, and a direct factorisation grows too
fast in 3D. Newton on the total potential energy converges in a few iterations
from a warm start (the previous equilibrium); each Newton step solves the
tangent system with preconditioned conjugate gradients whose only operation on
the lattice is a matrix-free tangent product gathered per node (a Taichi
kernel), so the cost per CG iteration is linear in the spring count. The
tangent is each spring's exact Hessian with its transverse part clamped at zero
in compression (positive semi-definite, so CG applies; exact for springs in
tension). A backtracking line search on the energy makes every step a descent
step. The block-Jacobi preconditioner is cheap and robust to the 12x
skin/core stiffness contrast; the CG iteration count still grows with
resolution (about linearly in n), which a geometric multigrid preconditioner
would remove (not built yet).

Convergence: RMS(net force over free nodes) <= tolerance * RMS(force scale),
where a node's force scale is the sum of the magnitudes of the spring and
gravity forces on it (a measure of the forces that must cancel there), taken
as the larger of its value at the start of the relaxation and now (so a
relaxation towards a stress-free state still has a scale to compare with). If the
cap on Newton iterations is hit, ``RelaxationError`` says so, with the
residual reached; nothing silently goes on unconverged.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

from tacrack.model import Model
from tacrack.solvers import kernels as K

_DEBUG = bool(os.environ.get("TACRACK_DEBUG"))
"""TACRACK_DEBUG=1 prints every Newton iteration (residual, step, CG count, damping)"""


class RelaxationError(RuntimeError):
    """The relaxation did not reach its tolerance within its iteration cap."""

    def __init__(self, message, *, newton_iterations=0, cg_iterations=0, non_finite=False):
        super().__init__(message)
        self.newton_iterations = newton_iterations
        self.cg_iterations = cg_iterations
        self.non_finite = non_finite


@dataclass
class RelaxResult:
    newton_iterations: int = 0
    cg_iterations: int = 0
    residual: float = 0.0
    """final RMS force / RMS force scale"""
    history: list = None
    """relative residual after each Newton iteration"""


def relax(model: Model, *, tolerance: float, max_newton: int = 60, cg_tolerance: float = 0.1,
          max_cg: int = 4000) -> RelaxResult:
    """Bring the lattice to rest under springs, gravity and supports, from its current
    positions (warm start). Leaves ``model.x`` at rest and the spring geometry current."""
    out = RelaxResult(history=[])
    model.geometry()
    res, scale0 = model.forces()
    scale0 = max(scale0, model.force_scale_floor)
    scale = scale0
    energy = model.energy()
    rel = res / scale
    out.history.append(rel)
    # Levenberg-Marquardt term damp * M added to the tangent only (the equilibrium is
    # unchanged): zero while full Newton steps are accepted, raised when a step has
    # to be cut back (a node held by nearly collinear springs, a flap about to fold)
    damp = 0.0
    damp_unit = model.damp_unit
    while out.newton_iterations < max_newton and rel > tolerance and math.isfinite(rel):
        # forcing term: superlinear (eta ~ residual), no oversolving past the tolerance
        eta = max(min(cg_tolerance, rel), 0.5 * tolerance / rel)
        # the first step (far from rest) uses the PSD tangent; later ones the exact
        # tangent, which converges quadratically; negative curvature falls back to PSD
        clamp = out.newton_iterations == 0
        if clamp:
            model.geometry(clamp=True)
        while True:
            u, iters, indefinite = _solve(model, eta, max_cg, damp)
            out.cg_iterations += iters
            if not indefinite or clamp:
                break
            clamp = True
            model.geometry(clamp=True)
        # backtracking line search on the energy (Armijo)
        slope = K.dot_vec(model.force, u, model.partial)  # -dE/dalpha at 0 (> 0 for descent)
        alpha = 1.0
        accepted = False
        for _ in range(12):
            K.axpy_to(model.x_trial, model.x, alpha, u)
            model.geometry(model.x_trial)
            e_new = model.energy(model.x_trial)
            if e_new <= energy - 1e-4 * alpha * slope + 1e-13 * abs(energy):
                accepted = True
                break
            alpha *= 0.25
        out.newton_iterations += 1
        if _DEBUG:
            print(f"  newton {out.newton_iterations}: residual {rel:.2e} step {alpha:.2e} "
                  f"accepted {accepted} cg {iters} damp {damp:.1e} clamped {clamp}")
        if alpha < 1.0 or not accepted:
            damp = damp_unit * 1e-4 if damp == 0.0 else min(damp * 10.0, damp_unit * 1e4)
        elif damp > 0.0:
            damp = 0.0 if damp <= damp_unit * 1e-6 else damp * 0.5
        if not accepted:
            model.geometry()
            out.history.append(rel)
            continue
        model.x.copy_from(model.x_trial)
        energy = e_new
        res, scale = model.forces()
        scale = max(scale, scale0)
        rel = res / scale
        out.history.append(rel)
    out.residual = rel
    if not math.isfinite(rel):
        raise RelaxationError("relaxation produced non-finite forces (the lattice blew up); "
                              "check the scene's supports and sizes",
                              newton_iterations=out.newton_iterations,
                              cg_iterations=out.cg_iterations, non_finite=True)
    if rel > tolerance:
        raise RelaxationError(
            f"relaxation did not converge: residual {rel:.3e} > tolerance {tolerance:.1e} after "
            f"{out.newton_iterations} Newton iterations ({out.cg_iterations} CG); raise "
            f"--max-newton or the tolerance, or check for an unsupported piece",
            newton_iterations=out.newton_iterations, cg_iterations=out.cg_iterations)
    return out


def _solve(model: Model, eta: float, max_cg: int, damp: float):
    K.block_jacobi(model.x, model.node_mass, model.node_fixed, model.node_anchor_k,
                   model.csr_offset, model.csr_spring, model.spring_dir, model.spring_ha,
                   model.spring_hb, model.precond, *model.table_args(), damp)
    return _pcg(model, model.force, eta, max_cg, damp)


def _pcg(model: Model, rhs, eta: float, max_cg: int, damp: float):
    """Solve K u = rhs to relative preconditioned residual eta; returns
    (u, iterations, met negative curvature)."""
    table = model.table_args()
    r, z, p, q, u = model.cg_r, model.cg_z, model.cg_p, model.cg_q, model.cg_u
    r.copy_from(rhs)
    rz = K.cg_start(r, model.precond, z, p, u, model.partial)
    if rz <= 0.0:
        return u, 0, False
    rz0 = rz
    target = (eta * eta) * rz0
    it = 0
    while it < max_cg:
        pq = K.tangent_apply(p, q, model.x, model.node_mass, model.node_fixed,
                             model.node_anchor_k, model.csr_offset, model.csr_neighbour,
                             model.csr_spring, model.spring_dir, model.spring_ha,
                             model.spring_hb, model.partial, *table, damp)
        if pq <= 0.0:
            return u, it, pq < 0.0  # zero stiffness (a loose node): stop with what we have
        alpha = rz / pq
        rz_new = K.cg_update(alpha, rz, u, p, r, q, model.precond, z, model.partial)
        it += 1
        if rz_new <= target:
            break
        rz = rz_new
    return u, it, False
