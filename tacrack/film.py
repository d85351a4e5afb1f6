"""The film's clock: the body at any drying hour between two snapshots.

Snapshots are written once per ``frame_every_h`` (plus burst frames); a film wants
frames evenly spaced in drying time, many more of them, and each crack appearing at
the hour it broke. ``Timeline.at(t)`` gives the body at hour ``t``:

- positions (and dryness) interpolated linearly between the snapshots before and
  after ``t``;
- the broken set taken at ``t`` itself: the springs alive in the snapshot before,
  less those the run's break log (``break_round_h``, kept in the newest, full
  snapshots) says broke after it and no later than ``t``; a tet is drawn while it
  was intact in the snapshot before and its six springs are alive at ``t``;
- a piece that broke off and fell (the fall log, ``tacrack.physics.falling``) stays
  where it hung until the hour it fell, then lies where it came to rest. The fall
  itself is played by ``fall_frames``: the drying clock stops while the piece drops.

Without a break log (an older folder, or the newest snapshots damaged) the broken set
steps at the snapshots instead. Reads only the snapshot files, through
``tacrack.recorder.read_frame``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tacrack.recorder import breaks_from_snapshot, falls_from_snapshot, read_frame


@dataclass(frozen=True)
class BodyAt:
    time_h: float
    node_position: np.ndarray
    spring_alive: np.ndarray
    spring_dryness: np.ndarray
    tet_intact: np.ndarray | None


def even_times(t0: float, t1: float, count: int) -> np.ndarray:
    """``count`` drying hours evenly spaced from t0 to t1 (both included)."""
    return np.linspace(float(t0), max(float(t1), float(t0)), max(int(count), 1))


class Timeline:
    """The body of a run at any hour between its first and its last snapshot.

    ``paths``/``times``: the snapshots in time order (ties: file order). ``tet_springs``:
    the lattice's (T, 6) springs of each tet."""

    def __init__(self, paths, times, tet_springs, spring_count: int):
        self.paths = list(paths)
        self.times = np.asarray(times, dtype=np.float64)
        self.tet_springs = np.asarray(tet_springs)
        self.spring_count = int(spring_count)
        self._cache: dict[int, dict] = {}
        self.break_hour = np.full(self.spring_count, np.inf)
        """hour each spring broke (inf: never, or no break log)"""
        self.falls = []
        self.has_log = False
        for path in reversed(self.paths):  # the newest full snapshot holds the whole log
            try:
                snap = read_frame(path)
                log = breaks_from_snapshot(snap)
            except Exception:  # noqa: BLE001 - damaged: try an older one
                continue
            if log is None:
                continue
            for hour, springs in log:
                self.break_hour[springs] = np.minimum(self.break_hour[springs], hour)
            self.falls = falls_from_snapshot(snap) or []
            self.has_log = True
            break

    @property
    def start_h(self) -> float:
        return float(self.times[0])

    @property
    def end_h(self) -> float:
        return float(self.times[-1])

    def _snap(self, k: int) -> dict:
        if k not in self._cache:
            if len(self._cache) >= 3:
                self._cache.pop(min(self._cache))  # the film runs forward
            self._cache[k] = read_frame(self.paths[k])
        return self._cache[k]

    def bracket(self, t: float) -> tuple[int, int, float]:
        """(before, after, weight of after) of hour t: the last snapshot at or before t
        and the first after it."""
        k = int(np.searchsorted(self.times, t + 1e-9, side="right")) - 1
        k = min(max(k, 0), len(self.times) - 1)
        if k == len(self.times) - 1 or t <= self.times[k] + 1e-9:
            return k, k, 0.0
        span = self.times[k + 1] - self.times[k]
        return k, k + 1, float((t - self.times[k]) / span) if span > 0 else 1.0

    def at(self, t: float) -> BodyAt:
        a, b, w = self.bracket(t)
        sa = self._snap(a)
        x = np.asarray(sa["node_position"], np.float64)
        dry = np.asarray(sa["spring_dryness"], np.float64)
        alive = np.asarray(sa["spring_alive"], bool)
        intact = np.asarray(sa["tet_intact"], bool) if "tet_intact" in sa else None
        if b == a:
            return BodyAt(float(t), x, alive, dry, intact)
        sb = self._snap(b)
        xb = np.asarray(sb["node_position"], np.float64)
        x = (1.0 - w) * x + w * xb
        dry = (1.0 - w) * dry + w * np.asarray(sb["spring_dryness"], np.float64)
        t_a = float(self.times[a])
        for fall in self.falls:
            if t_a < fall.time_h <= self.times[b] + 1e-9:
                # a piece that falls in this interval hangs where it was until its hour
                # (interpolated towards where it broke off), then lies where it came to rest
                nodes = fall.nodes
                if t < fall.time_h:
                    u = (t - t_a) / max(fall.time_h - t_a, 1e-12)
                    x[nodes] = (1.0 - u) * np.asarray(sa["node_position"], np.float64)[nodes] \
                        + u * fall.points0
                else:
                    x[nodes] = xb[nodes]
        if self.has_log:
            gone = (self.break_hour > t_a) & (self.break_hour <= t + 1e-9)
            alive = alive & ~gone
            if intact is not None and gone.any():
                intact = intact & alive[self.tet_springs].all(axis=1)
        return BodyAt(float(t), x, alive, dry, intact)

    def falls_between(self, t0: float, t1: float) -> list:
        """Falls whose hour lies in (t0, t1]."""
        return [f for f in self.falls if t0 < f.time_h <= t1 + 1e-9]

    def fall_frames(self, fall, fps: float, slow: float = 1.0):
        """Node positions over the fall ``fall`` at the film's rate: the body at the
        fall's hour with the piece moved along its rigid path, one array per frame
        (``slow`` times slower than real time)."""
        base = self.at(fall.time_h)
        duration = float(fall.result.times_s[-1])
        count = max(int(np.ceil(duration * slow * fps)), 1)
        for i in range(1, count + 1):
            tau = min(i / (slow * fps), duration)
            x = base.node_position.copy()
            x[fall.nodes] = fall.result.points_at(fall.points0, tau)
            yield BodyAt(fall.time_h, x, base.spring_alive, base.spring_dryness, base.tet_intact)
