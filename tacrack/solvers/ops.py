"""Kernel launchers over (model, state): the one place the drying loop and the solvers
call Taichi kernels from.

``Mechanics`` owns the per-spring geometry derived from the positions (direction,
tension, tangent coefficients, energy, stretch ratio) and the net node force: the
workspace every solver reads. Solvers own their own scratch (CG vectors, the
preconditioner, trial positions).
"""
from __future__ import annotations

import math
from contextlib import contextmanager

import numpy as np
import taichi as ti

from tacrack.model import Model
from tacrack.physics.fracture import BREAK_STRETCHES
from tacrack.physics.moisture import SHRINKAGE_CURVES
from tacrack.solvers import kernels as K
from tacrack.solvers import graphs
from tacrack.state import State


def _vec(n):
    return ti.Vector.ndarray(3, ti.f64, shape=n)


def reduction_scratch(n: int) -> ti.Ndarray:
    """Block partial sums for the deterministic reductions over n entries."""
    nblocks = (n + K.BLOCK - 1) // K.BLOCK * 2 + 2
    return ti.ndarray(ti.f64, shape=(nblocks, 2))


PRECISIONS = {"f64": ti.f64, "f32": ti.f32}
"""``solver.tangent_precision``: the storage of what the tangent product streams"""
LAYOUTS = ("spring", "entry")
"""``solver.tangent_layout``: the tangent product's coefficients read per spring (through
the adjacency's spring index, each spring twice) or copied per CSR entry (read in order)"""


