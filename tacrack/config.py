"""Scene and solver configuration: frozen dataclasses, one documented field each.

A scene is data (shape, size, resolution, supports, drying, solver, frames);
``tacrack.scenes`` holds the named scenes and presets.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field

from tacrack.physics.material import PAPER_CLAY, Clay


class ConfigError(ValueError):
    """A configuration value that cannot be simulated."""


@dataclass(frozen=True)
class SupportConfig:
    """The table top the clay rests on (z = 0)."""

    kind: str = "glued"
    """'glued': nodes touching the table are held (clay stuck to its board); 'resting':
    nodes can lift off, cannot sink in (penalty checked on every node, every
    iteration), and touching nodes are kept from sliding by friction anchors."""
    table_x_max: float = math.inf
    """the table ends at x = table_x_max [cm] (the plate overhangs it); inf = everywhere"""
    base_dries: bool = False
    """whether faces lying on the table dry (our choice: they do not; the paper is silent)"""
    contact_stiffness_factor: float = 10.0
    """contact/anchor penalty stiffness as a multiple of the dry spring stiffness (resting only)"""
    lift_tolerance: float = 1e-3
    """a node is touching when z <= lift_tolerance * h (resting only)"""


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
    hold_sides: bool = False
    """the body is a piece of an infinite layer (the test of MODEL.md section 9): its side faces
    are held against sideways motion and, being cuts through the layer, do not dry"""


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
    past in each neighbourhood (no two within one spring of each other), relax, repeat"""
    drying_step_h: float = 0.25
    """drying increment between relaxations [h]"""
    tolerance: float = 1e-4
    """relaxation ends when RMS(net force) <= tolerance * RMS(force scale); a node's force scale is
    the sum of the magnitudes of the spring and gravity forces acting on it"""
    max_newton: int = 60
    """Newton iterations before the relaxation gives up with an error"""
    cg_tolerance: float = 0.1
    """largest relative PCG residual per Newton step (the forcing term is min(this, relative force residual), but no tighter than the tolerance needs)"""
    max_cg: int = 4000
    """PCG iterations per Newton step"""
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


@dataclass(frozen=True)
class SceneConfig:
    """A scene: what to build, how it dries, how it is solved, what is recorded."""

    name: str
    """scene name (cube, plate, ...)"""
    size: tuple[float, float, float]
    """box size [cm] (x, y, z); z is up, the base lies on the table at z = 0"""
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
    clay: Clay = PAPER_CLAY

    def validate(self) -> "SceneConfig":
        def bad(msg):
            raise ConfigError(msg)
        if len(self.size) != 3 or any(not math.isfinite(s) or s <= 0 for s in self.size):
            bad(f"size must be three positive numbers [cm], got {self.size}")
        if not math.isfinite(self.cell_size) or self.cell_size <= 0:
            bad(f"cell size must be positive, got {self.cell_size}")
        if not math.isfinite(self.hours) or self.hours < 0:
            bad(f"hours must be >= 0, got {self.hours}")
        if not math.isfinite(self.frame_every_h) or self.frame_every_h <= 0:
            bad(f"frame interval must be positive, got {self.frame_every_h}")
        s, d, sp = self.solver, self.drying, self.support
        if s.method not in ("static", "dynamic", "implicit"):
            bad(f"solver method must be 'static', 'dynamic' or 'implicit', got {s.method!r}")
        if s.fracture not in ("sequential", "batch", "local"):
            bad(f"fracture policy must be 'sequential', 'batch' or 'local', got {s.fracture!r}")
        if not (0 < s.drying_step_h <= 100) or not math.isfinite(s.drying_step_h):
            bad(f"drying step must be in (0, 100] h, got {s.drying_step_h}")
        if not (0 < s.tolerance < 1):
            bad(f"relaxation tolerance must be in (0, 1), got {s.tolerance}")
        if not (0 < s.dt_factor):
            bad(f"dt factor must be positive, got {s.dt_factor}")
        if s.max_newton < 1 or s.max_cg < 1 or s.max_breaks_per_step < 1:
            bad("iteration and break caps must be >= 1")
        if d.stiffness_law not in ("incremental", "total"):
            bad(f"stiffness law must be 'incremental' or 'total', got {d.stiffness_law!r}")
        if d.crack_clock not in ("own", "outer"):
            bad(f"crack clock must be 'own' or 'outer', got {d.crack_clock!r}")
        if not (0 <= d.threshold_spread < 1):
            bad(f"threshold spread must be in [0, 1), got {d.threshold_spread}")
        if self.spring_weighting not in ("full", "shared"):
            bad(f"spring weighting must be 'full' or 'shared', got {self.spring_weighting!r}")
        if sp.kind not in ("glued", "resting"):
            bad(f"support must be 'glued' or 'resting', got {sp.kind!r}")
        return self

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True, default=str)

    @staticmethod
    def from_dict(data: dict) -> "SceneConfig":
        """Inverse of ``dataclasses.asdict`` (as written to snapshots)."""
        try:
            data = dict(data)
            data["size"] = tuple(float(v) for v in data["size"])
            data["support"] = SupportConfig(**data.get("support", {}))
            data["drying"] = DryingConfig(**data.get("drying", {}))
            data["solver"] = SolverConfig(**data.get("solver", {}))
            data["clay"] = Clay(**{k: tuple(v) if isinstance(v, list) else v
                                   for k, v in data.get("clay", {}).items()})
            if isinstance(data["support"].table_x_max, str):
                data["support"] = dataclasses.replace(
                    data["support"], table_x_max=float(data["support"].table_x_max))
            return SceneConfig(**data).validate()
        except (TypeError, KeyError, ValueError) as exc:
            if isinstance(exc, ConfigError):
                raise
            raise ConfigError(f"malformed scene description: {exc}") from None
