"""The one Newton-PCG loop: quasi-static relaxation and implicit steps both run it.

Newton's method on an objective Phi(x) (the total potential energy; for a
backward-Euler step, the incremental potential), each step solving the tangent
system (K + c M) u = -grad Phi with a matrix-free block-Jacobi PCG (``kernels``),
then a backtracking (Armijo) line search on Phi.
- Forcing term: eta = max(min(cg_tolerance, rel), 0.5 tolerance / rel): superlinear,
  never oversolving past the tolerance.
- Tangent: the first step uses the PSD tangent (transverse stiffness clamped at 0 in
  compression), later ones the exact tangent; negative curvature falls back to PSD.
- ``Problem.lm``: a Levenberg-Marquardt term (a multiple of M, tangent only, so the
  equilibrium is unchanged) switched on when a step has to be cut back and relaxed
  when full steps are accepted; a failed line search then rejects the step. Without
  it, the last trial is taken.
- Convergence: RMS(residual over free nodes) <= tolerance * RMS(force scale), the
  scale taken as the larger of its value at the start and now; or a correction too
  small to change x in float64 (``Problem.converged_step``: implicit steps only).
A solve that does not converge within ``max_newton`` iterations raises
``RelaxationError`` with what it reached.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import taichi as ti

from tacrack.solvers import graphs
from tacrack.solvers import kernels as K
from tacrack.solvers.ops import Mechanics

_DEBUG = bool(os.environ.get("TACRACK_DEBUG"))
"""TACRACK_DEBUG=1 prints every Newton iteration (residual, step, CG count, damping)"""


class RelaxationError(RuntimeError):
    """A Newton solve did not reach its tolerance within its iteration cap."""

    def __init__(self, message, *, newton_iterations=0, cg_iterations=0, non_finite=False,
                 residual=math.nan):
        super().__init__(message)
        self.newton_iterations = newton_iterations
        self.cg_iterations = cg_iterations
        self.non_finite = non_finite
        self.residual = residual


@dataclass(frozen=True)
class NewtonSettings:
    tolerance: float = 1e-4
    max_newton: int = 60
    cg_tolerance: float = 0.1
    max_cg: int = 4000
    cg_check_every: int = 16
    """PCG iterations between looks at its scalars (the device-scalar PCG); 0 = the host
    loop, two round trips per iteration: the same iterates bit for bit"""
    preconditioner: str = "jacobi"
    """'jacobi': the inverse 3x3 diagonal blocks; 'multigrid': one aggregation V-cycle
    (``tacrack.solvers.multigrid``), its coarse levels rebuilt when they have gone stale
    (``Multigrid.prepare``)"""
    multigrid_cycle: str = "v"
    """with 'multigrid': 'v' (multiplicative) or 'additive' (the finest level additive)"""

    @staticmethod
    def from_config(solver) -> "NewtonSettings":
        return NewtonSettings(solver.tolerance, solver.max_newton, solver.cg_tolerance, solver.max_cg,
                              solver.cg_check_every, solver.preconditioner,
                              solver.multigrid_cycle)


@dataclass
class NewtonResult:
    newton_iterations: int = 0
    cg_iterations: int = 0
    residual: float = 0.0
    """final RMS residual / RMS force scale"""
    history: list = field(default_factory=list)
    """relative residual after each Newton iteration"""


class Problem:
    """The quasi-static problem: Phi = total potential energy, tangent K (+ LM term)."""

    shift = 0.0
    """c in the tangent K + c M (an implicit step's inertia)"""
    lm = True

    def residual(self, mech: Mechanics) -> tuple[float, float]:
        """(RMS residual, RMS force scale) at the state's x; -grad Phi into mech.force
        (after ``mech.geometry()``)."""
        return mech.forces()

    def objective(self, mech: Mechanics, x) -> float:
        """Phi at x (after ``mech.geometry(x)``)."""
        return mech.energy(x)

    def converged_step(self, mech: Mechanics, u) -> bool:
        """A correction too small to change x: stop (used by implicit steps)."""
        return False

    def judge(self, slope: float, phi: float) -> bool:
        """Whether the line search can judge a step by Phi (its decrease above rounding)."""
        return True


class NewtonPCG:
    """The Newton-PCG solver and its scratch (preconditioner, CG vectors, trial x)."""

    def __init__(self, mech: Mechanics, settings: NewtonSettings):
        self.mech = mech
        self.settings = settings
        n = mech.node_count
        self.precond = ti.Matrix.ndarray(3, 3, mech.tangent_dtype, shape=n)
        self.cg_u, self.cg_r, self.cg_z, self.cg_p, self.cg_q, self.x_trial = (
            ti.Vector.ndarray(3, ti.f64, shape=n) for _ in range(6))
        self.check_every = int(settings.cg_check_every)
        """0: the host PCG (a round trip per iteration); k: the device-scalar PCG, looked at
        every k iterations"""
        self.multigrid = None
        if settings.preconditioner == "multigrid":
            from tacrack.solvers.multigrid import Multigrid
            if settings.multigrid_cycle not in ("v", "additive"):
                raise ValueError(f"unknown multigrid cycle {settings.multigrid_cycle!r}")
            # 'v' leaves Multigrid's own defaults (which tacrack.bench.multigrid's variants
            # override), 'additive' asks for the finest level additive
            extra = {"additive": 1} if settings.multigrid_cycle == "additive" else {}
            self.multigrid = Multigrid(mech, **extra)
        elif settings.preconditioner != "jacobi":
            raise ValueError(f"unknown preconditioner {settings.preconditioner!r}")
        self.cg_scalars = (ti.ndarray(ti.f64, shape=8) if self.check_every or self.multigrid
                           else None)
        self._cpu = ti.lang.impl.current_cfg().arch == ti.cpu
        """whether the scalars are host memory (``_look``)"""
        self.host_syncs = 0
        """host round trips the PCG made (counted for the GPU path's benchmark)"""

    def solve(self, problem: Problem | None = None, reduction: float | None = None, *,
              geometry_current: bool = False) -> NewtonResult:
        """Bring the state's x to a stationary point of Phi from where it is (warm start).
        ``reduction``: stop once the relative residual is that fraction of the starting one,
        if that is looser than the settings' tolerance. ``geometry_current``: the caller
        knows the spring geometry is current at x (``QuasiStatic.relax``), so the first pass
        over the springs is skipped. Leaves the spring geometry current at the final x."""
        problem = problem or Problem()
        mech, st = self.mech, self.settings
        tol = st.tolerance
        out = NewtonResult()
        if not geometry_current:
            mech.geometry()
        res, scale0 = problem.residual(mech)
        scale0 = max(scale0, mech.model.force_scale_floor)
        phi = problem.objective(mech, mech.x)
        rel = res / scale0
        out.history.append(rel)
        if reduction is not None:
            tol = max(tol, reduction * rel)
        damp, damp_unit = 0.0, mech.model.damp_unit
        stalled_at_rounding = False
        while out.newton_iterations < st.max_newton and rel > tol and math.isfinite(rel):
            eta = max(min(st.cg_tolerance, rel), 0.5 * tol / rel)
            clamp = out.newton_iterations == 0
            if clamp:
                mech.clamp_tangent()  # the geometry at x is current: clamp it in place
            while True:
                mech.block_jacobi(self.precond, problem.shift + damp)
                if self.multigrid is not None:  # rebuilt only when stale (its ``prepare``)
                    self.multigrid.prepare(problem.shift + damp)
                    self.multigrid.damp = problem.shift + damp  # the fine level: current
                u, iters, indefinite = self.pcg(mech.force, eta, problem.shift + damp)
                if self.multigrid is not None:
                    self.multigrid.record(iters, eta)
                out.cg_iterations += iters
                if not indefinite or clamp:
                    break
                clamp = True
                mech.clamp_tangent()
            if problem.converged_step(mech, u):
                stalled_at_rounding = True
                break
            slope = mech.dot(mech.force, u)  # -dPhi/dalpha at 0 (> 0 for descent)
            judge = problem.judge(slope, phi)
            alpha, accepted = 1.0, False
            for _ in range(12):
                graphs.launch(K.axpy_to, self.x_trial, mech.x, alpha, u)
                mech.geometry(self.x_trial)
                phi_new = problem.objective(mech, self.x_trial)
                if not judge or phi_new <= phi - 1e-4 * alpha * slope + 1e-13 * abs(phi):
                    accepted = True
                    break
                alpha *= 0.25
            out.newton_iterations += 1
            if _DEBUG:
                print(f"  newton {out.newton_iterations}: residual {rel:.2e} step {alpha:.2e} "
                      f"accepted {accepted} cg {iters} damp {damp:.1e} clamped {clamp}")
            if problem.lm:
                if alpha < 1.0 or not accepted:
                    damp = damp_unit * 1e-4 if damp == 0.0 else min(damp * 10.0, damp_unit * 1e4)
                elif damp > 0.0:
                    damp = 0.0 if damp <= damp_unit * 1e-6 else damp * 0.5
                if not accepted:
                    mech.geometry()
                    out.history.append(rel)
                    continue
            mech.x.copy_from(self.x_trial)
            phi = phi_new
            res, scale = problem.residual(mech)
            rel = res / max(scale, scale0)
            out.history.append(rel)
        out.residual = rel
        if not math.isfinite(rel):
            raise RelaxationError("relaxation produced non-finite forces (the lattice blew up); "
                                  "check the scene's supports and sizes",
                                  newton_iterations=out.newton_iterations,
                                  cg_iterations=out.cg_iterations, non_finite=True, residual=rel)
        if rel > tol and not stalled_at_rounding:
            raise RelaxationError(
                f"relaxation did not converge: residual {rel:.3e} > tolerance {tol:.1e} after "
                f"{out.newton_iterations} Newton iterations ({out.cg_iterations} CG); raise "
                f"--max-newton or the tolerance, or check for an unsupported piece",
                newton_iterations=out.newton_iterations, cg_iterations=out.cg_iterations,
                residual=rel)
        return out

    def pcg(self, rhs, eta: float, damp: float):
        """Solve (K + damp M) u = rhs to relative preconditioned residual eta (with the
        preconditioner already built); returns (u, iterations, met negative curvature)."""
        mech = self.mech
        r, z, p, q, u = self.cg_r, self.cg_z, self.cg_p, self.cg_q, self.cg_u
        if self.multigrid is not None:
            return self._pcg_multigrid(rhs, eta, damp)
        if self.check_every:  # the start and the device scalars in one launch
            rz = K.cg_start_dev(rhs, r, self.precond, z, p, u, mech.partial, self.cg_scalars,
                                eta * eta)
        else:
            r.copy_from(rhs)
            rz = K.cg_start(r, self.precond, z, p, u, mech.partial)
        self.host_syncs += 1
        if rz <= 0.0:
            return u, 0, False
        if self.check_every:
            return self._pcg_device(damp)
        target = (eta * eta) * rz
        it = 0
        while it < self.settings.max_cg:
            pq = mech.tangent_apply(p, q, damp)
            if pq <= 0.0:
                return u, it, pq < 0.0  # zero stiffness (a loose node): stop with what we have
            alpha = rz / pq
            rz_new = K.cg_update(alpha, rz, u, p, r, q, self.precond, z, mech.partial)
            self.host_syncs += 2
            it += 1
            if rz_new <= target:
                break
            rz = rz_new
        return u, it, False

    def _look(self, scal):
        """One look at the device PCG's scalars (one host round trip): (state, a function
        giving the iteration count). On the CPU backend two element reads (12 us each; the
        count read only once the solve has stopped, a memory read there), elsewhere one copy
        of the whole array (``to_numpy``: one synchronisation with the device)."""
        self.host_syncs += 1
        if self._cpu:
            return scal[K.CG_STATE], lambda: int(scal[K.CG_ITERS])
        s = scal.to_numpy()
        return s[K.CG_STATE], lambda: int(s[K.CG_ITERS])

    def _pcg_device(self, damp: float):
        """The PCG loop with alpha, beta and the stopping test on the device
        (``kernels.cg_iterations_dev``; its scalars set by ``kernels.cg_start_dev``): the
        host looks at the scalars every ``check_every`` launches, and launches past the stop
        do nothing, so the iterates are those of the host loop. Returns (u, iterations, met
        negative curvature)."""
        mech, scal = self.mech, self.cg_scalars
        r, z, p, q, u = self.cg_r, self.cg_z, self.cg_p, self.cg_q, self.cg_u
        launched, state, iters = 0, 0.0, None
        # CG_UNROLL iterations per launch where the looks at the scalars fall on whole
        # launches (and never past max_cg); single ones otherwise: the same iterates
        unroll = K.CG_UNROLL if self.check_every % K.CG_UNROLL == 0 else 1
        while launched < self.settings.max_cg:
            # the iterations up to the next look (the next multiple of check_every, or max_cg)
            # in as few calls as the launches allow
            look = min((launched // self.check_every + 1) * self.check_every,
                       self.settings.max_cg)
            many, single = divmod(look - launched, unroll) if unroll > 1 else (0, look - launched)
            if many:
                mech.cg_iterations(p, q, u, r, self.precond, z, damp, scal, unrolled=True,
                                   count=many)
            if single:
                mech.cg_iterations(p, q, u, r, self.precond, z, damp, scal, unrolled=False,
                                   count=single)
            launched = look
            state, iters = self._look(scal)
            if state != 0.0:
                break
        return u, iters(), bool(state == 3.0)

    def forget_history(self):
        """Drop what this solver carries from solve to solve beyond the state (the multigrid
        hierarchy and its rebuild rule; block-Jacobi carries nothing): what a run resumed from
        a snapshot would not have. Called after every frame written, so resumed runs repeat
        the uninterrupted run's iterates."""
        if self.multigrid is not None:
            self.multigrid.forget_history()

    def _pcg_multigrid(self, rhs, eta: float, damp: float):
        """The PCG with one multigrid V-cycle as z = B r (``tacrack.solvers.multigrid``): the
        device-scalar loop, one launch per iteration, looked at first after the last solve's
        count then after doubling gaps up to ``check_every`` (0: after every one; the same
        iterates). Returns (u, iterations, met negative curvature)."""
        mech, scal, mg = self.mech, self.cg_scalars, self.multigrid
        r, z, p, q, u = self.cg_r, self.cg_z, self.cg_p, self.cg_q, self.cg_u
        # r = rhs, u = 0, scalars 0: running, the cycle acts
        graphs.launch(K.pcg_reset, rhs, r, u, scal)
        mg.apply(r, z, self.precond, scal)
        rz = K.pcg_begin(r, z, p, mech.partial, scal, eta * eta)  # p = z, the scalars set
        self.host_syncs += 1
        if rz <= 0.0:
            return u, 0, False
        # the first look after the count the last solves predict for this tolerance
        # (``first_look``), then after gaps of 1, 2, 4, ... up to check_every (0: after
        # every launch): few looks and few launches past the stop. Both cost about as much
        # on the CPU backend (~0.4 ms at n = 32: a launch past the stop still runs its
        # loops, and the launches between two looks run back to back while the thread pool
        # is awake); on a GPU a look is a synchronisation. Launches past the stop do nothing,
        # so the schedule never changes the iterates
        every = self.check_every or 1
        scale = math.log(1.0 / max(eta, 1e-300))
        look = max(1, min(first_look(mg.look_history, scale), every)) if self.check_every else 1
        gap = 1
        launched, state, iters = 0, 0.0, None
        while launched < self.settings.max_cg:
            # one launch per iteration, the launches up to the next look in one call
            count = min(look, self.settings.max_cg) - launched
            mg.iterate(p, q, u, r, z, self.precond, scal, damp, count=count)
            launched += count
            state, iters = self._look(scal)
            if state != 0.0:
                break
            look, gap = look + gap, min(2 * gap, every)
        count = iters()
        mg.look_history = remember_solve(mg.look_history, scale, count)
        return u, count, bool(state == 3.0)


def remember_solve(history: list, scale: float, iterations: int) -> list:
    """The look history after a solve of ``iterations`` at ln(1 / eta) = ``scale``: this
    solve, and the last one before it whose scale differs by more than a tenth (``first_look``
    needs two tolerances to see how the count grows with it)."""
    if history and abs(history[0][0] - scale) > 0.1 * max(abs(scale), abs(history[0][0])):
        return [(scale, iterations), history[0]]
    return [(scale, iterations)] + history[1:]


def first_look(history: list, scale: float) -> int:
    """Launches before a solve at ln(1 / eta) = ``scale`` first looks at its scalars: the
    count its history predicts (a look too early costs a look, one too late launches that
    do nothing; offline on a 32-cube run's 1031 solves, looks plus launches past the stop
    were 3100 this way, 3036 looking after every launch from the prediction on, 5276 from
    0.7 of it, 6770 from the last count alone). CG's iterations grow about linearly with
    ln(1 / eta) (its error falls by a factor per iteration, after a start), so two solves at
    different tolerances give the line; one gives a proportion; none, one launch. (Break
    relaxations, loose, alternate with drying steps' tight ones: 4 against 17 iterations at
    n = 24, so the last count alone overshot by 13 launches after every tight solve.)"""
    if not history:
        return 1
    s1, n1 = history[0]
    predicted = float(n1)
    if len(history) > 1 and history[1][0] != s1:
        s2, n2 = history[1]
        slope = (n1 - n2) / (s1 - s2)
        if slope > 0.0:
            predicted = n1 + slope * (scale - s1)
    elif s1 > 0.0:
        predicted = n1 * scale / s1
    return max(1, int(math.floor(predicted)))
