"""Continuing a stopped run from its folder: the last good snapshot is a checkpoint
(``tacrack.recorder.find_checkpoint``); ``resume`` builds the simulation of the run's saved
scene and ``restore`` loads the state and the loop's own bookkeeping into it.
"""
from __future__ import annotations

import json
import time

import numpy as np

from tacrack.config import SceneConfig


def resume(cls, folder, *, log=None, observers=()):
    """A simulation that continues the run in ``folder`` from its last good snapshot
    (``tacrack.recorder.find_checkpoint``): the scene the run saved, the state from the
    snapshot, metrics.csv cut back to the rows up to it, frames numbered on from it.
    Its ``run()`` goes on to the scene's hours and writes what the run would have
    written had it never stopped, byte for byte (metrics' wall_s and moisture_s aside).

    Restored beside the state: ``released_count`` (the snapshot's ``released_springs``),
    ``result.breaks`` (the snapshot's break log), ``result.frames`` (metrics.csv's rows),
    the frame index, the drying clock (step k of the run's grid start + k dt, and the
    next frame hour, from the snapshot's hour), the wall clock (from its row's wall_s);
    the per-frame counters start at zero, as after any frame. Raises
    ``tacrack.recorder.ResumeError`` (one line; ``RunComplete`` when the run has
    reached its hours) when the folder cannot be continued."""
    from tacrack.config import ConfigError
    from tacrack.recorder import (Recorder, ResumeError, RunComplete, commit_staging,
                                  compact_before, find_checkpoint, lattice_matches)
    commit_staging(folder)  # a replacement stopped half way: finish it (or drop it)
    cp = find_checkpoint(folder)
    try:
        cfg = SceneConfig.from_dict(json.loads(cp.scene))
    except (ConfigError, ValueError) as exc:
        raise ResumeError(f"the scene saved in {cp.path} does not load ({exc})") from None
    if cfg.to_json() != cp.scene:
        raise ResumeError(f"the scene saved in {cp.path} does not load back as saved "
                          "(written by another version?)")
    if cp.time_h >= cfg.hours - 1e-9:
        compact_before(folder, cp.index)  # finish what a stop after the last frame left
        raise RunComplete(f"{folder} has run its {cfg.hours:g} h already "
                          f"({cp.index + 1} frames): nothing to resume")
    geometry = getattr(cfg, "geometry", None)
    if geometry is not None and geometry.file is not None:  # the run's copy of its body file
        from tacrack.physics.geometry import add_search_dir
        add_search_dir(folder)
    sim = cls(cfg, log=log, observers=observers)
    if cp.lattice_ok and not lattice_matches(folder, sim.model):
        raise ResumeError(f"the lattice built from the saved scene differs from "
                          f"{folder}/lattice.npz (written by another version?)")
    restore(sim, cp)
    sim.recorder = Recorder.continuing(folder, sim.model, cp)
    return sim


def restore(self, cp):
    """Load a checkpoint's state and the loop's own bookkeeping into the simulation
    ``self`` (see ``resume``)."""
    from tacrack.recorder import (ResumeError, breaks_from_snapshot, falls_from_snapshot,
                                  frame_from_row, state_from_snapshot)
    snap, st = cp.snapshot, self.state
    data = state_from_snapshot(snap)
    for name, f in st.fields.items():
        want = (st._count(f.where), 3) if f.vector else (st._count(f.where),)
        if name not in data or data[name].shape != want:
            got = "missing" if name not in data else f"shape {data[name].shape}"
            raise ResumeError(f"{cp.path} does not fit the scene's lattice ({name}: {got}, "
                              f"expected {want})")
    st.load(data)
    st.t = float(snap["time_h"])
    self.released_count = int(snap["released_springs"])
    self.result.frames = [frame_from_row(r) for r in cp.rows()]
    log = breaks_from_snapshot(snap)
    if log is None:  # an older snapshot: the springs broken so far, at the first broken frame
        first = next((f.time_h for f in self.result.frames if f.broken_springs > 0), st.t)
        done = np.nonzero(st.spring_broken)[0]
        log = [(first, done)] if len(done) else []
    self.result.breaks = [_break_event(t, s) for t, s in log]
    self.result.falls = falls_from_snapshot(snap) or []
    if self.moisture is not None:
        self.moisture.update_masks()
        self.moisture.time = st.t * 3600.0
    self.wall0 = time.perf_counter() - self.result.frames[-1].wall_s
    cfg = self.config
    dt, every = cfg.solver.drying_step_h, cfg.frame_every_h
    k = round(st.t / dt)
    t_start = 0.0
    if round(t_start + k * dt, 9) != st.t:  # not on the grid of a run from 0 h: a new grid
        t_start, k = st.t, 0
    next_frame = t_start + every  # as run() steps it: one frame period at a time
    while next_frame - 1e-9 <= st.t:
        next_frame += every
    self._resume_clock = (t_start, k, next_frame)


def _break_event(t, springs):
    from tacrack.simulation import BreakEvent
    return BreakEvent(t, springs)
