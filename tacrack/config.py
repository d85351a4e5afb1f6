"""Scene and solver configuration: frozen dataclasses, one documented field each.

A scene is data (shape, size, resolution, supports, drying, solver, frames);
``tacrack.scenes`` holds the named scenes and presets.

Every field has one rule in ``FIELD_RULES`` (its type and allowed range); a scene is
checked against them (``SceneConfig.validate``) and changes given as data (a scene
file, the command line) are typed by them (``apply_changes``): booleans are JSON
true/false, integers are integers, numbers are numbers (never NaN; infinity only
where a rule allows it, written "inf"), and unknown or repeated keys are refused.
"""
from __future__ import annotations

import dataclasses
import difflib
import json
import math
import numbers
import os
import re
import shutil
from collections.abc import Mapping
from dataclasses import dataclass, field

from tacrack.physics.material import PAPER_CLAY, Clay


class ConfigError(ValueError):
    """A configuration value that cannot be simulated."""


@dataclass(frozen=True)
class SupportConfig:
    """The table top the clay rests on (z = 0)."""

    kind: str = "glued"
    """'glued': nodes touching the table are held (clay stuck to its board); 'resting':
    nodes can lift off and touching nodes are kept from sliding by friction anchors. With
    either, no node sinks into the table (a penalty checked on every node, every
    iteration): a piece cut from its glued base rests on the table instead of passing
    through it."""
    table_x_max: float = math.inf
    """the table ends at x = table_x_max [cm] (the plate overhangs it); inf = everywhere"""
    base_dries: bool = False
    """whether faces lying on the table dry (our choice: they do not; the paper is silent)"""
    contact_stiffness_factor: float = 10.0
    """table contact penalty stiffness (both kinds) and friction anchor stiffness ('resting')
    as a multiple of the dry spring stiffness"""
    base_shear_stiffness: float = math.inf
    """[dyn/cm^3] shear stiffness per area of the clay's bond to the table ('resting'
    support): each touching node's friction anchor gets this times its share of the base
    area, the same compliant base at any h. inf: the anchor stiffness is
    contact_stiffness_factor x the dry spring stiffness per node, as before"""
    base_shear_strength: float = math.inf
    """[dyn/cm^2] shear stress the clay's bond to the table carries before it slips
    ('resting' support: each touching node's friction anchor holds at most this times its
    share of the base area, and follows the node beyond it; a node lifted off the table
    holds nothing). inf: the anchors never slip (docs/fracture.md, 'A base that slips')"""
    table_height: float = 3.0
    """height of the table top above the floor [cm]: a piece that breaks off without
    support (gravity on) falls as a rigid body to the floor at z = -table_height, over the
    table's edge if it hits it, and rests there (``tacrack.physics.falling``)"""


@dataclass(frozen=True)
class DryingConfig:
    """How springs dry (MODEL.md sections 4 and 9)."""

    stiffness_law: str = "incremental"
    """'incremental': force continuous when k changes (a sagged part keeps its sag, MODEL.md
    section 9); 'total': f = K(A) (l - L0 A), the paper read literally"""
    crack_clock: str = "own"
    """'own': a newly exposed spring dries from A = 1 on its own clock (our reading of
    the paper's 'same time course'); 'outer': it takes the outer surface's dryness at once"""
    threshold_spread: float = 0.1
    """xi uniform in [-spread, spread]: threshold 1 + (C(A) - 1)(1 + xi) (our choice; the paper's
    spread is 'given empirically')"""
    spread_length: float = 0.0
    """[cm] correlation length of the spread: 0 (the paper's reading), each spring draws its
    own xi; > 0, springs within one cube of this side share a draw
    (``material.correlated_spread``), so the weak places have a size of their own"""
    hold_sides: bool = False
    """the body is a piece of an infinite layer (the test of MODEL.md section 9): its side faces
    are held against sideways motion and, being cuts through the layer, do not dry"""
    model: str = "surface"
    """'surface': the paper's model, only exposed springs dry, each by A(t) on its own clock;
    'diffusion': a moisture field diffuses through the intact clay and evaporates from exposed
    faces (outer surface and crack walls; faces on the table and held sides sealed), and every
    spring's A, K(A), C(A) follow its local moisture (the ``moisture`` part, docs/moisture.md)"""
    threshold_scaling: str = "fixed"
    """'fixed': the paper's critical elongation C(A), compared with each spring's own stretch, at
    every cell size; 'energy': the critical strain C(A) - 1 scaled by sqrt(h_ref / h) (h_ref =
    0.4 cm, the paper's cell), so the energy per unit crack area is the paper's cell's at any
    resolution; 'gauge': C(A) compared with the stretch over a fixed physical gauge length
    (``gauge_length``), as the paper measured C; 'cohesive': C(A) against each spring's own
    stretch as in 'fixed' (the same strength at any h), but past it a spring softens in
    ``softening_teeth`` steps before it breaks, with the ductility that keeps the energy per
    unit crack area of the paper's cell (a crack band; docs/fracture.md)"""
    break_stretch: str = "natural"
    """the stretch compared with the threshold: 'natural', the length over the natural (dried)
    length, l / (L0 A), a geometric stretch (the paper's, as it measured C); 'elastic', the
    stretch that loads the spring, 1 + (l - L) / (L0 A): it breaks when its tension k (l - L)
    passes what a spring pulled from its natural length to its threshold carries (the press
    test's breaking force); 'either', the larger of the two: a spring breaks at the paper's
    geometric stretch, or sooner where it carries more than that force. All three are the
    same wherever L = L0 A (the total law always; the incremental law until a spring
    stiffens while deformed, which moves L: docs/fracture.md, "A spring that stiffened while
    compressed")"""
    gauge_length: float = 0.4
    """[cm] the gauge of threshold_scaling = 'gauge' (default: the paper's cell, where the
    gauge is the spring itself)"""
    gauge_fit: str = "nearest"
    """how a gauge chain meets ``gauge_length``: 'nearest', whole springs, the odd multiple of
    the spring's length closest to it (so the gauge moves with h: 0.5 / 0.333 / 0.417 cm for
    a 4 cm cube's edges at 24 / 36 / 48 cells); 'exact', the chain's end springs counted in
    part, so the gauge is ``gauge_length`` at any h (``fracture.gauge_chains``)"""
    gauge_band: float = 0.0
    """[cm] threshold_scaling = 'gauge': 0, each spring's criterion is its own gauge's stretch;
    > 0, the mean of the gauge stretches of the parallel springs in its cross-section at the
    same depth below the drying faces whose middles lie within this distance of its own (a band
    across the spring, along the faces: the tip of a crack is read over a width as well as over
    the gauge's length; broken springs left out; ``fracture.band_companions``; docs/fracture.md,
    "The crack tip under refinement")"""
    skin_depth: float = 0.0
    """[cm] surface model: 0 (the paper), only the springs of exposed faces dry, so the dried
    skin is one cell thick at any h; > 0, every spring within this depth of an exposed drying
    face (outer surface or crack wall) dries on the surface's clock, by the share of it that
    lies in the skin, so the skin has a physical thickness (tacrack.physics.skin;
    docs/fracture.md, "The cube with a skin of a physical depth")"""
    softening_teeth: int = 4
    """teeth of the cohesive spring's saw-tooth (threshold_scaling = 'cohesive'): each time
    a spring passes its tooth's strain it keeps a smaller stiffness; past the last it breaks
    (1: brittle)"""


