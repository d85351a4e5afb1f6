"""Implicit dynamics: backward Euler with Newton and the matrix-free block-Jacobi PCG.

Same interface as ``tacrack.solvers.dynamic.ExplicitIntegrator`` (``advance(seconds,
*, hour)``, ``update_step()``, ``dt``, ``dt_crit``) so the drying loop can use either.
One step of size h solves, for x = x_{n+1},

    M (x - x_n - h v_n) / h^2 + c M (x - x_n) / h = f(x)

(mass-proportional damping c [1/s], treated implicitly like the explicit
integrator does), i.e. it minimises the incremental potential

    Phi(x) = E(x) + 1/2 (1/h^2 + c/h) |x - x_n|_M^2 - (x - x_n) . M v_n / h,

then v_{n+1} = (x - x_n) / h. Newton's tangent is K + (1/h^2 + c/h) M, which is
``kernels.tangent_apply`` with its Levenberg-Marquardt slot ``damp`` set to the
inertial coefficient: no new tangent kernel. The mass term makes the system
better conditioned than the quasi-static one (fewer CG iterations at small h);
as h grows it tends to the quasi-static relaxation, so the step can be set far
past the explicit limit 2/omega_max (backward Euler is unconditionally stable
and damps the stiff modes). The step is ``dt_factor * dt_crit`` as for the
explicit integrator, so ``dt_factor`` > 1 means past the explicit limit.
"""


import math

import taichi as ti

from tacrack.model import Model
from tacrack.solvers import kernels as K
from tacrack.solvers.dynamic import DivergenceError, critical_step, default_damping
from tacrack.solvers.static import _pcg

nd = ti.types.ndarray()
BLOCK = K.BLOCK


@ti.kernel
def _inertial_residual(x: nd, x_prev: nd, v: nd, force: nd, node_mass: nd, node_fixed: nd,
                       cm: ti.f64, inv_h: ti.f64, partial: nd) -> K.vec2:
    """force <- force - M (cm (x - x_prev) - v / h) on free components (the backward
    Euler residual, = -grad Phi); returns (sum |g|^2, sum |inertial force|^2)."""
    n = x.shape[0]
    nb = (n + BLOCK - 1) // BLOCK
    for blk in range(nb):
        acc = 0.0
        phi = 0.0
        for i in range(blk * BLOCK, ti.min(n, blk * BLOCK + BLOCK)):
            fx = node_fixed[i]
            g = ti.Vector([0.0, 0.0, 0.0])
            if fx != 7:
                inertial = K._mask(node_mass[i] * (cm * (x[i] - x_prev[i]) - inv_h * v[i]), fx)
                g = K._mask(force[i] - inertial, fx)
                phi += inertial.dot(inertial)
                acc += g.dot(g)
            force[i] = g
        partial[blk, 0] = acc
        partial[blk, 1] = phi
    return ti.Vector([K._block_sum(partial, nb, 0), K._block_sum(partial, nb, 1)])


@ti.kernel
def _inertial_energy(x: nd, x_prev: nd, v: nd, node_mass: nd, node_fixed: nd, cm: ti.f64,
                     inv_h: ti.f64, partial: nd) -> ti.f64:
    """Inertial part of Phi at x."""
    n = x.shape[0]
    nb = (n + BLOCK - 1) // BLOCK
    for blk in range(nb):
        phi = 0.0
        for i in range(blk * BLOCK, ti.min(n, blk * BLOCK + BLOCK)):
            fx = node_fixed[i]
            if fx != 7:
                dx = K._mask(x[i] - x_prev[i], fx)
                phi += node_mass[i] * (0.5 * cm * dx.dot(dx) - inv_h * dx.dot(v[i]))
        partial[blk, 0] = phi
    return K._block_sum(partial, nb, 0)


@ti.kernel
def _predict(x: nd, x_prev: nd, v: nd, node_fixed: nd, h: ti.f64):
    """x_prev <- x; x <- x + h v on free components (the Newton start)."""
    for i in x:
        x_prev[i] = x[i]
        if node_fixed[i] != 7:
            x[i] += K._mask(h * v[i], node_fixed[i])


@ti.kernel
def _finish(x: nd, x_prev: nd, v: nd, node_mass: nd, node_fixed: nd, inv_h: ti.f64,
            partial: nd) -> ti.f64:
    """v <- (x - x_prev) / h (zero on held components); returns the kinetic energy [erg]."""
    n = x.shape[0]
    nb = (n + BLOCK - 1) // BLOCK
    for blk in range(nb):
        acc = 0.0
        for i in range(blk * BLOCK, ti.min(n, blk * BLOCK + BLOCK)):
            vi = ti.Vector([0.0, 0.0, 0.0])
            fx = node_fixed[i]
            if fx != 7:
                vi = K._mask((x[i] - x_prev[i]) * inv_h, fx)
                acc += 0.5 * node_mass[i] * vi.dot(vi)
            v[i] = vi
        partial[blk, 0] = acc
    return K._block_sum(partial, nb, 0)


