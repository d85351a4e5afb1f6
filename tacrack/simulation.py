"""The drying loop (MODEL.md section 6): dry, step, break, record.

```
t = 0
repeat until t_end:
    t += drying step
    update every spring from its dryness (L, k, C)          Mechanics.dry
    move the lattice through the step (relax or integrate)   the stepper
        while some spring is past its threshold:             break_round
            break some (the fracture policy), expose new surface, freeze what lost support
    record a frame when a frame time is passed or many springs broke at once   Recorder
```
The parts: ``tacrack.model`` (constants) and ``tacrack.state`` (what changes),
``tacrack.solvers.ops.Mechanics`` (kernel launchers), a stepper from
``tacrack.solvers.stepper``, the fracture policies of ``tacrack.physics.fracture``,
the support rules of ``tacrack.physics.supports``, and ``tacrack.recorder``.
Observers (``observers=[fn]``, called as ``fn(event, **info)`` with events 'relax',
'advance', 'break', 'frame') let benchmarks and tests watch a run.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from tacrack.config import SceneConfig
from tacrack.drying import GaugeThresholds, MoistureDrying, SkinDrying, SofteningTeeth
from tacrack.model import build_model
from tacrack.physics import fracture, supports
from tacrack.physics.geometry import build_body
from tacrack.physics.surface_state import break_springs
from tacrack.physics.topology import (csr_rows, fragment_count, fragments, still_joined, tet_pieces,
                                      topology)
from tacrack.recorder import Frame, Recorder, snapshot_dict
from tacrack.solvers.ops import Mechanics
from tacrack.solvers.stepper import make_stepper
from tacrack.state import new_state


@dataclass
class BreakEvent:
    time_h: float
    springs: np.ndarray


@dataclass
class RunResult:
    frames: list = field(default_factory=list)
    breaks: list = field(default_factory=list)
    """BreakEvent per break round, in order"""
    falls: list = field(default_factory=list)
    """recorder.FallEvent per piece that broke off and fell, in order"""

    @property
    def first_break_h(self) -> float:
        return self.breaks[0].time_h if self.breaks else math.inf

    def broken_set(self) -> set:
        return set(int(s) for ev in self.breaks for s in ev.springs)


class Simulation:
    """One scene, built once; ``run`` advances it through the drying hours.
    ``Simulation.resume(folder)`` builds one that continues a stopped run."""

    _resume_clock = None
    """(t_start, steps taken, next frame hour) of the run a resumed one continues"""

    def __init__(self, config: SceneConfig, *, out_dir: str | os.PathLike | None = None,
                 log=None, observers=()):
        self.config = config.validate()
        self.log = log or (lambda msg: None)
        self.observers = list(observers)
        self.lattice, self.config = build_body(self.config, out_dir)  # the scene as run: a file's body, its size
        self.model = build_model(self.lattice, self.config)
        self.state = new_state(self.model)
        self.mech = Mechanics(self.model, self.state,
                              precision=self.config.solver.tangent_precision,
                              layout=self.config.solver.tangent_layout)
        self.moisture = (MoistureDrying(self.model, self.state)
                         if self.config.drying.model == "diffusion" else None)
        self._skin = (SkinDrying(self.model, self.state)
                      if self.config.drying.skin_depth > 0 else None)
        self._gauge = (GaugeThresholds(self.model, self.state)
                       if self.config.drying.threshold_scaling == "gauge" else None)
        self._teeth = (SofteningTeeth(self.model, self.state)
                       if len(self.model.tooth_strain) > 1 else None)
        self.stepper = make_stepper(self.mech, self.config.solver)
        self.recorder = Recorder(out_dir, self.model)
        self.result = RunResult()
        self.released_count = 0
        self.geometry_kept = False
        """the last break round left the spring geometry current (``take_kept_geometry``)"""
        self.wall0 = time.perf_counter()
        self._iters = [0, 0]
        self._breaks_since_frame = 0
        self._cap_hit = False
        self._breaks_this_step = 0
        self._events_this_step = 0
        self._pieces_checked = False
        """whether break_springs has looked for unsupported pieces once (then only a split
        can make new ones)"""
        self._fragments = None
        """(fragment count, alive springs it was counted for): ``fragment_count``"""
        self.disturbed = np.zeros(self.lattice.node_count, dtype=bool)
        """nodes whose loads changed since the last relaxation took it (the ends of springs
        broken since; a stepper may relax near them first and clears it)"""
        self._moisture_wall = 0.0
        self._slips = bool((self.model.node_anchor_cap < 1e300).any())
        self.ever_slipped = np.zeros(self.lattice.node_count, dtype=bool)
        """base nodes whose anchor has slipped at least once"""
        far = self.model.x_rest[:, 0].max()
        self._tip_nodes = np.nonzero(np.abs(self.model.x_rest[:, 0] - far) < 1e-9)[0]

    @classmethod
    def resume(cls, folder, *, log=None, observers=()) -> "Simulation":
        """A simulation that continues the run in ``folder`` from its last good snapshot,
        byte for byte (``tacrack.resume``)."""
        from tacrack.resume import resume
        return resume(cls, folder, log=log, observers=observers)

    def mean_moisture(self) -> float:
        return float("nan") if self.moisture is None else self.moisture.mean()

    @property
    def t(self) -> float:
        return self.state.t

    @property
    def frame_index(self) -> int:
        """Frames recorded so far."""
        return self.recorder.frame_index

    def close(self):
        self.recorder.close()

    # --- what a stepper calls (tacrack.solvers.stepper.Host) ------------------------------
    def count(self, newton: int, cg: int):
        self._iters[0] += newton
        self._iters[1] += cg

    def notify(self, event: str, **info):
        for fn in self.observers:
            fn(event, **info)

    def slip_round(self) -> int:
        """Move the anchors of a base that slipped (``support.base_shear_strength``): the
        relaxation capped their pull (``kernels._anchor_pull``); each such anchor now
        follows its node to the offset that pulls exactly the cap, so the forces, and the
        equilibrium, stay as they are (``supports.slip_anchors``). Returns how many."""
        if not self._slips:
            return 0
        st, m = self.state, self.model
        new, slipped = supports.slip_anchors(st.pull("x"), st.pull("node_anchor"),
                                             m.node_anchor_k, m.node_anchor_cap)
        n = int(slipped.sum())
        if n:
            st.set("node_anchor", new)
            self.ever_slipped |= slipped
        return n

    def break_round(self) -> int:
        """Move the anchors of a base that slipped, then break (or, for cohesive springs,
        soften) what the fracture policy picks, within the per-step cap; returns how many
        springs it broke or softened."""
        s = self.config.solver
        self.geometry_kept = False
        self.slip_round()
        over = fracture.select(s.fracture, self.mech.ratio(), self.lattice, self.model.csr,
                               s.local_radius)
        if len(over) == 0:
            self.geometry_kept = True  # no spring changed (a slip moves anchors only)
            return 0
        # a cohesive spring passes up to one threshold per tooth before it breaks
        cap = s.max_breaks_per_step * len(self.model.tooth_strain)
        room = cap - self._events_this_step
        if room <= 0:
            if not self._cap_hit:
                self.log(f"{self.t:.2f} h: break cap {s.max_breaks_per_step} per "
                         f"step hit; {len(over)} springs still past threshold")
            self._cap_hit = True
            self.geometry_kept = True
            return 0
        over = over[:room]
        self.fail_springs(over)
        self._events_this_step += len(over)
        return len(over)

    def fail_springs(self, springs: np.ndarray, *, count: bool = True):
        """Springs past their threshold: brittle ones break; cohesive ones move to their
        next tooth and break past the last (``drying.SofteningTeeth``). ``count``: the
        breaks count in the step's (a break round's do; a stalled relaxation's do not)."""
        springs = np.asarray(springs, dtype=np.int64)
        self.geometry_kept = False
        if self._teeth is not None:
            soft = springs
            springs = self._teeth.advance(springs)
            if len(springs) < len(soft):
                self.disturbed[self.lattice.spring_nodes[soft].ravel()] = True
                self.state.sync()
        if len(springs):
            self.break_springs(springs)
            if count:
                self._breaks_this_step += len(springs)

    def break_springs(self, springs: np.ndarray):
        """Break springs for good; newly exposed springs start drying now; pieces left
        without support freeze."""
        st = self.state
        springs = np.asarray(springs, dtype=np.int64)
        fixed = supports.holding_nodes(st.node_held, self.model.node_anchor_k) | st.node_frozen
        new_surface, released = break_springs(self.lattice, st, self.model.face_dries, springs,
                                              fixed=fixed)
        dead = np.concatenate([springs, released])
        clock = self.t if self.config.drying.crack_clock == "own" else 0.0
        if self._skin is None:
            st.spring_exposed_time[new_surface] = clock
        else:  # the skin's clocks start where the new walls raise a weight (SkinDrying)
            self._skin.expose(dead, new_surface, clock)
        st.spring_broken[springs] = True
        self.disturbed[self.lattice.spring_nodes[springs].ravel()] = True
        st.changed("spring_alive", index=dead)
        st.changed("spring_surface", "spring_exposed_time", index=new_surface)
        self.result.breaks.append(BreakEvent(self.t, springs))
        self.released_count += len(released)
        if self.moisture is not None:  # read by the next moisture step only: made then
            self.moisture.masks_stale = True
        if self._gauge is not None:
            self._gauge.cut(np.concatenate([springs, released]))
        # after the first check every unsupported piece is frozen at once; if these breaks
        # split no piece (each broken spring's ends still share an alive neighbour), no
        # piece is new, so none can be unsupported
        if self._pieces_checked and still_joined(self.model.csr, self.lattice.spring_nodes,
                                                 st.spring_alive, dead):
            loose, lab = np.zeros(self.lattice.node_count, dtype=bool), None
            if self._fragments is not None:  # no piece split or went: the count stands
                self._fragments = (self._fragments[0], int(st.spring_alive.sum()))
        else:
            self._pieces_checked = True
            loose, lab = supports.unsupported_nodes(self.lattice, st.spring_alive, st.node_held,
                                                    self.model.node_anchor_k, st.node_frozen,
                                                    labels=True)
        fell = self._drop(loose, lab) if loose.any() and self.model.gravity > 0 else None
        if fell is not None:
            self._freeze(fell, "fell", quiet=True)  # _drop said where they came to rest
            loose &= ~fell
        self._freeze(loose, "broke off without support")
        # a node left without any spring carries nothing and is carried by nothing: on a
        # resting base its anchor and the one-sided contact alone leave it all but free,
        # which stalls the relaxation (docs/fracture.md); it stays where it is. Only the
        # ends of the springs that went now can have become so.
        ends = np.unique(self.lattice.spring_nodes[dead].ravel())
        touching = csr_rows(self.model.csr[0], self.model.csr[2], ends)
        held = self.lattice.spring_nodes[touching[st.spring_alive[touching]]].ravel()
        lone = np.zeros(self.lattice.node_count, dtype=bool)
        lone[ends[~np.isin(ends, held)]] = True
        self._freeze(lone & ~st.node_frozen, "left without springs", quiet=True)
        st.sync()
        # what the spring geometry reads changed only at the dead springs (no piece moved, no
        # tooth or gauge changed): their entries are set as the geometry pass would set them,
        # and the next break relaxation starts from the rest as it stands (``take_kept_geometry``)
        self.geometry_kept = fell is None and self._teeth is None and self._gauge is None
        if self.geometry_kept:
            self.mech.clear_springs(dead)
        self.notify("break", springs=springs, released=released)

    def take_kept_geometry(self) -> bool:
        """Whether the spring geometry is still the one the last relaxation left at the
        current positions, up to what ``break_round`` / ``break_springs`` set themselves: the
        last break round changed nothing else it reads. Asked once (the answer is reset), by
        the static solver before a break round's relaxation or a check."""
        kept, self.geometry_kept = self.geometry_kept, False
        return kept

    def freeze_hinged(self) -> int:
        st = self.state
        nodes = supports.hinged_nodes(self.lattice, st.tet_intact, st.node_held,
                                      self.model.node_anchor_k, st.node_frozen)
        self._freeze(nodes, "hanging by a hinge")
        st.sync()
        return int(nodes.sum())

    def _drop(self, loose: np.ndarray, lab: np.ndarray | None = None):
        """Let each piece of ``loose`` nodes that holds an intact tet fall as a rigid body to
        its rest on the floor (``physics.falling``; the table a box down to the floor); its
        nodes are then frozen there. Pieces without an intact tet (debris the renderer does
        not draw) freeze where they are. Pieces do not collide with the rest of the body."""
        from tacrack.physics.falling import Obstacles, fall
        from tacrack.recorder import FallEvent
        st, lat, m = self.state, self.lattice, self.model
        if lab is None:  # the pieces' labels (``fragments`` of the alive springs)
            lab = fragments(lat.node_count, lat.spring_nodes, st.spring_alive)
        # the loose nodes that belong to an intact tet (from the loose nodes' own tets: a
        # pass over every tet cost ~4 ms a call, 169 calls in a 32-cube's run)
        near = topology(lat).tets_of_nodes(np.nonzero(loose)[0])
        drawn = np.zeros(lat.node_count, dtype=bool)
        drawn[lat.tet_nodes[near[st.tet_intact[near]]].ravel()] = True
        pieces = np.unique(lab[loose & drawn])
        if not len(pieces):
            return None
        x = st.pull("x")
        edge = m.table_x_max if m.table_x_max < 1e29 else math.inf
        table = Obstacles(z_top=m.table_z, z_floor=m.table_z - self.config.support.table_height,
                          x_max=edge)
        fell = np.zeros(lat.node_count, dtype=bool)
        for p in pieces:
            # the whole piece, nodes frozen before (as a hinge) included: it falls as one
            nodes = np.nonzero(lab == p)[0]
            start = x[nodes].copy()
            # the quasi-static body meets the table only at its top (and a resting one sinks
            # into it by the contact's penalty): an overhang that hangs down past the edge
            # can reach under it. Released there, the piece would start inside the block; it
            # starts beside it or on it instead, moved out the shorter way (+x or +z).
            under = (start[:, 2] < table.z_top) & (start[:, 0] < table.x_max)
            if under.any():
                out_x = table.x_max - start[under, 0].min()  # inf for an endless table
                out_z = table.z_top - start[under, 2].min()
                if out_x < out_z:
                    start[:, 0] += out_x + 1e-6 * lat.cell_size
                else:
                    start[:, 2] += out_z + 1e-6 * lat.cell_size
            res = fall(start, lat.node_mass[nodes], table, gravity=m.gravity)
            self.result.falls.append(FallEvent(self.t, nodes, start, res))
            x[nodes] = res.final_points
            fell[nodes] = True
            self.log(f"{self.t:.2f} h: a piece of {len(nodes)} nodes broke off and fell to the "
                     f"floor ({res.times_s[-1]:.2f} s{'' if res.at_rest else ', not at rest'})")
        st.set("x", x)
        v = st.pull("v")
        v[loose] = 0.0
        st.set("v", v)
        return fell

    def _freeze(self, nodes: np.ndarray, why: str, *, quiet: bool = False):
        """Freeze pieces: a quasi-static solve of a free piece under gravity has no
        equilibrium. A piece that broke off has fallen to the floor first (``_drop``) and
        freezes there; a hinged piece, or any piece without gravity, where it is."""
        if not nodes.any():
            return
        self.state.node_frozen[nodes] = True
        self.state.changed("node_frozen")
        n = int(nodes.sum())
        if n >= 8 and not quiet:
            self.log(f"{self.t:.2f} h: {n} nodes {why}: frozen where they are")

    # --- reading the state ----------------------------------------------------------------
    def fragment_count(self) -> int:
        """Pieces with an alive spring; remembered while the breaks since split no piece
        (``break_springs``: ``still_joined``), for as many alive springs as then."""
        alive = int(self.state.spring_alive.sum())
        if self._fragments is None or self._fragments[1] != alive:
            self._fragments = (fragment_count(self.lattice.node_count, self.lattice.spring_nodes,
                                              self.state.spring_alive), alive)
        return self._fragments[0]

    def deepest_crack(self) -> float:
        """[cm] rest depth of the deepest broken spring's deeper end (0 without a break)."""
        broken = self.state.spring_broken
        if not broken.any():
            return 0.0
        d = self.model.node_depth[self.lattice.spring_nodes[broken]].max()
        return float(d) if np.isfinite(d) else float("nan")

    def piece_count(self, min_tets: int = 5) -> int:
        """Face-connected bodies of at least ``min_tets`` intact tets."""
        lab = tet_pieces(self.lattice, self.state.tet_intact)
        _, counts = np.unique(lab[lab >= 0], return_counts=True)
        return int((counts >= min_tets).sum())

    def snapshot(self) -> dict:
        """A frozen numpy copy of the state (what a snapshot file holds)."""
        broken = int((~self.state.spring_alive).sum()) - self.released_count
        snap = snapshot_dict(self.model, self.state, fragments=self.fragment_count(),
                             broken=broken, released=self.released_count,
                             breaks=self.result.breaks, falls=self.result.falls)
        if self.config.drying.gauge_band > 0 or self.config.drying.break_stretch != "natural":
            # a criterion no numpy of the frame recomputes (a band's mean; the rests' drift)
            snap["spring_ratio"] = self.mech.ratio()
        return snap

    def record(self, *, burst: bool = False) -> Frame:
        snap = self.snapshot()
        x = snap["node_position"]
        if not np.isfinite(x).all():
            raise RuntimeError(f"non-finite positions at {self.t:.2f} h: frame not written")
        ratio = self.mech.ratio()
        sag = float(np.max(self.model.x_rest[self._tip_nodes, 2] - x[self._tip_nodes, 2]))
        frame = Frame(
            time_h=round(self.t, 6), broken_springs=snap["broken_springs"],
            surface_springs=int(self.state.spring_surface.sum()), fragments=snap["fragments"],
            max_stretch_ratio=float(ratio.max()) if len(ratio) else 0.0,
            elastic_energy=self.mech.elastic_energy(), relax_iterations=self._iters[0],
            cg_iterations=self._iters[1], wall_s=round(time.perf_counter() - self.wall0, 3),
            tip_sag_cm=sag, breaks_this_step=self._breaks_since_frame, break_cap_hit=self._cap_hit,
            released_springs=self.released_count, mean_moisture=self.mean_moisture(),
            moisture_s=round(self._moisture_wall, 3), deepest_crack_cm=self.deepest_crack())
        try:
            self.recorder.write(frame, snap, burst=burst)
        except BaseException:
            self._forget_failed_frame()
            raise
        newton = getattr(self.stepper, "newton", None)
        if newton is not None:  # a run resumed from this frame starts without solver history
            newton.forget_history()
        self.result.frames.append(frame)
        self._iters = [0, 0]
        self._breaks_since_frame = 0
        self._cap_hit = False
        self._moisture_wall = 0.0
        self.notify("frame", frame=frame)
        return frame

    # --- the loop -------------------------------------------------------------------------
    def step(self, t_next: float) -> int:
        """Advance the drying clock to t_next; returns breaks in this step."""
        if self.moisture is not None:
            t0 = time.perf_counter()
            # after breaks; with narrow cracks every step, as the cracks' openings move
            if self.moisture.masks_stale or self.moisture.boundary_layer > 0:
                self.moisture.update_masks()
            info = self.moisture.step((t_next - self.state.t) * 3600.0)
            self._moisture_wall += time.perf_counter() - t0
            if not info["converged"]:
                self.log(f"{t_next:.2f} h: moisture step ended at its Picard cap "
                         f"(last change {info['change']:.1e})")
        self.state.t = t_next
        self.mech.dry(t_next)
        self._breaks_this_step = 0
        self._events_this_step = 0
        self.stepper.step(self, self.config.solver.drying_step_h)
        self._breaks_since_frame += self._breaks_this_step
        return self._breaks_this_step

    def run(self, hours: float | None = None, *, on_frame=None) -> RunResult:
        cfg = self.config
        t_end = cfg.hours if hours is None else hours
        ended = False
        try:
            if self.recorder.frame_index == 0:
                self.stepper.settle(self)
                f = self.record()
                if on_frame:
                    on_frame(f)
            dt = cfg.solver.drying_step_h
            if self._resume_clock is not None:  # a resumed run: the clock of the run it continues
                t_start, k, next_frame = self._resume_clock
                self._resume_clock = None
            else:
                next_frame = self.t + cfg.frame_every_h
                t_start = self.t
                k = 0
            while self.t < t_end - 1e-9:
                k += 1
                # drying hours as start + k dt, rounded: no drift from summing dt
                breaks = self.step(min(round(t_start + k * dt, 9), t_end))
                if self.t >= next_frame - 1e-9 or self.t >= t_end - 1e-9:
                    f = self.record()
                    next_frame += cfg.frame_every_h
                elif breaks >= cfg.burst_breaks:
                    f = self.record(burst=True)
                else:
                    continue
                if on_frame:
                    on_frame(f)
            ended = True
        finally:
            try:
                self.recorder.close()  # the frame in flight written, or its error raised
            except BaseException:
                self._forget_failed_frame()
                if ended:
                    raise
                # else the error that ended the run stands; the frames are counted right
        return self.result

    def _forget_failed_frame(self):
        """Drop the frame whose files could not be written from the result (the recorder
        writes in the background, so the failure comes a frame late)."""
        bad = self.recorder.failed_frame
        if bad is not None:
            self.result.frames = [f for f in self.result.frames if f is not bad]