@dataclass(frozen=True)
class MoistureConfig:
    """The moisture field of ``drying.model = 'diffusion'`` (tacrack.physics.moisture; units
    cm, s; w = 1 as made, 0 at the shrink limit). Defaults calibrated on the paper's
    10 x 2 x 0.4 cm plate (docs/moisture.md)."""

    diffusivity_wet: float = 1.0e-4
    """D at w = 1 [cm^2/s]; D(w) = diffusivity_wet exp(-diffusivity_decay (1 - w))"""
    diffusivity_decay: float = 1.3
    """how fast D falls as the clay dries (beta)"""
    evaporation_rate: float = 3.831e-6
    """constant-rate evaporation flux [cm/s of normalised water]"""
    critical_moisture: float = 0.0
    """the surface evaporates at the full rate while w >= this"""
    residual_moisture: float = -0.75
    """air-dry moisture: evaporation stops here (below critical_moisture)"""
    shrinkage_curve: str = "linear"
    """A against the water lost: 'linear' (A = 0.89 + 0.11 clip(w, 0, 1)) or 'paper' (the
    paper's A(t) read against the water lost at a constant drying rate: A(w) = A_paper((1 -
    clip(w, 0, 1)) t_lim), t_lim = 21.03 h where the cubic reaches the shrink limit; slow at the
    wet and at the dry end, as soil shrinkage curves are; docs/moisture.md, 'The shrinkage
    curve')"""
    crack_boundary_layer: float = 0.0
    """l [cm], the still-air layer the surface's evaporation crosses: > 0 slows evaporation
    inside narrow cracks (a wall z below the mouth of a crack delta wide gets exp(-z /
    sqrt(delta l / 2)) of the full rate; docs/moisture.md, 'Narrow cracks'; 2 cm matches the
    calibrated rate in still room air); 0: every crack wall evaporates at the full rate"""


