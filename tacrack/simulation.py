"""The drying loop (MODEL.md section 6): dry, relax, break, record.

```
t = 0
repeat until t_end:
    t += drying step
    update every spring from its dryness (L, k, C)
    bring the lattice to rest (static) or integrate through the step (dynamic)
    while some spring is past its threshold: break it / them, expose new surface, relax
    record a frame when a frame time is passed or many springs broke at once
```
Frames go to ``OUT/metrics.csv`` (appended and flushed frame by frame) and
``OUT/snapshots/frame_NNNNN.npz``; ``OUT/lattice.npz`` holds the topology. A
run that fails keeps everything written before the failure.
"""
from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tacrack.config import SceneConfig
from tacrack.model import Model
from tacrack.physics.lattice import Lattice, build_box
from tacrack.physics.surface_state import SurfaceState, fragments
from tacrack.solvers import kernels as K
from tacrack.solvers.dynamic import ExplicitIntegrator
from tacrack.solvers.static import RelaxationError, relax

METRIC_FIELDS = ["time_h", "broken_springs", "surface_springs", "fragments", "max_stretch_ratio",
                 "elastic_energy", "relax_iterations", "cg_iterations", "wall_s", "tip_sag_cm",
                 "breaks_this_step", "break_cap_hit", "released_springs", "snapshot"]


@dataclass
class Frame:
    time_h: float
    broken_springs: int
    surface_springs: int
    fragments: int
    max_stretch_ratio: float
    elastic_energy: float
    relax_iterations: int
    cg_iterations: int
    wall_s: float
    tip_sag_cm: float
    breaks_this_step: int
    break_cap_hit: bool
    released_springs: int = 0
    snapshot: str = ""

    def row(self):
        return [getattr(self, f) for f in METRIC_FIELDS]


@dataclass
class BreakEvent:
    time_h: float
    springs: np.ndarray


@dataclass
class RunResult:
    frames: list = field(default_factory=list)
    breaks: list = field(default_factory=list)
    """BreakEvent per break round, in order"""

    @property
    def first_break_h(self) -> float:
        return self.breaks[0].time_h if self.breaks else math.inf

    def broken_set(self) -> set:
        return set(int(s) for ev in self.breaks for s in ev.springs)


def face_on_table(lattice: Lattice, x_rest: np.ndarray, table_x_max: float) -> np.ndarray:
    """Faces whose three nodes lie on the table top (z = 0, x <= table edge)."""
    on = (np.abs(x_rest[:, 2]) < 1e-9) & (x_rest[:, 0] <= table_x_max + 1e-9)
    return on[lattice.face_nodes].all(axis=1) & (lattice.face_tet_count == 1)


def side_faces(lattice: Lattice, x_rest: np.ndarray) -> np.ndarray:
    """Boundary faces lying in one of the four vertical side planes of the box."""
    lo, hi = x_rest.min(axis=0), x_rest.max(axis=0)
    out = np.zeros(lattice.face_count, dtype=bool)
    for ax in (0, 1):
        for v in (lo[ax], hi[ax]):
            on = np.abs(x_rest[:, ax] - v) < 1e-9
            out |= on[lattice.face_nodes].all(axis=1)
    return out & (lattice.face_tet_count == 1)


