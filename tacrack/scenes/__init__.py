"""Named scenes and their presets (MODEL.md section 7).

Each scene is a function of the preset that returns a ``SceneConfig``; the
presets differ only in resolution (and in what the run records):
``tiny`` runs in seconds (tests), ``default`` is the demo, ``fine`` is for a GPU.

Sizes (the paper does not give them, MODEL.md section 7):
- cube: 4 cm, the paper's density cube. The skin/core balance that decides
  whether free faces crack depends on the cube count per side n, not on the
  size (skin thickness h = size / n), so the size only sets gravity, which
  hardly matters for the cube.
- plate: 4 x 2 x 1 cm, half (2 cm) over the table edge. The paper's
  10 x 2 x 0.4 cm strip folds flat under its own weight with the paper's wet
  stiffness (E about 12 kPa, MODEL.md section 9) and inverts tets at the fold;
  4 x 2 x 1 cm sags visibly (about 0.6 cm at t = 0) without folding.
- layer: 8 x 8 x 0.5 cm of clay in a dish, its sides held (a piece of a layer
  without edges); dish: the same clay on an 8 cm disc with a free rim.
- cup: 5 cm across, 4 cm tall, walls and floor 1 cm (a bowl shape).
"""
from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Mapping

from tacrack.config import (ConfigError, DryingConfig, GeometryConfig, SceneConfig, SolverConfig,
                            SupportConfig, _show, apply_changes)

PRESETS = ("tiny", "default", "fine")

SOLVER_DEFAULT = SolverConfig(method="static", fracture="local", local_radius=2, drying_step_h=0.25,
                              tolerance=1e-4)
"""The dish's (diffusion model): local breaking (springs broken in one round at least 2 springs
apart), 0.25 h steps. Against sequential breaking at the same 0.25 h step it kept the 24^3
cube's statistics within 10 % at 17 and 25 h (docs/fracture.md), but against the converged
reference (sequential, 0.1 h, tolerance 1e-6) it is 16.8 % off at 17 h on the cube (25.6 % with
seed 1), 15.6 % on the cup and 19.5 % on the layer: docs/benchmarks.md section 8. On the dish
it stays within 10 %, narrowly: 8.8 % from the reference at the tiny preset, 9.4 % from
sequential breaking at the default one. The cube, plate, cup and layer no longer use it."""

SEQUENTIAL_SOLVER = SolverConfig(method="static", fracture="sequential", local_radius=2,
                                 drying_step_h=0.1, tolerance=1e-4, preconditioner="multigrid")
"""The cube's, the plate's and the cup's (the paper's surface model): the only setting found
within 10 % of the converged reference (sequential breaking, 0.1 h, tolerance 1e-6) at the
default resolution (24^3 cube) in every statistic at 17 and 25 h (broken springs, top and
side cracked fraction and spacing): worst 6.1 % with seed 0 and 3.3 % with seed 1, where the
local policy is 16.8 % / 25.6 % off and sequential breaking at 0.25 h steps 10.3 % (13.3 % with
multigrid at tolerance 1e-6; seed 0). It costs 2.35x the local policy's time on the cube
(147.9 s against 63.0 s, one after the other on this 2-core CPU). The default cup: the
reference's statistics exactly (the local policy: 15.6 % off), 2.0x its time; the default
plate: within 1.1 % (the local policy 2.5 %, and 3 fragments against the reference's 4),
1.2x: docs/benchmarks.md section 8."""

SEQUENTIAL_JACOBI_SOLVER = dataclasses.replace(SEQUENTIAL_SOLVER, preconditioner="jacobi")
"""The layer's (diffusion model): sequential breaking, 0.1 h, tolerance 1e-4, block-Jacobi. At
the layer's cell size (h = 0.125) the local policy is 19.5 % / 10.1 % off the converged
reference (two seeds, 4 x 4 cm; 19.1 % from sequential breaking on the default 8 x 8 cm
layer), sequential breaking within 4.9 % / 4.2 % with multigrid and 2.7 % with block-Jacobi,
which is the cheaper of the two on a thin layer glued to its floor (every node is within
four cells of the floor, so Jacobi's CG needs few iterations): docs/benchmarks.md section 8.
It costs 7.0x the local policy's time on the default layer (794.5 against 113.6 s, one after the
other on this 2-core CPU)."""