@dataclass(frozen=True)
class SolverConfig:
    """How the lattice is brought to rest and how springs break."""

    method: str = "static"
    """'static': quasi-static Newton-PCG relaxation after every drying step and break round;
    'dynamic': damped explicit (symplectic Euler) integration with a drying-clock speed-up;
    'implicit': backward Euler (Newton-PCG per step), stable far past the explicit limit"""
    fracture: str = "local"
    """'sequential': break the one spring furthest past its threshold, relax, repeat (the accurate
    reference); 'batch': break all that exceed, relax, repeat; 'local': break the one furthest
    past in each neighbourhood (no two within local_radius springs of each other), relax, repeat"""
    local_radius: int = 1
    """'local' policy: springs broken in one round are more than this many springs apart"""
    drying_step_h: float = 0.25
    """drying increment between relaxations [h]"""
    tolerance: float = 1e-4
    """relaxation ends when RMS(net force) <= tolerance * RMS(force scale); a node's force scale is
    the sum of the magnitudes of the spring and gravity forces acting on it"""
    break_reduction: float | None = None
    """static: a break round's relaxation stops once its residual has fallen to this fraction of
    what the round left (or to ``tolerance``, if that is looser); None: to ``tolerance``. The
    residual a break leaves is local, so its fall is the same at any lattice size: 0.05 is about
    one Newton step (the first falls by ~0.03). The step still ends in a relaxation to
    ``tolerance`` (a check), and more break rounds follow if that moves springs past their
    threshold, so every step ends in the same equilibrium test; breaks within the step are
    chosen on a less converged lattice (docs/benchmarks.md, 'Break rounds relaxed by a
    fraction'). Not with ``local_relax``"""
    max_newton: int = 60
    """Newton iterations before the relaxation gives up with an error"""
    cg_tolerance: float = 0.1
    """largest relative PCG residual per Newton step (the forcing term is min(this, relative force residual), but no tighter than the tolerance needs)"""
    max_cg: int = 4000
    """PCG iterations per Newton step"""
    cg_check_every: int = 16
    """PCG iterations between the host's looks at its scalars (alpha, beta and the stopping
    test stay on the device: a few round trips per solve, which a GPU needs; on the CPU as
    fast as a round trip per iteration within noise, docs/benchmarks.md); 0 = the host loop,
    two round trips per iteration. Every value gives the same iterates bit for bit"""
    max_breaks_per_step: int = 5000
    """breaks allowed in one drying step; hitting it is reported in the metrics and the log"""
    dt_factor: float = 0.5
    """dynamic: time step as a fraction of the critical step 2 / omega_max (Gershgorin bound)"""
    damping: float | None = None
    """dynamic: mass-proportional damping rate [1/s]; None picks one that critically damps the lowest mode"""
    drying_speedup: float = 2.0e4
    """dynamic: drying seconds per simulated second"""
    adaptive_step: bool = True
    """dynamic: recompute the step from the current stiffest spring every drying update"""
    local_relax: bool = False
    """static: after a break round relax first only near what it changed (the other nodes held,
    the region grown until its edge is still), one global relaxation checking at the step's end.
    Off by default: on cubes up to 32 a side it saves no work (a round's regions pass half the
    lattice) and keeps the crack statistics (docs/benchmarks.md, 'Break rounds')"""
    preconditioner: str = "jacobi"
    """static and implicit: the Newton-PCG's preconditioner. 'jacobi': the inverse 3x3 diagonal
    blocks (CG iterations grow with the resolution); 'multigrid': one V-cycle of an aggregation
    multigrid (3x3x3 aggregates first, then 2x2x2; rigid-motion coarse space; one damped
    block-Jacobi sweep before and after), the whole PCG iteration one kernel launch, its
    hierarchy rebuilt only when a solve's iterations grow past the rate after the last rebuild
    (tacrack.solvers.multigrid, docs/benchmarks.md section 7)"""
    multigrid_cycle: str = "v"
    """with preconditioner 'multigrid': 'v', the multiplicative V-cycle above; 'additive': the
    finest level additive (z = c D^-1 r + P0 B1 P0^T r, B1 the V-cycle of the coarse levels,
    5x5x5 first aggregates): no pass over the springs inside the cycle, so a PCG iteration
    costs about a block-Jacobi one, for about twice the V-cycle's iterations
    (docs/benchmarks.md section 7, 'The additive cycle')"""
    tangent_precision: str = "f64"
    """storage of what the tangent product streams: each spring's direction and tangent
    coefficients and the block-Jacobi blocks. 'f32' halves those bytes; every sum, the
    forces' tensions, the energy and the CG vectors stay f64 (the directions the forces use
    are then rounded to f32: a relative force error of about 1e-7, far below the Newton
    tolerance). Off by default: it pays only on lattices far larger than the caches
    (docs/benchmarks.md, 'The PCG the solver runs, and f32 storage')"""
    tangent_layout: str = "spring"
    """how the CG's tangent products read the springs' tangent: 'spring', through the
    adjacency's spring index (each spring's direction and coefficients read twice, once
    from each end); 'entry', from a copy per adjacency entry (sqrt(hb) d and ha, in the
    order the product reads them, remade once after each geometry pass: 4 more numbers per
    entry in the storage of ``tangent_precision``). The same tangent; the products differ
    in their last bits only (the rounding of sqrt(hb) d, and the order Taichi's fast math
    gives the two kernels' sums), and the runs compared broke the same springs
    (docs/benchmarks.md, 'The tangent per adjacency entry')"""


@dataclass(frozen=True)
class GeometryConfig:
    """The body's shape (tacrack.physics.geometry, docs/geometry.md). Every shape is made of
    the lattice's cubes (side ``cell_size``), z up, resting on the table at z = 0; its
    bounding box is the scene's ``size``, except for 'voxels' and 'mesh', whose size comes
    from the file (a run saves the size it found)."""

    kind: str = "box"
    """'box': the scene's size; 'cylinder': the upright (elliptic) cylinder inscribed in it;
    'bowl': that cylinder hollowed from the top, open, with walls ``wall`` and a floor
    ``floor`` thick; 'brick_with_hole': the box with a round hole of diameter ``hole`` through
    it along ``hole_axis``; 'l_shape': the box less the block ``cut`` at its far corner (x, y and
    z largest); 'voxels': a boolean array (x, y, z; z up; index 0 on the table) saved with
    numpy.save in ``file``, one cell per element; 'mesh': a closed triangle mesh (STL, OBJ, PLY)
    in ``file``, voxelised at the cell size (a cell is clay where its centre is inside)"""
    file: str | None = None
    """'voxels' (.npy) and 'mesh' (.stl, .obj, .ply): a plain file name, looked for next to the
    scene file (loaded with tacrack.api.load_scene), in the working folder, then in the run's
    folder (a run copies it there)"""
    wall: float = 0.5
    """'bowl': wall thickness [cm] (at least one cell)"""
    floor: float | None = None
    """'bowl': floor thickness [cm], a whole number of cells; None = the wall's, rounded to cells"""
    hole: float | None = None
    """'brick_with_hole': the hole's diameter [cm]; None = half the body's smaller side across it"""
    hole_axis: str = "z"
    """'brick_with_hole': the hole runs along x, y or z (z: a vertical hole, open to the table)"""
    cut: tuple[float, float, float] | None = None
    """'l_shape': the block [cm] (x, y, z; whole numbers of cells) taken from the body's far
    corner; None = half along x and y (rounded down to cells), the full height (an L in plan)"""
    scale: float = 1.0
    """'mesh': centimetres per mesh unit (0.1 for a mesh in millimetres)"""
    jitter: float = 0.0
    """nodes' rest positions moved at random by up to this fraction of the cell along each
    axis (0 to 0.15; not along the normal of a face they lie on), drawn from the scene's
    seed, so that the springs do not all run along the grid's few directions
    (``lattice.jittered``); 0: the regular lattice"""


