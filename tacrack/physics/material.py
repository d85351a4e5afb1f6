"""The paper's measured clay (MODEL.md section 3): shrinkage A(t), stiffness K(A),
critical elongation C(A), density, gravity, and the per-spring threshold spread.

Units: CGS (cm, g, s, dyn); drying time in hours.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def _cubic(t, a3, a2, a1, a0):
    return ((a3 * t + a2) * t + a1) * t + a0


@dataclass(frozen=True)
class Clay:
    """Wheat-flour clay as measured in the paper's section 3 (MODEL.md section 3)."""

    density: float = 1.27
    """rho [g/cm^3]: a 4 cm cube weighs 81 g (paper section 3)"""
    gravity: float = 980.0
    """g [cm/s^2], downward (paper)"""
    shrink_coefficients: tuple[float, float, float, float] = (0.000014, -0.00041, -0.0028, 1.0)
    """A(t) = a3 t^3 + a2 t^2 + a1 t + a0, t in hours: cubic fit to a 0.4 x 10 x 2 cm strip's length (paper)"""
    shrink_limit: float = 0.89
    """A stops at this ratio (paper: length stops changing after about 20 h)"""
    stiffness_base: float = 2.07e4
    """K(A) = stiffness_base * (stiffness_slope * A + stiffness_offset) [dyn/cm] (press test, paper)"""
    stiffness_slope: float = -98.1
    stiffness_offset: float = 99.1
    stiffness_reference_cell: float = 0.4
    """h_ref [cm]: K was fitted on a 1.6 cm cube modelled by 4x4x4 cubes (paper)"""
    elongation_scale: float = 6.6e-4
    """C(A) = scale * exp((A - limit) / width) + offset (paper; exponent read as (A - 0.89)/0.01476, MODEL.md section 3)"""
    elongation_width: float = 0.01476
    elongation_offset: float = 1.05
    volume_stiffness: float = 0.0
    """beta: each intact tet also resists being compressed below ``volume_onset`` of its
    natural volume, with an energy 1/2 kappa V_n (J0 - V / V_n)^2, kappa = beta E, E = 1.8 k / h
    the lattice's Young's modulus from the tet's springs (ours, not the paper's: 0, springs
    alone, is the paper's lattice; springs alone have no volume term, so a crushed tet costs
    little and turns inside out: docs/fracture.md, "A volume term")"""
    volume_onset: float = 1.0
    """J0: the volume ratio V / V_n below which the volume term acts (1: any compression)"""

    # --- A(t) -----------------------------------------------------------------
    def limit_time(self) -> float:
        """Hour at which the cubic first reaches the shrink limit (21.03 h for the paper's fit)."""
        grid = np.linspace(0.0, 200.0, 20001)
        below = np.nonzero(self.shrink_ratio_raw(grid) <= self.shrink_limit)[0]
        if len(below) == 0:
            return math.inf
        hi = float(grid[below[0]])
        lo = max(0.0, hi - float(grid[1]))
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if self.shrink_ratio_raw(mid) > self.shrink_limit:
                lo = mid
            else:
                hi = mid
        return hi

    def shrink_ratio_raw(self, t):
        return _cubic(np.asarray(t, dtype=np.float64), *self.shrink_coefficients)

    def shrink_ratio(self, t):
        """A(t): length ratio of a surface spring that has dried for t hours.

        The cubic, clamped at the shrink limit from the first hour it reaches it
        (so A never rises again, although the cubic has its minimum at 22.5 h).
        Negative t (not yet exposed) gives 1."""
        t = np.asarray(t, dtype=np.float64)
        tl = self.limit_time()
        a = np.where(t >= tl, self.shrink_limit, self.shrink_ratio_raw(np.clip(t, 0.0, tl)))
        a = np.where(t <= 0, 1.0, a)
        return np.maximum(a, self.shrink_limit)

    def dryness(self, a):
        """0 for a wet spring (A = 1), 1 at the shrink limit."""
        return np.clip((1.0 - np.asarray(a)) / (1.0 - self.shrink_limit), 0.0, 1.0)

    # --- K(A), C(A) -----------------------------------------------------------
    def stiffness(self, a, cell_size: float | None = None):
        """K(A) [dyn/cm] of a spring of a lattice with cubes of side ``cell_size``.

        Stiffness scaling (MODEL.md section 5, our choice): k grows linearly with
        h, ``k(h) = K(A) * h / h_ref``, which keeps the lattice's Young's modulus
        (E = 1.8 k / h for the 5-tet lattice) independent of resolution."""
        k = self.stiffness_base * (self.stiffness_slope * np.asarray(a, dtype=np.float64)
                                   + self.stiffness_offset)
        if cell_size is not None:
            k = k * (cell_size / self.stiffness_reference_cell)
        return k

    def critical_elongation(self, a):
        """C(A): the stretch l / L at which a spring breaks."""
        a = np.asarray(a, dtype=np.float64)
        return (self.elongation_scale * np.exp((a - self.shrink_limit) / self.elongation_width)
                + self.elongation_offset)

    def onset_shrink_ratio(self) -> float:
        """A at which a surface spring held at its original length (stretch 1/A)
        first reaches C(A): 0.9376 for the paper's numbers (MODEL.md section 3)."""
        lo, hi = self.shrink_limit, 1.0
        f = lambda a: 1.0 / a - float(self.critical_elongation(a))
        if f(lo) < 0:
            return math.nan
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if f(mid) > 0:
                lo = mid
            else:
                hi = mid
        return lo

    def time_of_ratio(self, a: float) -> float:
        """Drying hour at which A(t) first reaches ``a``."""
        lo, hi = 0.0, self.limit_time()
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if float(self.shrink_ratio(mid)) > a:
                lo = mid
            else:
                hi = mid
        return hi


PAPER_CLAY = Clay()


def threshold_spread(spring_count: int, spread: float, seed: int) -> np.ndarray:
    """Fixed per-spring perturbation xi of the critical elongation (MODEL.md section 5:
    the paper's spread is "given empirically"; ours is a choice).

    A spring breaks at ``1 + (C(A) - 1) * (1 + xi)``, xi uniform in
    [-spread, spread], drawn once from ``seed`` (same seed, same thresholds)."""
    if spread < 0 or spread >= 1:
        raise ValueError(f"threshold spread must be in [0, 1), got {spread}")
    rng = np.random.default_rng(seed)
    return spread * (2.0 * rng.random(spring_count) - 1.0)


def correlated_spread(midpoints: np.ndarray, spread: float, seed: int, length: float) -> np.ndarray:
    """The perturbation xi as a field with a physical correlation length: space is cut
    into cubes of side ``length`` [cm] (a grid fixed in space, shifted by a seeded offset)
    and every spring whose midpoint lies in one cube takes that cube's draw, uniform in
    [-spread, spread]. Each spring's xi has the same distribution as ``threshold_spread``'s;
    what changes is that the weak places are regions of a fixed size, not single springs,
    so their number per volume does not grow as the lattice is refined."""
    if spread < 0 or spread >= 1:
        raise ValueError(f"threshold spread must be in [0, 1), got {spread}")
    rng = np.random.default_rng(seed)
    shift = rng.random(3) * length
    cell = np.floor((np.asarray(midpoints) + shift) / length).astype(np.int64)
    cell -= cell.min(axis=0)
    dims = cell.max(axis=0) + 1
    draws = spread * (2.0 * rng.random(int(np.prod(dims))) - 1.0)
    return draws[np.ravel_multi_index(cell.T, dims)]