CUBE_SIZE_CM = 4.0
CUBE_CELLS = {"tiny": 8, "default": 24, "fine": 64}
"""cubes per side of the cube scene"""

PLATE_SIZE_CM = (4.0, 2.0, 1.0)
PLATE_CELL_CM = {"tiny": 0.5, "default": 0.25, "fine": 0.0625}


def cube(preset: str = "default") -> SceneConfig:
    """A 4 cm clay cube glued to its board, drying for 25 h (the paper's photos: 13, 17, 25 h)."""
    n = CUBE_CELLS[preset]
    return SceneConfig(
        name="cube", size=(CUBE_SIZE_CM,) * 3, cell_size=CUBE_SIZE_CM / n, hours=25.0,
        frame_every_h=1.0 if preset != "tiny" else 5.0,
        support=SupportConfig(kind="glued", base_dries=False),
        drying=DryingConfig(stiffness_law="incremental", threshold_spread=0.1),
        solver=SEQUENTIAL_SOLVER,
    )


def local_cube(preset: str = "default") -> SceneConfig:
    """The cube with ``SOLVER_DEFAULT`` (local breaking, 0.25 h, Jacobi), its default until the
    speed-accuracy chart chose ``SEQUENTIAL_SOLVER``. The benchmarks, the studies behind
    docs/resolution.md and docs/fracture.md, and the tests of the solver machinery run it, so
    the figures they printed stay reproducible; not a scene name of its own (a scene file
    ``{"scene": "cube", "solver.fracture": "local", "solver.drying_step_h": 0.25,
    "solver.preconditioner": "jacobi"}`` is the same)."""
    return dataclasses.replace(cube(preset), solver=SOLVER_DEFAULT)


def plate(preset: str = "default") -> SceneConfig:
    """A 4 x 2 x 1 cm plate, half over the table edge (x = 2 cm), drying 60 h under gravity."""
    h = PLATE_CELL_CM[preset]
    return SceneConfig(
        name="plate", size=PLATE_SIZE_CM, cell_size=h, hours=60.0,
        frame_every_h=1.0 if preset != "tiny" else 5.0,
        support=SupportConfig(kind="glued", table_x_max=PLATE_SIZE_CM[0] / 2, base_dries=False),
        drying=DryingConfig(stiffness_law="incremental", threshold_spread=0.1),
        solver=SEQUENTIAL_SOLVER,
    )


LAYER_THICKNESS_CM = 0.5
LAYER_SIDE_CM = {"tiny": 4.0, "default": 8.0, "fine": 8.0}
LAYER_CELL_CM = {"tiny": 0.25, "default": 0.125, "fine": 0.0625}


def layer(preset: str = "default") -> SceneConfig:
    """Clay in a dish, the classic desiccation experiment: a layer (0.5 cm thick; set it
    with --thickness) glued to the dish's floor, its sides held as a piece of an infinite
    layer (cuts through the layer that neither move sideways nor dry), drying 25 h. It
    dries by moisture diffusion with the gauge threshold, and its weak places are regions of
    the paper's cell (0.4 cm: ``drying.spread_length``), so its crack spacing converges under
    refinement (docs/fracture.md: the surface model's one-cell skin makes no sense for a
    layer whose whole depth dries; the cube and the plate keep the paper's surface model,
    which reproduces its figures). It breaks sequentially (``SEQUENTIAL_JACOBI_SOLVER``): the
    local policy was 19.5 % off a converged reference at this cell size."""
    side, h = LAYER_SIDE_CM[preset], LAYER_CELL_CM[preset]
    return SceneConfig(
        name="layer", size=(side, side, LAYER_THICKNESS_CM), cell_size=h, hours=25.0,
        frame_every_h=1.0 if preset != "tiny" else 5.0,
        support=SupportConfig(kind="glued", base_dries=False),
        drying=DryingConfig(stiffness_law="incremental", threshold_spread=0.1, hold_sides=True,
                            model="diffusion", threshold_scaling="gauge", spread_length=0.4),
        solver=SEQUENTIAL_JACOBI_SOLVER,
    )


CUP_SIZE_CM = (5.0, 5.0, 4.0)
CUP_WALL_CM = 1.0
CUP_CELL_CM = {"tiny": 0.25, "default": 1.0 / 6.0, "fine": 0.0625}
"""the wall (and the floor) is 4, 6 and 16 cells thick"""