class Mechanics:
    """Springs, gravity, supports: geometry, forces, energy and drying on a (model, state)."""

    def __init__(self, model: Model, state: State, *, precision: str = "f64",
                 layout: str = "spring"):
        self.model, self.state = model, state
        n, s = model.node_count, model.spring_count
        self.node_count, self.spring_count = n, s
        if precision not in PRECISIONS:
            raise ValueError(f"unknown tangent precision {precision!r} (f64 or f32)")
        if layout not in LAYOUTS:
            raise ValueError(f"unknown tangent layout {layout!r} (spring or entry)")
        self.tangent_dtype = PRECISIONS[precision]
        """dtype of the spring directions, tangent coefficients and preconditioner blocks
        (``solver.tangent_precision``); everything else is f64"""
        self.spring_dir = ti.Vector.ndarray(3, self.tangent_dtype, shape=s)
        self.spring_tension = ti.ndarray(ti.f64, shape=s)
        self.spring_ha = ti.ndarray(self.tangent_dtype, shape=s)
        self.spring_hb = ti.ndarray(self.tangent_dtype, shape=s)
        self.entry_tangent = (ti.Vector.ndarray(K.ENTRY_WIDTH, self.tangent_dtype, shape=2 * s)
                              if layout == "entry" else None)
        """``solver.tangent_layout = 'entry'``: the tangent (sqrt(hb) d, ha) per CSR entry, in
        the adjacency's order, for the CG's tangent products (``tangent_coefs``,
        ``kernels.entry_tangent``)"""
        self._entries_stale = True
        self.spring_energy = ti.ndarray(ti.f64, shape=s)
        self.spring_ratio = ti.ndarray(ti.f64, shape=s)
        """stretch over the natural length over the threshold (> 1: past it)"""
        self.force = _vec(n)
        """net node force after ``forces``"""
        self.partial = reduction_scratch(max(n, s))
        self.anchor_k_eff = ti.ndarray(ti.f64, shape=n)
        """each friction anchor's stiffness for the tangent, as the last ``forces`` found it
        (the anchor's own, or the secant of one whose bond slips)"""
        self.anchor_k_eff.from_numpy(np.asarray(model.node_anchor_k, dtype=np.float64))
        self._band = None
        """``drying.gauge_band`` > 0: (offsets, members) of the springs' bands (the model's,
        ``fracture.band_companions``) and each spring's own gauge stretch: the criterion is
        averaged after every geometry pass"""
        if hasattr(model.dev, "band_offset"):
            self._band = (model.dev.band_offset, model.dev.band_member,
                          ti.ndarray(ti.f64, shape=s))
        self._no_moisture = None
        self._no_gauge = None
        self._no_teeth = None
        self._no_chains = None
        self._hold = None
        """(device mask, free count) of a solve with more nodes held (``holding``), or None"""
        self._hold_dev = None
        self.volume = None
        """``clay.volume_stiffness`` > 0: the tets' volume term (``volume.VolumeTerm``), added
        to the forces, the energy, the preconditioner's blocks and the tangent; None: springs
        alone (the default path, which never launches its kernels)"""
        self._no_extra = None
        if model.config.clay.volume_stiffness > 0:
            from tacrack.solvers.volume import VolumeTerm
            self.volume = VolumeTerm(model, state)

    # --- short names for the arrays the kernels take ------------------------------------
    @property
    def x(self):
        return self.state.dev["x"]

    @property
    def v(self):
        return self.state.dev["v"]

    @property
    def node_fixed(self):
        return self.state.dev["node_fixed"] if self._hold is None else self._hold[0]

    @property
    def free_count(self) -> int:
        return self.state.free_count if self._hold is None else self._hold[1]

    @contextmanager
    def holding(self, held: np.ndarray):
        """Within the block the kernels see the state's node mask with the ``held`` nodes
        ((N,) bool) fully held as well (a solve over the rest alone); the state's own mask
        is untouched and in force again after it."""
        fixed = self.state.node_fixed()
        fixed[held] = 7
        if self._hold_dev is None:
            self._hold_dev = ti.ndarray(ti.i32, shape=self.node_count)
        self._hold_dev.from_numpy(fixed)
        self._hold = (self._hold_dev, int((fixed != 7).sum()))
        try:
            yield
        finally:
            self._hold = None

    def table_args(self):
        m = self.model
        return m.table_z, m.table_x_max, m.contact_k

    # --- drying ---------------------------------------------------------------------
    def dry(self, t_now: float, *, incremental: bool | None = None):
        """Update every spring's A, k, L and threshold for drying hour ``t_now``
        (``incremental``: the stiffness law, default the scene's)."""
        if incremental is None:
            incremental = self.model.incremental
        m, d, clay = self.model.dev, self.state.dev, self.model.config.clay
        a3, a2, a1, _ = clay.shrink_coefficients
        K.dry_springs(m.spring_nodes, d["x"], d["spring_alive"], d["spring_surface"],
                      d["spring_exposed_time"], m.spring_rest0, m.spring_spread, m.spring_weight,
                      d["spring_ratio_a"], d["spring_k"], d["spring_rest"], d["spring_threshold"],
                      t_now, a3, a2, a1, clay.shrink_limit, self.model.t_limit, clay.stiffness_base,
                      clay.stiffness_slope, clay.stiffness_offset, clay.elongation_scale,
                      clay.elongation_width, clay.elongation_offset, self.model.threshold_gain,
                      self.model.h_scale, int(incremental), *self._moisture_args(),
                      *self._skin_args())

    def _moisture_args(self):
        """(node moisture, use it, A of wet clay, the shrinkage curve: 0 linear, 1 the
        paper's) for the drying kernel."""
        clay = self.model.config.clay
        if "node_moisture" in self.state.dev:
            curve = SHRINKAGE_CURVES.index(self.model.config.moisture.shrinkage_curve)
            return self.state.dev["node_moisture"], 1, float(clay.shrink_coefficients[3]), curve
        if self._no_moisture is None:
            self._no_moisture = ti.ndarray(ti.f64, shape=1)
        return self._no_moisture, 0, 1.0, 0

    def _skin_args(self):
        """(weight, later weight, its clock, use them) of drying.skin_depth > 0 for the
        drying kernel (``drying.SkinDrying``)."""
        d = self.state.dev
        if "spring_skin" in d:
            return d["spring_skin"], d["spring_skin2"], d["spring_exposed_time2"], 1
        if self._no_moisture is None:  # (the same one-element stand-in as the moisture's)
            self._no_moisture = ti.ndarray(ti.f64, shape=1)
        return self._no_moisture, self._no_moisture, self._no_moisture, 0

    # --- mechanics --------------------------------------------------------------------
    def geometry(self, x=None, *, clamp: bool = False):
        """Per-spring direction, tension, tangent, energy and ratio at x (default: the
        state's positions); ``clamp``: PSD tangent (see ``kernels.spring_geometry``). The
        solver clamps in place instead (``clamp_tangent``, the same values bit for bit); the
        flag stays as the whole-pass reference the tests hold it to."""
        m, d = self.model.dev, self.state.dev
        self._entries_stale = True
        graphs.launch(K.spring_geometry, self.x if x is None else x, m.spring_nodes,
                      d["spring_alive"], m.spring_breakable, d["spring_k"], d["spring_rest"],
                      m.spring_rest0, d["spring_ratio_a"], d["spring_threshold"],
                      self.spring_dir, self.spring_tension, self.spring_ha, self.spring_hb,
                      self.spring_energy, self.spring_ratio, int(clamp), *self._gauge_args(),
                      *self._teeth_args(), *self._drift_args())
        if self._band is not None:
            off, mem, raw = self._band
            graphs.launch(K.band_raw, self.spring_ratio, d["spring_threshold"], raw)
            graphs.launch(K.band_average, raw, d["spring_threshold"], off, mem, self.spring_ratio)
        if self.volume is not None:
            self.volume.geometry(self.x if x is None else x)
            self.volume.exact = 0 if clamp else 1

    def clear_springs(self, springs: np.ndarray):
        """Set the geometry of dead springs as ``geometry`` would (zeros), at those alone."""
        if len(springs) == 0:
            return
        self._entries_stale = True
        # a numpy array straight in (Taichi reads it in place): a Taichi ndarray made per
        # break cost ~1 ms to allocate and free, 578 times in a 32-cube's run
        idx = np.ascontiguousarray(springs, dtype=np.int32)
        K.clear_springs(idx, self.spring_dir, self.spring_tension, self.spring_ha,
                        self.spring_hb, self.spring_energy, self.spring_ratio)
        if self._band is not None:  # the bands that held the dead springs: without them
            off, mem, raw = self._band
            K.band_drop(idx, raw)
            K.band_average(raw, self.state.dev["spring_threshold"], off, mem, self.spring_ratio)
        if self.volume is not None:  # the tets of the dead springs lose their volume term
            self.volume.geometry(self.x)

    def clamp_tangent(self):
        """The PSD tangent (``geometry(clamp=True)``) from the exact one the last ``geometry``
        left at the same positions, bit for bit, in a pass over k and ha only
        (``kernels.clamp_tangent``)."""
        d = self.state.dev
        tooth, _, tooth_stiffness, use = self._teeth_args()
        self._entries_stale = True
        graphs.launch(K.clamp_tangent, d["spring_alive"], d["spring_k"], self.spring_ha,
                      self.spring_hb, tooth, tooth_stiffness, use)
        if self.volume is not None:
            self.volume.exact = 0

    def _gauge_args(self):
        """(gauge_a, gauge_b, gauge_rest, use them: 0 / 1 / 2 with part springs at the ends,
        gauge_a2, gauge_b2, gauge_wa, gauge_wb) for the geometry kernel."""
        d = self.state.dev
        if self._no_gauge is None:
            self._no_gauge = (ti.ndarray(ti.i32, shape=1), ti.ndarray(ti.i32, shape=1),
                              ti.ndarray(ti.f64, shape=1))
        ni, _, nf = self._no_gauge
        if "spring_gauge_a" not in d:
            return (*self._no_gauge, 0, ni, ni, nf, nf)
        if "spring_gauge_wa" in d:
            return (d["spring_gauge_a"], d["spring_gauge_b"], d["spring_gauge_rest"], 2,
                    d["spring_gauge_a2"], d["spring_gauge_b2"], d["spring_gauge_wa"],
                    d["spring_gauge_wb"])
        return d["spring_gauge_a"], d["spring_gauge_b"], d["spring_gauge_rest"], 1, ni, ni, nf, nf

    def _drift_args(self):
        """(drying.break_stretch as the geometry kernel numbers it, the gauge chains' offsets,
        members and member weights) for the geometry kernel; the chains are there only with
        a gauge and a criterion other than 'natural' (``drying.GaugeThresholds``)."""
        mode = BREAK_STRETCHES.index(self.model.config.drying.break_stretch)
        m = self.model.dev
        if hasattr(m, "gauge_offset"):
            return mode, m.gauge_offset, m.gauge_member, m.gauge_weight
        if self._no_chains is None:
            self._no_chains = (ti.ndarray(ti.i32, shape=1), ti.ndarray(ti.i32, shape=1),
                               ti.ndarray(ti.f64, shape=1))
        return (mode, *self._no_chains)

    def _teeth_args(self):
        """(tooth of each spring, tooth strains, tooth stiffnesses, use them) for the geometry
        kernel (drying.threshold_scaling = 'cohesive')."""
        m, d = self.model.dev, self.state.dev
        if "spring_tooth" in d:
            return d["spring_tooth"], m.tooth_strain, m.tooth_stiffness, 1
        if self._no_teeth is None:
            self._no_teeth = ti.ndarray(ti.i32, shape=1)
        return self._no_teeth, m.tooth_strain, m.tooth_stiffness, 0

    def forces(self, x=None) -> tuple[float, float]:
        """Net node forces into ``self.force`` (after ``geometry``); returns
        (RMS force, RMS force scale) over free nodes."""
        m = self.model.dev
        x = self.x if x is None else x
        res = K.node_force(x, self.state.dev["node_anchor"],
                           m.node_anchor_cap, self.anchor_k_eff, m.node_mass, self.node_fixed,
                           m.node_anchor_k, m.csr_offset, m.csr_spring, m.spring_nodes,
                           self.spring_dir, self.spring_tension, self.force, self.partial,
                           self.model.gravity, *self.table_args(),
                           *self._extra(lambda v: v.forces(x)))
        nf = max(1, self.free_count)
        return math.sqrt(res[0] / nf), math.sqrt(res[1] / nf)

    def _extra(self, make, kind: str = "vector"):
        """(the volume term's array ``make(volume)`` makes, 1), or an unread one-element
        stand-in of the same ``kind`` ('vector' or 'matrix') and 0 without the term: the last
        two arguments of ``kernels.node_force`` and ``kernels.block_jacobi``."""
        if self.volume is not None:
            return make(self.volume), 1
        if self._no_extra is None:
            self._no_extra = {"vector": _vec(1), "matrix": ti.Matrix.ndarray(3, 3, ti.f64, shape=1)}
        return self._no_extra[kind], 0

    def energy(self, x=None) -> float:
        """Total potential energy [erg] at x (after ``geometry(x)``)."""
        if self.volume is not None:
            return self._energy(x) + self.volume.energy_sum()
        return self._energy(x)

    def _energy(self, x=None) -> float:
        m = self.model.dev
        return K.total_energy(self.x if x is None else x, self.state.dev["node_anchor"],
                              m.node_anchor_cap, m.x_rest, m.node_mass,
                              m.node_anchor_k, self.spring_energy, self.partial,
                              self.model.gravity, *self.table_args())

    def elastic_energy(self) -> float:
        """The springs' elastic energy plus the volume term's, if any [erg]."""
        e = K.spring_energy_sum(self.spring_energy, self.partial)
        if self.volume is not None:
            e += self.volume.energy_sum()
        return e

    def max_ratio(self) -> float:
        return K.max_ratio(self.spring_ratio, self.partial)

    def ratio(self) -> np.ndarray:
        return self.spring_ratio.to_numpy()

    def tangent_coefs(self):
        """The tangent product's coefficient arguments (``kernels._row``): (directions, ha,
        hb) per spring, or with ``solver.tangent_layout = 'entry'`` (per-entry tangent, ha,
        hb), the per-entry copy brought up to date first if a geometry, clamp or clear
        pass changed the springs' values since."""
        if self.entry_tangent is None:
            return self.spring_dir, self.spring_ha, self.spring_hb
        if self._entries_stale:
            graphs.launch(K.entry_tangent, self.model.dev.csr_spring, self.spring_dir,
                          self.spring_ha, self.spring_hb, self.entry_tangent)
            self._entries_stale = False
        return self.entry_tangent, self.spring_ha, self.spring_hb

    def block_jacobi(self, precond, damp: float):
        """Inverse diagonal 3x3 blocks of K + damp M into ``precond``."""
        m = self.model.dev
        graphs.launch(K.block_jacobi, self.x, m.node_mass, self.node_fixed, self.anchor_k_eff,
                      m.csr_offset, m.csr_spring, self.spring_dir, self.spring_ha,
                      self.spring_hb, precond, *self.table_args(), damp,
                      *self._extra(lambda v: v.diagonal_blocks(self.x), "matrix"))

    def tangent_apply(self, p, q, damp: float) -> float:
        """q = (K + damp M) p; returns p . q."""
        m = self.model.dev
        if self.volume is not None:
            from tacrack.solvers import volume as V
            return V.tangent_apply(p, q, self.x, m.node_mass, self.node_fixed, self.anchor_k_eff,
                                   m.csr_offset, m.csr_neighbour, m.csr_spring,
                                   *self.tangent_coefs(), self.partial, *self.volume.args(),
                                   *self.table_args(), damp)
        return K.tangent_apply(p, q, self.x, m.node_mass, self.node_fixed, self.anchor_k_eff,
                               m.csr_offset, m.csr_neighbour, m.csr_spring,
                               *self.tangent_coefs(), self.partial, *self.table_args(), damp)

    def tangent_apply_dev(self, p, q, damp: float, scal):
        """``tangent_apply`` for the device-scalar PCG: p . q stays on the device (scal)."""
        m = self.model.dev
        if self.volume is not None:
            from tacrack.solvers import volume as V
            V.tangent_apply_dev(p, q, self.x, m.node_mass, self.node_fixed, self.anchor_k_eff,
                                m.csr_offset, m.csr_neighbour, m.csr_spring,
                                *self.tangent_coefs(), self.partial, scal, *self.volume.args(),
                                *self.table_args(), damp)
            return
        K.tangent_apply_dev(p, q, self.x, m.node_mass, self.node_fixed, self.anchor_k_eff,
                            m.csr_offset, m.csr_neighbour, m.csr_spring, *self.tangent_coefs(),
                            self.partial, scal, *self.table_args(), damp)

    def cg_iterations(self, p, q, u, r, precond, z, damp: float, scal, *, unrolled: bool,
                      count: int = 1):
        """``count`` launches of one (``unrolled``: ``kernels.CG_UNROLL``) iteration(s) of the
        device-scalar PCG each: the tangent pass then the update pass
        (``kernels._make_cg_iterations``), through compute graphs (``graphs.Repeat``): the same
        launches, one Python call per power of two."""
        m = self.model.dev
        if self.volume is not None:
            from tacrack.solvers import volume as V
            kern = V.cg_iterations_dev if unrolled else V.cg_iteration_dev
            args = (p, q, self.x, m.node_mass, self.node_fixed, self.anchor_k_eff, m.csr_offset,
                    m.csr_neighbour, m.csr_spring, *self.tangent_coefs(), u, r, precond, z,
                    self.partial, scal, *self.volume.args(), *self.table_args(), damp)
            graphs.repeat(kern)(count, *args)
            return
        kern = K.cg_iterations_dev if unrolled else K.cg_iteration_dev
        args = (p, q, self.x, m.node_mass, self.node_fixed, self.anchor_k_eff, m.csr_offset,
                m.csr_neighbour, m.csr_spring, *self.tangent_coefs(), u, r, precond, z,
                self.partial, scal, *self.table_args(), damp)
        graphs.repeat(kern)(count, *args)

    def omega2_bound(self) -> float:
        """Gershgorin bound of omega_max^2 [1/s^2] from the current stiffnesses. The table's
        contact counts for every node over it on a resting support (any may touch down), on a
        glued one for those within half a cell of its top (a piece cut from the base)."""
        m, d = self.model.dev, self.state.dev
        reach = (math.inf if self.model.config.support.kind == "resting"
                 else 0.5 * self.model.lattice.cell_size)
        return K.gershgorin_omega2(m.node_mass, self.node_fixed, m.node_anchor_k, m.csr_offset,
                                   m.csr_spring, d["spring_k"], d["spring_alive"],
                                   self.model.contact_k, self.partial, self.x,
                                   self.model.table_z, self.model.table_x_max, reach)

    def dot(self, a, b) -> float:
        return K.dot_vec(a, b, self.partial)
