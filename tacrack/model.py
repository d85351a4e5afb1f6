"""The model: what does not change while the lattice is solved (plain data).

Topology (the lattice), masses, supports, material constants and the per-spring
constants fixed at build time (rest length L0, threshold spread, stiffness
weight, breakable flag). Everything a step changes lives in ``tacrack.state``.
``build_model`` makes the numpy arrays and their device copies once; nothing
here launches a kernel.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from tacrack.config import SceneConfig
from tacrack.physics.lattice import Lattice
from tacrack.physics.material import correlated_spread, threshold_spread
from tacrack.physics.supports import base_area, face_dries, initial_held, on_table_nodes
from tacrack.physics.topology import node_depth


@dataclass
class Model:
    """Units CGS. Node arrays have shape (node_count,), spring arrays (spring_count,)."""

    lattice: Lattice
    config: SceneConfig
    h_scale: float
    """cell size over the paper's reference cell (k scales with it)"""
    t_limit: float
    """drying hour at which A reaches the shrink limit"""
    threshold_gain: float
    """factor on every spring's critical strain C(A) - 1 (1, or sqrt(h_ref / h) with
    drying.threshold_scaling = 'energy')"""
    gravity: float
    """[cm/s^2]; 0 when the scene turns gravity off"""
    table_z: float
    table_x_max: float
    """the table's edge [cm] (1e30 for an endless table)"""
    contact_k: float
    """table contact penalty stiffness [dyn/cm] (any node below the table top)"""
    force_scale_floor: float
    """an unloaded lattice's forces are compared with a dry spring stretched by 1e-9 h"""
    damp_unit: float
    """omega^2 of a wet spring on an average node [1/s^2]: the unit of the relaxation's
    Levenberg-Marquardt term"""
    x_rest: np.ndarray
    """rest positions [cm] (lattice positions shifted by the scene's x offset)"""
    node_on_table: np.ndarray
    node_anchor_k: np.ndarray
    """friction anchor stiffness per node [dyn/cm] (resting support)"""
    node_anchor_cap: np.ndarray
    """the most an anchor pulls [dyn] before the bond slips: support.base_shear_strength
    times the node's share of the base area (1e300 where it never slips)"""
    held0: np.ndarray
    """held-component bit mask at the start (1 = x, 2 = y, 4 = z; 7 = glued)"""
    spring_breakable: np.ndarray
    """False for springs with both ends glued: they carry no load and never break"""
    spring_spread: np.ndarray
    """the seeded threshold perturbation xi of each spring"""
    spring_weight: np.ndarray
    """stiffness weight (1, or the spring's bulk share with spring_weighting='shared')"""
    face_dries: np.ndarray
    """faces that dry once exposed (False on the table unless the base dries, and on held sides)"""
    node_depth: np.ndarray
    """rest distance [cm] of each node below the surface that dries at the start (the
    depth a crack reaching it has; ``topology.node_depth``)"""
    tooth_strain: np.ndarray
    """rho_i: the strain of each tooth of the cohesive spring's saw-tooth, over the peak
    strain C(A) - 1 (``fracture.teeth_tables``; [1] for the brittle spring)"""
    tooth_stiffness: np.ndarray
    """s_i: each tooth's stiffness over the intact spring's ([1] for the brittle spring)"""
    csr: tuple
    """node -> (neighbour, spring) gather adjacency (offsets, neighbour, spring)"""
    dev: SimpleNamespace
    """device copies of the constant arrays (Taichi ndarrays), made once"""

    @property
    def node_count(self) -> int:
        return self.lattice.node_count

    @property
    def spring_count(self) -> int:
        return self.lattice.spring_count

    @property
    def incremental(self) -> bool:
        return self.config.drying.stiffness_law == "incremental"


def threshold_gain(config: SceneConfig, h: float) -> float:
    """The factor on the critical strain that ``drying.threshold_scaling`` asks for."""
    if config.drying.threshold_scaling == "energy":
        return math.sqrt(config.clay.stiffness_reference_cell / h)
    return 1.0