class Simulation:
    """One scene, built once; ``run`` advances it through the drying hours."""

    def __init__(self, config: SceneConfig, *, out_dir: str | os.PathLike | None = None,
                 log=None):
        self.config = config.validate()
        self.log = log or (lambda msg: None)
        self.lattice = build_box(config.size, config.cell_size, density=config.clay.density)
        self.model = Model(self.lattice, config)
        m = self.model
        dries = np.ones(self.lattice.face_count, dtype=bool)
        if not config.support.base_dries:
            dries &= ~face_on_table(self.lattice, m.x_rest_np, m.table_x_max)
        if config.drying.hold_sides:
            dries &= ~side_faces(self.lattice, m.x_rest_np)
        self.surface = SurfaceState(self.lattice, face_dries=dries)
        self.spring_exposed_time = np.zeros(self.lattice.spring_count)
        m.spring_surface.from_numpy(self.surface.spring_surface.astype(np.int32))
        self.fixed = m.node_fixed_np.copy()
        self.frozen_nodes = np.zeros(self.lattice.node_count, dtype=bool)
        self.released_count = 0
        self.stall_breaks = 0
        self.spring_broken = np.zeros(self.lattice.spring_count, dtype=bool)
        """springs broken past their threshold (released strands not included)"""
        self.t = 0.0
        self.result = RunResult()
        self.wall0 = time.perf_counter()
        self.frame_index = 0
        self._iters = [0, 0]
        self._breaks_since_frame = 0
        self._cap_hit = False
        self.integrator = None
        if config.solver.method == "dynamic":
            self.integrator = ExplicitIntegrator(m, dt_factor=config.solver.dt_factor,
                                                 damping=config.solver.damping)
        elif config.solver.method == "implicit":
            from tacrack.solvers.implicit import ImplicitIntegrator
            self.integrator = ImplicitIntegrator(m, dt_factor=config.solver.dt_factor,
                                                 damping=config.solver.damping,
                                                 tolerance=config.solver.tolerance)
        self._csr_offset, self._csr_neighbour, _ = self.lattice.node_springs_csr()
        far = m.x_rest_np[:, 0].max()
        self._tip_nodes = np.nonzero(np.abs(m.x_rest_np[:, 0] - far) < 1e-9)[0]
        self.out_dir = Path(out_dir) if out_dir is not None else None
        if self.out_dir is not None:
            self._open_output()

    # --- output ----------------------------------------------------------------
    def _open_output(self):
        out = self.out_dir
        (out / "snapshots").mkdir(parents=True, exist_ok=True)
        for old in (out / "snapshots").glob("frame_*.npz"):
            old.unlink()
        lat, m = self.lattice, self.model
        sup = self.config.support
        table_x_max = sup.table_x_max if math.isfinite(sup.table_x_max) else m.x_rest_np[:, 0].max() + 2 * lat.cell_size
        lo, hi = m.x_rest_np.min(axis=0), m.x_rest_np.max(axis=0)
        pad = 0.5 * max(self.config.size)
        table = np.array([min(lo[0], 0.0) - pad, table_x_max, lo[1] - pad, hi[1] + pad, 0.0])
        np.savez_compressed(
            out / "lattice.npz", cell_size=lat.cell_size, node_rest_position=m.x_rest_np,
            tet_nodes=lat.tet_nodes, tet_springs=lat.tet_springs, tet_faces=lat.tet_faces,
            face_nodes=lat.face_nodes, face_springs=lat.face_springs,
            face_tet_count=lat.face_tet_count, spring_nodes=lat.spring_nodes, table=table,
            scene=self.config.to_json())
        self._csv_file = open(out / "metrics.csv", "w", newline="")
        self._csv = csv.writer(self._csv_file)
        self._csv.writerow(METRIC_FIELDS)
        self._csv_file.flush()

    def close(self):
        if self.out_dir is not None and not self._csv_file.closed:
            self._csv_file.close()

    def snapshot(self) -> dict:
        """A frozen numpy copy of the state (what a snapshot file holds)."""
        m = self.model
        a = m.spring_ratio_a.to_numpy()
        return dict(
            time_h=self.t, node_position=m.x.to_numpy(), spring_alive=self.surface.spring_alive.copy(),
            spring_dryness=self.config.clay.dryness(a), spring_surface=self.surface.spring_surface.copy(),
            broken_springs=int((~self.surface.spring_alive).sum()) - self.released_count,
            released_springs=self.released_count,
            fragments=self.fragment_count(), scene=self.config.to_json())

    def fragment_count(self) -> int:
        alive = self.surface.spring_alive
        lab = fragments(self.lattice.node_count, self.lattice.spring_nodes, alive)
        used = np.unique(self.lattice.spring_nodes[alive].ravel())
        return int(len(np.unique(lab[used])))

    def record(self, *, burst: bool = False) -> Frame:
        m = self.model
        snap = self.snapshot()
        ratio = m.spring_ratio.to_numpy()
        x = snap["node_position"]
        sag = float(np.max(m.x_rest_np[self._tip_nodes, 2] - x[self._tip_nodes, 2]))
        frame = Frame(
            time_h=round(self.t, 6), broken_springs=snap["broken_springs"],
            surface_springs=int(self.surface.spring_surface.sum()), fragments=snap["fragments"],
            max_stretch_ratio=float(ratio.max()) if len(ratio) else 0.0,
            elastic_energy=m.elastic_energy(), relax_iterations=self._iters[0],
            cg_iterations=self._iters[1], wall_s=round(time.perf_counter() - self.wall0, 3),
            tip_sag_cm=sag, breaks_this_step=self._breaks_since_frame, break_cap_hit=self._cap_hit,
            released_springs=self.released_count)
        if not np.isfinite(x).all():
            raise RuntimeError(f"non-finite positions at {self.t:.2f} h: frame not written")
        if self.out_dir is not None:
            name = f"frame_{self.frame_index:05d}.npz"
            np.savez_compressed(self.out_dir / "snapshots" / name, burst=burst, **snap)
            frame.snapshot = name
            self._csv.writerow(frame.row())
            self._csv_file.flush()
        self.frame_index += 1
        self.result.frames.append(frame)
        self._iters = [0, 0]
        self._breaks_since_frame = 0
        self._cap_hit = False
        return frame

    def hold_nodes(self, fixed: np.ndarray):
        """Replace the held-component bit masks of the nodes (1 = x, 2 = y, 4 = z)."""
        self.fixed = np.asarray(fixed, dtype=np.int32).copy()
        f = self.fixed.copy()
        f[self.frozen_nodes] = 7
        self.model.set_fixed(f)

    # --- physics steps -----------------------------------------------------------
    def dry(self, t_now: float):
        self.model.dry(t_now, incremental=self.config.drying.stiffness_law == "incremental")

    def relax(self):
        """Bring the lattice to rest. A relaxation that stalls because the lattice is
        on its way through a large motion (a piece swinging down on a thin ligament)
        has springs past their threshold in its last iterate: those break, as they
        would during the swing, and the relaxation resumes (``stall_breaks``). If
        nothing is past threshold, the error stands."""
        s = self.config.solver
        while True:
            try:
                r = relax(self.model, tolerance=s.tolerance, max_newton=s.max_newton,
                          cg_tolerance=s.cg_tolerance, max_cg=s.max_cg)
            except RelaxationError as exc:
                self._iters[0] += exc.newton_iterations
                self._iters[1] += exc.cg_iterations
                self.model.geometry()
                over = np.nonzero(self.model.spring_ratio.to_numpy() > 1.0)[0]
                if exc.non_finite:
                    raise
                if len(over) == 0:
                    if self._freeze_hinged():
                        continue
                    raise
                self.log(f"{self.t:.2f} h: relaxation stalled in a large motion; "
                         f"{len(over)} springs past threshold break during it")
                self.stall_breaks += len(over)
                self.break_springs(over)
                continue
            self._iters[0] += r.newton_iterations
            self._iters[1] += r.cg_iterations
            return r

    def break_springs(self, springs: np.ndarray):
        """Break springs for good; newly exposed springs start drying now."""
        m = self.model
        new_surface, released = self.surface.break_springs(springs)
        clock = self.t if self.config.drying.crack_clock == "own" else 0.0
        self.spring_exposed_time[new_surface] = clock
        m.spring_alive.from_numpy(self.surface.spring_alive.astype(np.int32))
        m.spring_surface.from_numpy(self.surface.spring_surface.astype(np.int32))
        m.spring_exposed_time.from_numpy(self.spring_exposed_time)
        self.spring_broken[np.asarray(springs, dtype=np.int64)] = True
        self.result.breaks.append(BreakEvent(self.t, np.asarray(springs, dtype=np.int64)))
        self.released_count += len(released)
        self._freeze_unsupported()

    def _freeze_unsupported(self):
        """Pieces that lost all support are frozen where they are (no floor is modelled):
        a quasi-static solve of a free piece under gravity has no equilibrium."""
        lat = self.lattice
        alive = self.surface.spring_alive
        lab = fragments(lat.node_count, lat.spring_nodes, alive)
        held = (self.fixed != 0) | (self.model.node_anchor_k_np > 0)
        supported_labels = np.unique(lab[held])
        free = ~np.isin(lab, supported_labels) & ~self.frozen_nodes
        if free.any():
            self.frozen_nodes |= free
            self.hold_nodes(self.fixed)
            labels, sizes = np.unique(lab[free], return_counts=True)
            big = sizes[sizes >= 8]
            if len(big):
                self.log(f"{self.t:.2f} h: {len(big)} piece(s) of {', '.join(map(str, big))} nodes "
                         f"broke off without support: frozen where they are")

    def _freeze_hinged(self) -> int:
        """Freeze pieces that hang by a hinge: face-connected bodies of intact tets that
        hold no supported node and meet the rest only at edges or vertices. Springs
        have no bending stiffness, so such a piece is a mechanism (it swings); we
        freeze it where it is, like a piece without support. Returns nodes frozen."""
        lat = self.lattice
        lab = self.surface.tet_pieces()
        intact = lab >= 0
        held = (self.fixed == 7) | (self.model.node_anchor_k_np > 0)
        tet_held = held[lat.tet_nodes].any(axis=1) & intact
        supported = np.unique(lab[tet_held])
        loose = intact & ~np.isin(lab, supported)
        nodes = np.unique(lat.tet_nodes[loose].ravel())
        nodes = nodes[~self.frozen_nodes[nodes]]
        if len(nodes) == 0:
            return 0
        self.frozen_nodes[nodes] = True
        self.hold_nodes(self.fixed)
        self.log(f"{self.t:.2f} h: {len(np.unique(lab[loose]))} piece(s) hanging by a hinge "
                 f"({len(nodes)} nodes) frozen where they are")
        return len(nodes)

    def piece_count(self, min_tets: int = 5) -> int:
        """Face-connected bodies of at least ``min_tets`` intact tets."""
        lab = self.surface.tet_pieces()
        _, counts = np.unique(lab[lab >= 0], return_counts=True)
        return int((counts >= min_tets).sum())

    def _over_threshold(self) -> np.ndarray:
        ratio = self.model.spring_ratio.to_numpy()
        over = np.nonzero(ratio > 1.0)[0]
        policy = self.config.solver.fracture
        if policy == "sequential" and len(over) > 1:
            best = over[np.argmax(ratio[over])]  # ties: the lowest index
            return np.array([best])
        if policy == "local" and len(over) > 1:
            return self._local_maxima(over, ratio)
        return over

    def _local_maxima(self, over: np.ndarray, ratio: np.ndarray) -> np.ndarray:
        """The 'local' policy: of the springs past threshold, break the one furthest past
        in each neighbourhood at once (greedy, by ratio, ties by index): a spring is
        taken unless a node of it is within one spring of a spring already taken this
        round. Far-apart cracks advance together, as in batch; near ones one at a time,
        as in sequential, so a break can unload its neighbours before they break."""
        order = over[np.lexsort((over, -ratio[over]))]
        off, nbr = self._csr_offset, self._csr_neighbour
        blocked = np.zeros(self.lattice.node_count, dtype=bool)
        taken = []
        sn = self.lattice.spring_nodes
        for s in order:
            a, b = sn[s]
            if blocked[a] or blocked[b]:
                continue
            taken.append(s)
            for n in (a, b):
                blocked[n] = True
                blocked[nbr[off[n]:off[n + 1]]] = True
        return np.array(taken, dtype=np.int64)

    def step(self, t_next: float) -> int:
        """Advance the drying clock to t_next; returns breaks in this step."""
        cfg = self.config
        self.t = t_next
        self.dry(t_next)
        breaks = 0
        if self.integrator is None:
            self.relax()
            while True:
                over = self._over_threshold()
                if len(over) == 0:
                    break
                room = cfg.solver.max_breaks_per_step - breaks
                if room <= 0:
                    self._cap_hit = True
                    self.log(f"{self.t:.2f} h: break cap {cfg.solver.max_breaks_per_step} per step hit; "
                             f"{len(over)} springs still past threshold")
                    break
                over = over[:room]
                self.break_springs(over)
                breaks += len(over)
                self.relax()
        else:
            integ = self.integrator
            if cfg.solver.adaptive_step:
                integ.update_step()
            seconds = cfg.solver.drying_step_h * 3600.0 / cfg.solver.drying_speedup
            # integrate in slices; breaks checked after each slice
            slices = 8
            for _ in range(slices):
                self._iters[0] += integ.advance(seconds / slices, hour=self.t)
                if K.max_ratio(self.model.spring_ratio, self.model.partial) > 1.0:
                    over = self._over_threshold()
                    room = cfg.solver.max_breaks_per_step - breaks
                    if room <= 0:
                        self._cap_hit = True
                        continue
                    over = over[:room]
                    self.break_springs(over)
                    breaks += len(over)
        self._breaks_since_frame += breaks
        return breaks

    def run(self, hours: float | None = None, *, on_frame=None) -> RunResult:
        cfg = self.config
        t_end = cfg.hours if hours is None else hours
        if self.frame_index == 0:
            if self.integrator is None:
                self.relax()  # settle under gravity before drying starts
            f = self.record()
            if on_frame:
                on_frame(f)
        dt = cfg.solver.drying_step_h
        next_frame = self.t + cfg.frame_every_h
        t_start = self.t
        k = 0
        try:
            while self.t < t_end - 1e-9:
                k += 1
                # drying hours as start + k dt, rounded: no drift from summing dt
                t_next = min(round(t_start + k * dt, 9), t_end)
                breaks = self.step(t_next)
                if self.t >= next_frame - 1e-9 or self.t >= t_end - 1e-9:
                    f = self.record()
                    next_frame += cfg.frame_every_h
                    if on_frame:
                        on_frame(f)
                elif breaks >= cfg.burst_breaks:
                    f = self.record(burst=True)
                    if on_frame:
                        on_frame(f)
        finally:
            self.close()
        return self.result