class ImplicitIntegrator:
    """Backward-Euler state of a damped dynamic run over a model."""

    def __init__(self, model: Model, *, dt_factor: float, damping: float | None = None,
                 tolerance: float = 1e-6, max_newton: int = 30, cg_tolerance: float = 0.1,
                 max_cg: int = 4000):
        """``dt_factor``: step as a multiple of the explicit limit 2/omega_max (any value > 0
        is stable); ``damping``: mass-proportional rate [1/s], None = ``default_damping``;
        ``tolerance``: Newton stops when RMS(residual) <= tolerance * RMS(force scale)."""
        self.model = model
        self.dt_factor = dt_factor
        self.damping = default_damping(model) if damping is None else float(damping)
        self.tolerance = tolerance
        self.max_newton = max_newton
        self.cg_tolerance = cg_tolerance
        self.max_cg = max_cg
        self.x_prev = ti.Vector.ndarray(3, ti.f64, shape=model.node_count)
        self._length = float(abs(model.x_rest_np).max()) + model.lattice.cell_size
        self.dt_crit = critical_step(model)
        self.dt = dt_factor * self.dt_crit
        self.steps = 0
        self.newton_iterations = 0
        self.cg_iterations = 0
        self.kinetic = 0.0

    def update_step(self):
        """Recompute the explicit limit from the current stiffness; the step follows it."""
        self.dt_crit = critical_step(self.model)
        self.dt = self.dt_factor * self.dt_crit

    def advance(self, seconds: float, *, hour: float) -> int:
        """Integrate for ``seconds`` of simulated time; returns the number of steps."""
        n = max(1, int(math.ceil(seconds / self.dt - 1e-9)))
        h = seconds / n
        for _ in range(n):
            self._step(h, hour)
        self.model.geometry()
        return n

    def _phi(self, x, cm, inv_h):
        m = self.model
        return m.energy(x) + _inertial_energy(x, self.x_prev, m.v, m.node_mass, m.node_fixed,
                                              cm, inv_h, m.partial)

    def _residual(self, cm, inv_h):
        """(RMS residual, RMS force scale): the scale counts the inertial force as one of
        the forces that must cancel (next to the springs' and gravity's)."""
        m = self.model
        _, scale = m.forces()
        g2, i2 = _inertial_residual(m.x, self.x_prev, m.v, m.force, m.node_mass, m.node_fixed,
                                    cm, inv_h, m.partial)
        nf = max(1, m.free_count)
        return math.sqrt(g2 / nf), math.sqrt(scale * scale + i2 / nf)

    def _step(self, h: float, hour: float):
        m = self.model
        cm = 1.0 / (h * h) + self.damping / h
        inv_h = 1.0 / h
        _predict(m.x, self.x_prev, m.v, m.node_fixed, h)
        m.geometry()
        res, scale = self._residual(cm, inv_h)
        scale = max(scale, m.force_scale_floor)
        phi = self._phi(m.x, cm, inv_h)
        it = 0
        while res > self.tolerance * scale:
            if it >= self.max_newton or not math.isfinite(res):
                raise DivergenceError(
                    f"implicit step did not converge at {hour:.2f} h (step {self.steps + 1}): "
                    f"residual {res / scale:.2e} after {it} Newton iterations, step {h:.3e} s "
                    f"(explicit limit 2/omega_max = {self.dt_crit:.3e} s, "
                    f"dt/dt_crit = {h / self.dt_crit:.2f})")
            rel = res / scale
            eta = max(min(self.cg_tolerance, rel), 0.5 * self.tolerance / rel)
            clamp = it == 0
            if clamp:
                m.geometry(clamp=True)
            while True:
                K.block_jacobi(m.x, m.node_mass, m.node_fixed, m.node_anchor_k, m.csr_offset,
                               m.csr_spring, m.spring_dir, m.spring_ha, m.spring_hb, m.precond,
                               *m.table_args(), cm)
                u, iters, indefinite = _pcg(m, m.force, eta, self.max_cg, cm)
                self.cg_iterations += iters
                if not indefinite or clamp:
                    break
                clamp = True
                m.geometry(clamp=True)
            # a correction below the positions' rounding error cannot reduce the residual
            # (tiny steps: the inertial term M u / h^2 amplifies the last bit of x): the
            # step is converged as far as float64 positions can express
            if math.sqrt(K.dot_vec(u, u, m.partial) / max(1, m.free_count)) <= 1e-14 * self._length:
                break
            slope = K.dot_vec(m.force, u, m.partial)
            alpha = 1.0
            # near convergence the decrease of Phi (~ slope) sinks below its rounding error:
            # then the energy cannot judge the step and the full Newton step is taken
            judge = slope > 1e-10 * abs(phi)
            for _ in range(12):
                K.axpy_to(m.x_trial, m.x, alpha, u)
                m.geometry(m.x_trial)
                phi_new = self._phi(m.x_trial, cm, inv_h)
                if not judge or phi_new <= phi - 1e-4 * alpha * slope + 1e-13 * abs(phi):
                    break
                alpha *= 0.25
            m.x.copy_from(m.x_trial)
            phi = phi_new
            res, scale_now = self._residual(cm, inv_h)
            scale = max(scale, scale_now)
            it += 1
        self.newton_iterations += it
        self.steps += 1
        self.kinetic = _finish(m.x, self.x_prev, m.v, m.node_mass, m.node_fixed, inv_h, m.partial)
        if not math.isfinite(self.kinetic):
            raise DivergenceError(f"implicit integration produced non-finite velocities at "
                                  f"{hour:.2f} h (step {self.steps}, dt {h:.3e} s)")