def softening(config: SceneConfig, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(tooth strains, tooth stiffnesses) of the springs: brittle ([1], [1])
    unless ``drying.threshold_scaling = 'cohesive'``, whose springs soften in
    ``drying.softening_teeth`` teeth with the ductility that keeps the energy per crack
    area of the paper's cell (``fracture.crack_band_ductility``)."""
    from tacrack.physics.fracture import crack_band_ductility, teeth_tables
    if config.drying.threshold_scaling != "cohesive":
        return np.ones(1), np.ones(1)
    n = config.drying.softening_teeth
    return teeth_tables(crack_band_ductility(h, config.clay.stiffness_reference_cell, n), n)


def build_model(lattice: Lattice, config: SceneConfig) -> Model:
    import taichi as ti

    clay, sup = config.clay, config.support
    h = lattice.cell_size
    table_x_max = float(sup.table_x_max) if math.isfinite(sup.table_x_max) else 1e30
    k_dry = float(clay.stiffness(clay.shrink_limit, h))
    # the table top pushes back on any node below it, glued or resting: a glued node is
    # held anyway, and a piece cut from its glued base would otherwise swing through it
    contact_k = sup.contact_stiffness_factor * k_dry
    x0 = lattice.node_position.copy()
    x0[:, 0] += config.x_offset
    on_table = on_table_nodes(x0, table_x_max)
    held = initial_held(x0, on_table, config)
    anchor_k = np.where(on_table, contact_k, 0.0) if sup.kind == "resting" else np.zeros(len(x0))
    if sup.kind == "resting" and math.isfinite(sup.base_shear_stiffness):
        # a per-area shear stiffness: the same compliant base at any h
        anchor_k = np.where(on_table, sup.base_shear_stiffness * base_area(lattice, x0, table_x_max), 0.0)
    anchor_cap = np.full(len(x0), 1e300)
    if sup.kind == "resting" and math.isfinite(sup.base_shear_strength):
        anchor_cap = np.where(on_table, sup.base_shear_strength * base_area(lattice, x0, table_x_max),
                              1e300)
    sn = lattice.spring_nodes
    breakable = ~((held[sn[:, 0]] == 7) & (held[sn[:, 1]] == 7))
    weight = lattice.spring_share() if config.spring_weighting == "shared" else np.ones(len(sn))
    if config.drying.spread_length > 0:
        mid = 0.5 * (lattice.node_position[sn[:, 0]] + lattice.node_position[sn[:, 1]])
        spread = correlated_spread(mid, config.drying.threshold_spread, config.seed,
                                   config.drying.spread_length)
    else:
        spread = threshold_spread(len(sn), config.drying.threshold_spread, config.seed)
    off, nbr, spr = lattice.node_springs_csr()
    dries = face_dries(lattice, x0, config, table_x_max)
    tooth_strain, tooth_stiffness = softening(config, h)
    outer = lattice.boundary_faces()
    skin = np.zeros(len(x0), dtype=bool)
    skin[lattice.face_nodes[outer[dries[outer]]].ravel()] = True

    def up(a, dtype=ti.f64, vec=False):
        arr = (ti.Vector.ndarray(a.shape[1], dtype, shape=len(a)) if vec
               else ti.ndarray(dtype, shape=a.shape))
        arr.from_numpy(a)
        return arr

    dev = SimpleNamespace(
        x_rest=up(x0, vec=True), node_mass=up(lattice.node_mass),
        node_anchor_k=up(anchor_k), node_anchor_cap=up(anchor_cap), csr_offset=up(off.astype(np.int32), ti.i32),
        csr_neighbour=up(nbr, ti.i32), csr_spring=up(spr, ti.i32),
        spring_nodes=up(sn.astype(np.int32), ti.i32),
        spring_rest0=up(lattice.spring_rest_length), spring_spread=up(spread),
        spring_weight=up(weight), spring_breakable=up(breakable.astype(np.int32), ti.i32),
        tooth_strain=up(tooth_strain), tooth_stiffness=up(tooth_stiffness))
    depth = node_depth(x0, h, skin)
    if config.drying.gauge_band > 0:  # the criterion's bands: fixed geometry, made once
        from tacrack.physics.fracture import band_companions
        # the bands are the grid's: found on the grid itself, so a jittered lattice has them too
        band_off, band_mem = band_companions(lattice.node_grid * h, sn, depth, h,
                                             config.drying.gauge_band)
        dev.band_offset, dev.band_member = up(band_off, ti.i32), up(band_mem, ti.i32)
    return Model(
        lattice=lattice, config=config, h_scale=h / clay.stiffness_reference_cell,
        t_limit=clay.limit_time(), threshold_gain=threshold_gain(config, h),
        gravity=clay.gravity if config.gravity else 0.0,
        table_z=0.0, table_x_max=table_x_max, contact_k=contact_k,
        force_scale_floor=k_dry * h * 1e-9,
        damp_unit=float(clay.stiffness(1.0, h)) / float(lattice.node_mass.mean()),
        x_rest=x0, node_on_table=on_table, node_anchor_k=anchor_k,
        node_anchor_cap=anchor_cap, held0=held,
        spring_breakable=breakable, spring_spread=spread, spring_weight=weight,
        face_dries=dries, node_depth=depth, tooth_strain=tooth_strain,
        tooth_stiffness=tooth_stiffness, csr=(off, nbr, spr), dev=dev)