def cup(preset: str = "default") -> SceneConfig:
    """A clay cup (5 cm across, 4 cm tall, walls and floor 1 cm: geometry 'bowl') glued to its
    board, drying 25 h by the paper's surface model, as the cube. Its rim cracks across in
    blocks from about 13 h, its floor cracks round the edge where the wall stands on it, and
    a few cracks open at the foot; the wall between stays whole. With the diffusion model a
    4 cm cup with 0.5 cm walls dries through and cracks only at its foot and across its
    floor, out of sight (README)."""
    h = CUP_CELL_CM[preset]
    return SceneConfig(
        name="cup", size=CUP_SIZE_CM, cell_size=h, hours=25.0,
        frame_every_h=1.0 if preset != "tiny" else 5.0,
        geometry=GeometryConfig(kind="bowl", wall=CUP_WALL_CM),
        support=SupportConfig(kind="glued", base_dries=False),
        drying=DryingConfig(stiffness_law="incremental", threshold_spread=0.1),
        solver=SEQUENTIAL_SOLVER,
    )


DISH_DIAMETER_CM = 8.0
"""at every preset (the layer's tiny is 4 cm: a 4 cm disc two cells thick cracks only
underneath, its free rim relieving too much of it; 8 cm makes the polygons at h = 0.25 too)"""


def dish(preset: str = "default") -> SceneConfig:
    """Mud in a round dish, 8 cm across: the layer scene's clay, thickness, cell sizes and
    drying (diffusion, gauge threshold), on a disc (geometry 'cylinder') glued to the dish's
    floor, broken by the local policy (``SOLVER_DEFAULT``: within 10 % of sequential breaking
    here, at 6x less time). The rim is free: the mud pulls away from the dish's wall, as in a
    real dish (the layer scene's held sides stand for a layer without edges). Cracks start at the
    rim from about 12 h, run in and join into polygons a few thicknesses across by 17 h."""
    base = layer(preset)
    return dataclasses.replace(
        base, name="dish", size=(DISH_DIAMETER_CM, DISH_DIAMETER_CM, LAYER_THICKNESS_CM),
        geometry=GeometryConfig(kind="cylinder"),
        drying=dataclasses.replace(base.drying, hold_sides=False), solver=SOLVER_DEFAULT).validate()


SCENES = {"cube": cube, "plate": plate, "layer": layer, "cup": cup, "dish": dish}


def get_scene(name: str, preset: str = "default") -> SceneConfig:
    if not isinstance(name, str) or name not in SCENES:
        near = difflib.get_close_matches(name, list(SCENES), n=1) if isinstance(name, str) else []
        hint = f"; did you mean '{near[0]}'?" if near else ""
        raise ConfigError(f"unknown scene {_show(name)}{hint} (choose one of: {', '.join(SCENES)})")
    if not isinstance(preset, str) or preset not in PRESETS:
        raise ConfigError(f"unknown preset {_show(preset)}; choose one of: {', '.join(PRESETS)}")
    return SCENES[name](preset)


def with_changes(config: SceneConfig, **changes) -> SceneConfig:
    """Copy of a scene with top-level fields and nested ones given as 'solver.fracture' etc.
    (or as ``solver={"fracture": ...}``); every value typed and range-checked
    (``tacrack.config.apply_changes``)."""
    return apply_changes(config, changes)


def scene_from_dict(data: Mapping) -> SceneConfig:
    """A scene file's content: ``{"scene": "cube", "preset": "tiny", <changes>}`` (a named
    scene and preset, then changes to its fields, nested or as 'part.field'), or a full
    scene as a run saves it (``SceneConfig.to_json()``: no 'scene' key)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"a scene must be a JSON object, got {_show(data)}")
    data = dict(data)
    if "scene" not in data:
        if "preset" in data:
            raise ConfigError(f"'preset' needs a 'scene' key ({', '.join(SCENES)})")
        if "name" not in data:
            raise ConfigError(f"a scene file needs a 'scene' key ({', '.join(SCENES)}) or a full "
                              "scene (name, size, cell_size, ...)")
        return SceneConfig.from_dict(data)
    base = get_scene(data.pop("scene"), data.pop("preset", "default"))
    return apply_changes(base, data, extra_keys=("scene", "preset"))
