"""Model (what does not change during a run) and state (what a step changes), on the device.

All arrays are Taichi ndarrays allocated once per simulation; solvers allocate
nothing. Broken springs are masked (``spring_alive`` = 0), never removed.
"""
from __future__ import annotations

import math

import numpy as np
import taichi as ti

from tacrack.config import SceneConfig
from tacrack.physics.lattice import Lattice
from tacrack.physics.material import threshold_spread
from tacrack.solvers import kernels as K


def _vec(n):
    return ti.Vector.ndarray(3, ti.f64, shape=n)


def _arr(n, dtype=ti.f64):
    return ti.ndarray(dtype, shape=n)


class Model:
    """Lattice topology, masses, supports and per-spring drying state on the device.

    Node arrays have shape (node_count,), spring arrays (spring_count,). Units CGS."""

    def __init__(self, lattice: Lattice, config: SceneConfig):
        self.lattice = lattice
        self.config = config
        clay = config.clay
        n, s = lattice.node_count, lattice.spring_count
        self.node_count, self.spring_count = n, s
        h = lattice.cell_size
        self.h_scale = h / clay.stiffness_reference_cell
        self._t_limit = clay.limit_time()
        self.gravity = clay.gravity if config.gravity else 0.0
        sup = config.support
        self.table_z = 0.0
        self.table_x_max = float(sup.table_x_max) if math.isfinite(sup.table_x_max) else 1e30
        k_dry = float(clay.stiffness(clay.shrink_limit, h))
        self.contact_k = sup.contact_stiffness_factor * k_dry if sup.kind == "resting" else 0.0
        # an unloaded lattice has zero force scale: its forces are compared with
        # that of a dry spring stretched by 1e-9 h instead
        self.force_scale_floor = k_dry * h * 1e-9
        # unit of the relaxation's Levenberg-Marquardt term: omega^2 of a wet spring
        # on an average node [1/s^2]
        self.damp_unit = float(clay.stiffness(1.0, h)) / float(lattice.node_mass.mean())

        x0 = lattice.node_position.copy()
        x0[:, 0] += config.x_offset
        self.x_rest_np = x0
        on_table = (x0[:, 2] <= 1e-9) & (x0[:, 0] <= self.table_x_max + 1e-9)
        self.node_on_table = on_table
        fixed = np.zeros(n, dtype=np.int32)
        if config.drying.hold_sides:
            # the infinite-layer test: side faces held against sideways motion
            lo, hi = x0.min(axis=0), x0.max(axis=0)
            fixed[(np.abs(x0[:, 0] - lo[0]) < 1e-9) | (np.abs(x0[:, 0] - hi[0]) < 1e-9)] |= 1
            fixed[(np.abs(x0[:, 1] - lo[1]) < 1e-9) | (np.abs(x0[:, 1] - hi[1]) < 1e-9)] |= 2
        if sup.kind == "glued":
            fixed[on_table] = 7
        self.node_fixed_np = fixed
        anchor_k = np.zeros(n)
        if sup.kind == "resting":
            anchor_k[on_table] = self.contact_k
        self.node_anchor_k_np = anchor_k

        # springs both of whose ends are held carry no load: they never break (MODEL.md section 9)
        sn = lattice.spring_nodes
        self.spring_breakable_np = ~((fixed[sn[:, 0]] == 7) & (fixed[sn[:, 1]] == 7))

        # --- device arrays: nodes
        self.x = _vec(n)
        self.x_rest = _vec(n)
        self.x_anchor = _vec(n)
        self.x_trial = _vec(n)
        self.v = _vec(n)
        self.force = _vec(n)
        self.node_mass = _arr(n)
        self.node_fixed = _arr(n, ti.i32)
        self.node_anchor_k = _arr(n)
        off, nbr, spr = lattice.node_springs_csr()
        self.csr_offset = _arr(n + 1, ti.i32)
        self.csr_neighbour = _arr(len(nbr), ti.i32)
        self.csr_spring = _arr(len(spr), ti.i32)
        self.precond = ti.Matrix.ndarray(3, 3, ti.f64, shape=n)
        self.cg_u, self.cg_r, self.cg_z, self.cg_p, self.cg_q = (_vec(n) for _ in range(5))
        # --- springs
        self.spring_nodes = ti.ndarray(ti.i32, shape=(s, 2))
        self.spring_alive = _arr(s, ti.i32)
        self.spring_breakable = _arr(s, ti.i32)
        self.spring_surface = _arr(s, ti.i32)
        self.spring_exposed_time = _arr(s)
        self.spring_rest0 = _arr(s)
        self.spring_spread = _arr(s)
        self.spring_weight = _arr(s)
        self.spring_ratio_a = _arr(s)
        self.spring_k = _arr(s)
        self.spring_rest = _arr(s)
        self.spring_threshold = _arr(s)
        self.spring_dir = _vec(s)
        self.spring_tension = _arr(s)
        self.spring_ha = _arr(s)
        self.spring_hb = _arr(s)
        self.spring_energy = _arr(s)
        self.spring_ratio = _arr(s)
        nblocks = (max(n, s) + K.BLOCK - 1) // K.BLOCK * 2 + 2
        self.partial = ti.ndarray(ti.f64, shape=(nblocks, 2))

        self.x.from_numpy(x0)
        self.x_rest.from_numpy(x0)
        self.x_anchor.from_numpy(x0)
        self.v.from_numpy(np.zeros((n, 3)))
        self.node_mass.from_numpy(lattice.node_mass)
        self.node_fixed.from_numpy(fixed)
        self.node_anchor_k.from_numpy(anchor_k)
        self.csr_offset.from_numpy(off.astype(np.int32))
        self.csr_neighbour.from_numpy(nbr)
        self.csr_spring.from_numpy(spr)
        self.spring_nodes.from_numpy(sn.astype(np.int32))
        self.spring_alive.from_numpy(np.ones(s, dtype=np.int32))
        self.spring_breakable.from_numpy(self.spring_breakable_np.astype(np.int32))
        self.spring_surface.from_numpy(np.zeros(s, dtype=np.int32))
        self.spring_exposed_time.from_numpy(np.zeros(s))
        self.spring_rest0.from_numpy(lattice.spring_rest_length)
        spread = threshold_spread(s, config.drying.threshold_spread, config.seed)
        self.spring_spread.from_numpy(spread)
        self.spring_ratio_a.from_numpy(np.ones(s))
        weight = lattice.spring_share() if config.spring_weighting == "shared" else np.ones(s)
        self.spring_weight.from_numpy(weight)
        self.spring_k.from_numpy(float(clay.stiffness(1.0, h)) * weight)
        self.spring_rest.from_numpy(lattice.spring_rest_length.copy())
        c1 = float(clay.critical_elongation(1.0))
        self.spring_threshold.from_numpy(1.0 + (c1 - 1.0) * (1.0 + spread))

    # --- drying ------------------------------------------------------------------
    def dry(self, t_now: float, *, incremental: bool):
        """Update every spring's A, k, L and threshold for drying hour ``t_now``."""
        clay = self.config.clay
        a3, a2, a1, _ = clay.shrink_coefficients
        K.dry_springs(self.spring_nodes, self.x, self.spring_alive, self.spring_surface,
                      self.spring_exposed_time, self.spring_rest0, self.spring_spread,
                      self.spring_weight, self.spring_ratio_a, self.spring_k, self.spring_rest, self.spring_threshold,
                      t_now, a3, a2, a1, clay.shrink_limit, self._t_limit, clay.stiffness_base,
                      clay.stiffness_slope, clay.stiffness_offset, clay.elongation_scale,
                      clay.elongation_width, clay.elongation_offset, self.h_scale,
                      int(incremental))

    # --- helpers used by solvers ---------------------------------------------
    def table_args(self):
        return self.table_z, self.table_x_max, self.contact_k

    def geometry(self, x=None, *, clamp: bool = False):
        """Recompute per-spring direction, tension, tangent, energy and ratios at x
        (``clamp``: PSD tangent, see ``kernels.spring_geometry``)."""
        K.spring_geometry(self.x if x is None else x, self.spring_nodes, self.spring_alive,
                          self.spring_breakable,
                          self.spring_k, self.spring_rest, self.spring_rest0,
                          self.spring_ratio_a, self.spring_threshold, self.spring_dir,
                          self.spring_tension, self.spring_ha, self.spring_hb,
                          self.spring_energy, self.spring_ratio, int(clamp))

    def forces(self, x=None) -> tuple[float, float]:
        """Net node forces into ``self.force`` (after ``geometry``); returns
        (RMS force, RMS force scale) over free nodes."""
        res = K.node_force(self.x if x is None else x, self.x_anchor, self.node_mass,
                           self.node_fixed, self.node_anchor_k, self.csr_offset, self.csr_spring,
                           self.spring_nodes, self.spring_dir, self.spring_tension, self.force,
                           self.partial, self.gravity, *self.table_args())
        return math.sqrt(res[0] / max(1, self.free_count)), math.sqrt(res[1] / max(1, self.free_count))

    def energy(self, x=None) -> float:
        """Total potential energy [erg] at x (after ``geometry(x)``)."""
        return K.total_energy(self.x if x is None else x, self.x_anchor, self.x_rest,
                              self.node_mass, self.node_anchor_k, self.spring_energy,
                              self.partial, self.gravity, *self.table_args())

    def elastic_energy(self) -> float:
        return K.spring_energy_sum(self.spring_energy, self.partial)

    @property
    def free_count(self) -> int:
        return int((self.node_fixed_np != 7).sum())

    def set_fixed(self, fixed: np.ndarray):
        self.node_fixed_np = fixed.astype(np.int32)
        self.node_fixed.from_numpy(self.node_fixed_np)

    def set_anchors(self, anchor_k: np.ndarray, x_anchor: np.ndarray):
        self.node_anchor_k_np = anchor_k
        self.node_anchor_k.from_numpy(anchor_k)
        self.x_anchor.from_numpy(x_anchor)