@dataclass(frozen=True)
class SceneConfig:
    """A scene: what to build, how it dries, how it is solved, what is recorded."""

    name: str
    """scene name (cube, plate, ...)"""
    size: tuple[float, float, float]
    """box size [cm] (x, y, z); z is up, the base lies on the table at z = 0; for another
    ``geometry`` its bounding box (for 'voxels' and 'mesh' the file's: a run saves it)"""
    cell_size: float
    """lattice cube side h [cm]"""
    hours: float = 25.0
    """drying hours to simulate"""
    frame_every_h: float = 1.0
    """drying hours between recorded frames"""
    seed: int = 0
    """seed of the threshold spread (same seed, same cracks)"""
    gravity: bool = True
    """apply gravity (980 cm/s^2)"""
    burst_breaks: int = 20
    """a drying step that breaks at least this many springs writes an extra ('burst') frame"""
    spring_weighting: str = "full"
    """'full': every spring has the full k (the paper's lattice, on which K was fitted; a finite
    body reads stiffer than the bulk by about 1.5 / (cubes across), so stiffness changes with
    resolution); 'shared': a spring's k is scaled by its share of a bulk spring (1/2 on a face,
    1/4 on an edge of the box), so the body's stiffness is the bulk value at any resolution"""
    x_offset: float = 0.0
    """x of the body's left face [cm] (the plate starts on the table and overhangs its edge)"""
    support: SupportConfig = field(default_factory=SupportConfig)
    drying: DryingConfig = field(default_factory=DryingConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)
    moisture: MoistureConfig = field(default_factory=MoistureConfig)
    geometry: GeometryConfig = field(default_factory=GeometryConfig)
    clay: Clay = PAPER_CLAY

    def validate(self) -> "SceneConfig":
        """Check every field against its rule and the rules that tie fields together;
        raises ConfigError with one line naming the field, the value and what is allowed."""
        _check_fields("", self)
        for rule, message in CROSS_RULES:
            text = message(self) if not rule(self) else None
            if text:
                raise ConfigError(text)
        return self

    def to_json(self) -> str:
        """The scene as strict JSON (infinities as "inf"): a valid scene file that
        ``SceneConfig.from_dict(json.loads(...))`` turns back into an equal scene."""
        return json.dumps(_plain(dataclasses.asdict(self)), sort_keys=True, allow_nan=False)

    @staticmethod
    def from_dict(data: Mapping) -> "SceneConfig":
        """Inverse of ``to_json`` / ``dataclasses.asdict`` (as written to snapshots): a full
        scene, nested (``{"solver": {"fracture": "batch"}}``) or dotted
        (``"solver.fracture"``); fields left out take their dataclass defaults."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"a scene must be a JSON object, got {_show(data)}")
        missing = [k for k in ("name", "size", "cell_size") if k not in data]
        if missing:
            raise ConfigError(f"a full scene needs {', '.join(missing)} (or a 'scene' key naming "
                              "a built-in scene to change)")
        return apply_changes(_PLACEHOLDER, data)


# --- field rules -------------------------------------------------------------------------------

PARTS = {"support": SupportConfig, "drying": DryingConfig, "solver": SolverConfig,
         "moisture": MoistureConfig, "geometry": GeometryConfig, "clay": Clay}
"""the nested parts of a scene, by field name"""

FIELD_RULES: dict[str, dict[str, str]] = {
    # kind and range of every field: 'float (lo, hi]', 'float? ...' (also null), 'int [lo, hi]',
    # 'bool', 'a | b' (one of), 'name', 'size ...' (3 numbers), 'cubic ...' (4 numbers).
    # A bound at inf that is closed (']') admits infinity; NaN is never allowed.
    "": {
        "name": "name",
        "size": "size (0, 1e4]",
        "cell_size": "float (0, 1e4]",
        "hours": "float [0, 1000]",
        "frame_every_h": "float (0, 1000]",
        "seed": "int [0, 9223372036854775807]",
        "gravity": "bool",
        "burst_breaks": "int [1, inf)",
        "spring_weighting": "full | shared",
        "x_offset": "float [-1e4, 1e4]",
    },
    "support": {
        "kind": "glued | resting",
        "table_x_max": "float [-inf, inf]",
        "base_dries": "bool",
        "contact_stiffness_factor": "float (0, 1e6]",
        "table_height": "float (0, 1e4]",
        "base_shear_strength": "float (0, inf]",
        "base_shear_stiffness": "float (0, inf]",
    },
    "drying": {
        "stiffness_law": "incremental | total",
        "crack_clock": "own | outer",
        "threshold_spread": "float [0, 1)",
        "spread_length": "float [0, 1e4]",
        "hold_sides": "bool",
        "model": "surface | diffusion",
        "threshold_scaling": "fixed | energy | gauge | cohesive",
        "break_stretch": "natural | elastic | either",
        "gauge_length": "float (0, 1e4]",
        "gauge_fit": "nearest | exact",
        "gauge_band": "float [0, 1e4]",
        "softening_teeth": "int [1, 64]",
        "skin_depth": "float [0, 1e4]",
    },
    "moisture": {
        "diffusivity_wet": "float (0, 1]",
        "diffusivity_decay": "float [0, 50]",
        "evaporation_rate": "float [0, 1]",
        "critical_moisture": "float [-10, 1]",
        "residual_moisture": "float [-10, 1)",
        "shrinkage_curve": "linear | paper",
        "crack_boundary_layer": "float [0, 1e4]",
    },
    "solver": {
        "method": "static | dynamic | implicit",
        "fracture": "sequential | batch | local",
        "local_radius": "int [1, 16]",
        "drying_step_h": "float (0, 100]",
        "tolerance": "float (0, 1)",
        "break_reduction": "float? (0, 1)",
        "max_newton": "int [1, 1000000]",
        "cg_tolerance": "float (0, 1)",
        "max_cg": "int [1, 10000000]",
        "cg_check_every": "int [0, 100000]",
        "max_breaks_per_step": "int [1, inf)",
        "dt_factor": "float (0, 1e6]",
        "damping": "float? [0, inf)",
        "drying_speedup": "float [1, 1e12]",
        "adaptive_step": "bool",
        "local_relax": "bool",
        "preconditioner": "jacobi | multigrid",
        "multigrid_cycle": "v | additive",
        "tangent_precision": "f64 | f32",
        "tangent_layout": "spring | entry",
    },
    "geometry": {
        "kind": "box | voxels | cylinder | bowl | brick_with_hole | l_shape | mesh",
        "file": "name?",
        "wall": "float (0, 1e4]",
        "floor": "float? (0, 1e4]",
        "hole": "float? (0, 1e4]",
        "hole_axis": "x | y | z",
        "cut": "size? (0, 1e4]",
        "scale": "float (0, 1e6]",
        "jitter": "float [0, 0.15]",
    },
    "clay": {
        "density": "float (0, 1e6]",
        "gravity": "float [0, 1e6]",
        "shrink_coefficients": "cubic (-inf, inf)",
        "shrink_limit": "float (0, 1)",
        "stiffness_base": "float (0, inf)",
        "stiffness_slope": "float (-inf, inf)",
        "stiffness_offset": "float (-inf, inf)",
        "stiffness_reference_cell": "float (0, inf)",
        "elongation_scale": "float [0, inf)",
        "elongation_width": "float (0, inf)",
        "elongation_offset": "float (-inf, inf)",
        "volume_stiffness": "float [0, 1e6]",
        "volume_onset": "float (0, 1]",
    },
}

MAX_FRAMES = 10_000
"""recorded frames a run may ask for (hours / frame_every_h)"""
MAX_STEPS = 100_000
"""drying steps a run may ask for (hours / solver.drying_step_h)"""
MAX_SPRINGS = 2_000_000
"""springs the command line builds without --allow-large (the fine cube, 64^3, has 1.61 M)"""
BYTES_PER_SPRING = 800
"""measured peak memory of a run per spring (CPU, about 800 B; 24^3..32^3 cubes)"""
VOLUME_BYTES_PER_TET = 4 * 4 + 6 * 4 + 8 + 16 + 8 + 4 * 24 + 4 * 4
"""device bytes per tet of the volume term (clay.volume_stiffness > 0): nodes, springs, rest
volume, coefficients, energy, the four rows of its tangent product and its four entries in the
node-tet adjacency"""
VOLUME_BYTES_PER_NODE = 24 + 72 + 4
"""and per node: its force, its diagonal block and its adjacency offset"""
BASE_BYTES = 200 * 2**20
"""memory of the interpreter, Taichi and the renderer before the lattice"""

_NAME = re.compile(r"^\w[\w .+-]{0,99}$")
_INTERVAL = re.compile(r"^([\[(])\s*([^,]+),\s*([^\])]+)([\])])$")


@dataclass(frozen=True)
class Rule:
    kind: str  # float, int, bool, choice, name, size, cubic
    lo: float = -math.inf
    hi: float = math.inf
    lo_closed: bool = True
    hi_closed: bool = True
    choices: tuple = ()
    optional: bool = False

    @staticmethod
    def parse(spec: str) -> "Rule":
        if "|" in spec:
            return Rule("choice", choices=tuple(c.strip() for c in spec.split("|")))
        kind, _, interval = spec.partition(" ")
        optional = kind.endswith("?")
        kind = kind.rstrip("?")
        if not interval:
            return Rule(kind, optional=optional)
        m = _INTERVAL.match(interval.strip())
        if not m:
            raise ValueError(f"bad rule {spec!r}")
        num = int if kind == "int" and m.group(2).strip().lstrip("-").isdigit() else float
        lo = num(m.group(2)) if m.group(2).strip() != "-inf" else -math.inf
        num = int if kind == "int" and m.group(3).strip().isdigit() else float
        hi = num(m.group(3)) if m.group(3).strip() != "inf" else math.inf
        return Rule(kind, lo, hi, m.group(1) == "[", m.group(4) == "]", optional=optional)

    def allowed(self) -> str:
        """What the rule allows, in words."""
        if self.kind == "bool":
            return "true or false"
        if self.kind == "choice":
            return "one of " + ", ".join(f"'{c}'" for c in self.choices)
        if self.kind == "name":
            return ("a plain name (letters, digits, space, '.', '_', '+', '-'; starting with a "
                    "letter or digit; no path separators)")
        if self.kind == "size" and self.lo == 0 and not self.lo_closed:
            return f"three positive numbers [cm] (a list), each at most {_num(self.hi)}"
        what = {"float": "a number", "int": "an integer", "size": "a list of 3 numbers",
                "cubic": "a list of 4 numbers"}[self.kind]
        if self.lo == -math.inf and self.hi == math.inf:
            if self.hi_closed:
                return what + ' (not NaN; infinity is written "inf")' + (" or null" if self.optional else "")
            rng = ""
            what = what.replace("a number", "a finite number").replace(" numbers", " finite numbers")
        elif self.hi == math.inf and not self.hi_closed:
            rng = f" {'>=' if self.lo_closed else '>'} {_num(self.lo)}"
        else:
            rng = (f" in {'[' if self.lo_closed else '('}{_num(self.lo)}, {_num(self.hi)}"
                   f"{']' if self.hi_closed else ')'}")
        if self.kind in ("size", "cubic") and rng:
            rng = "," + rng.replace(" in ", " each in ").replace(" >", " each >")
        return what + rng + (" or null" if self.optional else "")

    def in_range(self, v) -> bool:
        if v != v:  # NaN
            return False
        if math.isinf(v) and not ((v > 0 and self.hi == math.inf and self.hi_closed)
                                  or (v < 0 and self.lo == -math.inf and self.lo_closed)):
            return False
        lo_ok = v >= self.lo if self.lo_closed else v > self.lo
        hi_ok = v <= self.hi if self.hi_closed else v < self.hi
        return lo_ok and hi_ok

    def coerce(self, path: str, value, *, text: bool = True):
        """The field's value from ``value``, or ConfigError. ``text``: value comes from a file or
        the command line (lists for tuples; "inf" strings for infinities) rather than code."""
        def bad():
            raise ConfigError(f"{path} must be {self.allowed()}, got {_show(value)}")
        if value is None:
            if self.optional:
                return None
            bad()
        if self.kind == "bool":
            if isinstance(value, (bool,)) or type(value).__name__ == "bool_":
                return bool(value)
            bad()
        if self.kind == "choice":
            if isinstance(value, str) and value in self.choices:
                return value
            bad()
        if self.kind == "name":
            if isinstance(value, str) and _NAME.fullmatch(value) and value.strip() == value:
                return value
            bad()
        if self.kind in ("size", "cubic"):
            n = 3 if self.kind == "size" else 4
            if not isinstance(value, (list, tuple)) or len(value) != n:
                bad()
            try:
                return tuple(Rule("float", self.lo, self.hi, self.lo_closed, self.hi_closed)
                             ._number(value[i], text) for i in range(n))
            except ValueError:
                bad()
        try:
            return self._number(value, text)
        except ValueError:
            bad()

    def _number(self, value, text):
        if isinstance(value, bool) or type(value).__name__ == "bool_":
            raise ValueError
        if self.kind == "int":
            if not isinstance(value, numbers.Integral):
                raise ValueError
            v = int(value)
        else:
            if isinstance(value, str) and text and value.strip().lower() in _INF_WORDS:
                v = _INF_WORDS[value.strip().lower()]
            elif isinstance(value, numbers.Real):
                v = float(value)
            else:
                raise ValueError
        if not self.in_range(v):
            raise ValueError
        return v


_INF_WORDS = {"inf": math.inf, "+inf": math.inf, "infinity": math.inf, "-inf": -math.inf,
              "-infinity": -math.inf}
RULES = {part: {name: Rule.parse(spec) for name, spec in fields.items()}
         for part, fields in FIELD_RULES.items()}
_PLACEHOLDER = SceneConfig(name="scene", size=(1.0, 1.0, 1.0), cell_size=1.0)


def _show(value, limit: int = 60) -> str:
    """A value as the user wrote it (JSON), on one line, cut to ``limit`` characters."""
    try:
        text = json.dumps(value, default=repr)
    except (TypeError, ValueError, RecursionError):
        text = repr(value)
    text = text.replace("\n", "\\n").replace("\r", "\\r")
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _num(x) -> str:
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    if isinstance(x, int) or (float(x).is_integer() and abs(x) < 1e5):
        return str(int(x))
    return f"{x:g}".replace("e+0", "e").replace("e+", "e").replace("e-0", "e-")


def _plain(obj):
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, float) and math.isinf(obj):
        return "inf" if obj > 0 else "-inf"
    return obj


def field_names() -> list[str]:
    """Every settable key: top-level fields and nested ones as 'part.field'."""
    return [f"{part}.{name}" if part else name for part, fields in RULES.items() for name in fields]


def _check_fields(part: str, obj) -> None:
    names = {f.name for f in dataclasses.fields(obj)}
    for name, rule in RULES[part].items():
        if name not in names:
            continue
        rule.coerce(f"{part}.{name}" if part else name, getattr(obj, name), text=False)
    if not part:
        for sub, cls in PARTS.items():
            val = getattr(obj, sub)
            if not isinstance(val, cls):
                raise ConfigError(f"{sub} must be a {cls.__name__}, got {_show(val)}")
            _check_fields(sub, val)


def unknown_key(key: str, extra=()) -> ConfigError:
    """The error for a key that is no field, with the closest valid name (or the valid ones)."""
    names = field_names() + list(extra)
    part, dot, sub = key.partition(".")
    if dot and part not in PARTS and part not in RULES[""]:
        near = [f"{p}.{sub}" for p in difflib.get_close_matches(part, list(PARTS), n=1, cutoff=0.5)]
        if near and near[0] in names:
            return ConfigError(f"unknown field {_show(key)}; did you mean '{near[0]}'?")
        return ConfigError(f"unknown part {_show(part)} in {_show(key)}; the parts are "
                           f"{', '.join(PARTS)}")
    if dot and part in PARTS:
        near = difflib.get_close_matches(sub, list(RULES[part]), n=1, cutoff=0.6)
        if near:
            return ConfigError(f"unknown field {_show(key)}; did you mean '{part}.{near[0]}'?")
        return ConfigError(f"unknown field {_show(key)}; {part} has {', '.join(RULES[part])}")
    leaf = [n for n in names if n.split(".")[-1] == key and n != key]
    near = leaf or difflib.get_close_matches(key, names, n=1, cutoff=0.6)
    if near:
        return ConfigError(f"unknown field {_show(key)}; did you mean '{near[0]}'?")
    return ConfigError(f"unknown field {_show(key)}; the fields are {', '.join(list(extra) + list(RULES['']))} "
                       f"and {', '.join(p + '.*' for p in PARTS)}")


def apply_changes(config: SceneConfig, changes: Mapping, *, extra_keys=()) -> SceneConfig:
    """Copy of ``config`` with ``changes``: top-level fields, nested ones as
    ``{"solver": {"fracture": "batch"}}`` or ``"solver.fracture"``, or whole parts
    (``solver=SolverConfig(...)``). Every value is typed and range-checked by its
    rule; unknown keys, keys given twice and values of the wrong type are refused."""
    flat: dict[str, object] = {}
    whole: dict[str, object] = {}

    def put(key, value):
        if key in flat:
            raise ConfigError(f"{key} is given twice")
        flat[key] = value

    for key, value in changes.items():
        if not isinstance(key, str):
            raise ConfigError(f"field names must be strings, got {_show(key)}")
        if key in PARTS:
            if isinstance(value, PARTS[key]):
                whole[key] = value
            elif isinstance(value, Mapping):
                for sub, v in value.items():
                    if not isinstance(sub, str):
                        raise ConfigError(f"field names must be strings, got {_show(sub)}")
                    put(f"{key}.{sub}", v)
            else:
                raise ConfigError(f"{key} must be an object of {key} fields "
                                  f"(e.g. {{\"{key}\": {{\"{next(iter(RULES[key]))}\": ...}}}}), "
                                  f"got {_show(value)}")
        else:
            put(key, value)
    top, nested = {}, {}
    for key, value in flat.items():
        part, _, sub = key.rpartition(".")
        if part not in RULES or part == "" and "." in key or sub not in RULES[part]:
            raise unknown_key(key, extra_keys)
        v = RULES[part][sub].coerce(key, value)
        if part:
            nested.setdefault(part, {})[sub] = v
        else:
            top[key] = v
    for part in set(whole) | set(nested):
        top[part] = dataclasses.replace(whole.get(part, getattr(config, part)), **nested.get(part, {}))
    return dataclasses.replace(config, **top).validate()


# --- rules that tie fields together ---------------------------------------------------------

def cube_counts(size, cell_size) -> tuple[int, int, int] | None:
    """Cubes along x, y, z (as tacrack.physics.lattice.box_voxels counts them), or None when
    the size is not a whole number of cells along some axis."""
    out = []
    for s in size:
        n = s / cell_size
        if n < 1 - 1e-9 or (abs(n - round(n)) > 0.01 * max(1.0, n) and abs(n - round(n)) > 0.01):
            return None
        out.append(int(round(n)))
    return tuple(out)


def _cells_message(c: SceneConfig) -> str:
    for axis, s in zip("xyz", c.size):
        if cube_counts((s,), c.cell_size) is None:
            if s / c.cell_size < 1 - 1e-9:
                return f"cell_size {c.cell_size:g} cm is larger than the body along {axis} ({s:g} cm)"
            return (f"size along {axis} ({s:g} cm) is not a whole number of cells of "
                    f"cell_size {c.cell_size:g} cm")
    return ""


def lattice_counts(config: SceneConfig) -> dict[str, int]:
    """Nodes, springs and tets of the scene's lattice, without building it (a shape other
    than a box is voxelised, its file read: tacrack.physics.geometry)."""
    if config.geometry.kind != "box":
        from tacrack.physics.geometry import counts
        return counts(config)
    nx, ny, nz = cube_counts(config.size, config.cell_size)
    edges = nx * (ny + 1) * (nz + 1) + (nx + 1) * ny * (nz + 1) + (nx + 1) * (ny + 1) * nz
    diagonals = nx * ny * (nz + 1) + nx * (ny + 1) * nz + (nx + 1) * ny * nz
    return {"nodes": (nx + 1) * (ny + 1) * (nz + 1), "springs": edges + diagonals,
            "tets": 5 * nx * ny * nz}


def _c_at_limit(c: SceneConfig) -> float:
    return c.clay.elongation_scale + c.clay.elongation_offset


def _geometry_message(c: SceneConfig) -> str:
    from tacrack.physics.geometry import shape_problem
    return shape_problem(c)


CROSS_RULES = (
    (lambda c: c.geometry.kind in ("voxels", "mesh") or cube_counts(c.size, c.cell_size) is not None,
     _cells_message),
    (lambda c: False, _geometry_message),  # the message is '' when the geometry is fine
    (lambda c: c.hours / c.frame_every_h <= MAX_FRAMES,
     lambda c: f"hours / frame_every_h = {c.hours:g} / {c.frame_every_h:g} asks for "
               f"{c.hours / c.frame_every_h:.3g} frames; at most {MAX_FRAMES} are allowed"),
    (lambda c: c.hours / c.solver.drying_step_h <= MAX_STEPS,
     lambda c: f"hours / solver.drying_step_h = {c.hours:g} / {c.solver.drying_step_h:g} asks "
               f"for {c.hours / c.solver.drying_step_h:.3g} drying steps; at most {MAX_STEPS} are allowed"),
    (lambda c: min(c.clay.stiffness_slope * a + c.clay.stiffness_offset
                   for a in (c.clay.shrink_limit, 1.0)) > 0,
     lambda c: f"clay stiffness K(A) = stiffness_base ({c.clay.stiffness_slope:g} A + "
               f"{c.clay.stiffness_offset:g}) must be positive for A in [shrink_limit, 1]"),
    (lambda c: _c_at_limit(c) > 1,
     lambda c: f"clay.elongation_scale + clay.elongation_offset (the critical stretch C at the "
               f"shrink limit) must be > 1, got {_c_at_limit(c):g}"),
    (lambda c: (1.0 - c.clay.shrink_limit) / c.clay.elongation_width <= 700,
     lambda c: f"clay.elongation_width {c.clay.elongation_width:g} is so small that C(A) overflows "
               f"(needs (1 - shrink_limit) / elongation_width <= 700)"),
    (lambda c: c.moisture.residual_moisture < c.moisture.critical_moisture,
     lambda c: f"moisture.residual_moisture ({c.moisture.residual_moisture:g}) must be below "
               f"moisture.critical_moisture ({c.moisture.critical_moisture:g})"),
    (lambda c: c.drying.skin_depth == 0 or c.drying.model == "surface",
     lambda c: f"drying.skin_depth ({c.drying.skin_depth:g}) belongs to drying.model = 'surface'; "
               "the diffusion model dries every spring by its moisture"),
    (lambda c: c.drying.gauge_fit == "nearest" or c.drying.threshold_scaling == "gauge",
     lambda c: f"drying.gauge_fit = {c.drying.gauge_fit!r} belongs to drying.threshold_scaling = "
               f"'gauge' (it is {c.drying.threshold_scaling!r})"),
    (lambda c: c.drying.gauge_band == 0 or c.drying.threshold_scaling == "gauge",
     lambda c: f"drying.gauge_band ({c.drying.gauge_band:g}) belongs to drying.threshold_scaling = "
               f"'gauge' (it is {c.drying.threshold_scaling!r})"),
    (lambda c: c.clay.volume_stiffness == 0 or c.solver.method != "dynamic",
     lambda c: f"clay.volume_stiffness ({c.clay.volume_stiffness:g}) needs solver.method "
               "'static' or 'implicit' (the explicit step's stable time step does not count "
               "the volume term)"),
    (lambda c: not (c.solver.local_relax and c.solver.break_reduction is not None),
     lambda c: "solver.break_reduction and solver.local_relax are two ways of relaxing break "
               "rounds; set one of them"),
)
"""(holds(config), message(config)) pairs checked after the field rules"""


# --- limits before work -----------------------------------------------------------------------

def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (MemAvailable), or None if unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def estimate_resources(config: SceneConfig) -> dict[str, float]:
    """Lattice counts, peak memory and disk (lattice + every regular frame, uncompressed:
    an upper bound) of a run, from the scene alone."""
    n = lattice_counts(config)
    frames = math.floor(config.hours / config.frame_every_h + 1e-9) + 2
    per_frame = 24 * n["nodes"] + 10 * n["springs"] + 2048
    lattice = 24 * n["nodes"] + 8 * n["springs"] + 56 * n["tets"] + 40 * 2 * n["tets"]
    memory = BASE_BYTES + BYTES_PER_SPRING * n["springs"]
    if config.clay.volume_stiffness > 0:  # the volume term's device arrays (solvers.volume)
        memory += VOLUME_BYTES_PER_TET * n["tets"] + VOLUME_BYTES_PER_NODE * n["nodes"]
    return dict(n, memory=memory, frames=frames, disk=lattice + frames * per_frame)


def _mb(b: float) -> str:
    return f"{b / 2**30:.1f} GB" if b >= 2**30 else f"{b / 2**20:.0f} MB"


def check_resources(config: SceneConfig, out_dir=None, *, allow_large: bool = False) -> dict:
    """Refuse (ConfigError) a scene too big to run here, before anything is allocated:
    more than MAX_SPRINGS springs (unless ``allow_large``), more memory than is available,
    more disk than is free at ``out_dir``. Returns the estimate."""
    est = estimate_resources(config)
    if est["springs"] > MAX_SPRINGS and not allow_large:
        raise ConfigError(
            f"the scene has {est['springs']:,} springs ({est['nodes']:,} nodes, about "
            f"{_mb(est['memory'])} of memory); the limit is {MAX_SPRINGS:,} springs "
            "(pass --allow-large to run it anyway)")
    mem = available_memory()
    if mem is not None and est["memory"] > mem:
        raise ConfigError(f"the scene needs about {_mb(est['memory'])} of memory "
                          f"({est['springs']:,} springs); {_mb(mem)} is available")
    if out_dir is not None:
        probe = os.path.abspath(os.fspath(out_dir))
        while not os.path.exists(probe) and os.path.dirname(probe) != probe:
            probe = os.path.dirname(probe)
        try:
            free = shutil.disk_usage(probe).free
        except OSError:
            free = None
        if free is not None and est["disk"] > free:
            raise ConfigError(f"the run may write up to {_mb(est['disk'])} ({est['frames']} frames) "
                              f"into {out_dir}; {_mb(free)} is free there")
    return est
