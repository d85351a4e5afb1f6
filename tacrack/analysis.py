"""Crack features read off a run, so that scene tests assert them through numbers
(MODEL.md section 7: cracks across free faces, cracks rising from the bottom of the
side faces, cracks across the plate's long axis near the table edge)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tacrack.physics.surface_state import fragments


@dataclass(frozen=True)
class CubeCracks:
    top_face_breaks: int
    """broken springs lying in the top face"""
    side_face_breaks: int
    """broken springs lying in a side face"""
    side_breaks_above_foot: int
    """side-face breaks wholly above the lowest quarter of the height"""
    rise_fraction: float
    """height reached by the tallest side crack that starts at the foot (z <= h), over the height"""
    rising_cracks: int
    """side cracks that start at the foot and reach a quarter of the height"""


def _on_plane(x, axis, value, tol):
    return np.abs(x[:, axis] - value) < tol


def cube_cracks(x_rest: np.ndarray, spring_nodes: np.ndarray, broken: np.ndarray,
                cell_size: float) -> CubeCracks:
    """Classify broken springs of a box by the face they lie in (rest positions)."""
    tol = 1e-6 * cell_size
    lo, hi = x_rest.min(axis=0), x_rest.max(axis=0)
    height = hi[2] - lo[2]
    a, b = spring_nodes[broken, 0], spring_nodes[broken, 1]
    top = _on_plane(x_rest, 2, hi[2], tol)
    n_top = int((top[a] & top[b]).sum())
    side_masks = [_on_plane(x_rest, ax, v, tol) for ax in (0, 1) for v in (lo[ax], hi[ax])]
    side_total = 0
    above = 0
    best_rise = 0.0
    rising = 0
    for mask in side_masks:
        on = mask[a] & mask[b]
        side_total += int(on.sum())
        za, zb = x_rest[a[on], 2], x_rest[b[on], 2]
        above += int((np.minimum(za, zb) > lo[2] + 0.25 * height + tol).sum())
        if on.any():
            sn = np.stack([a[on], b[on]], axis=1)
            nodes = np.unique(sn)
            remap = -np.ones(len(x_rest), dtype=np.int64)
            remap[nodes] = np.arange(len(nodes))
            lab = fragments(len(nodes), remap[sn], np.ones(len(sn), dtype=bool))
            z = x_rest[nodes, 2]
            for comp in np.unique(lab):
                zc = z[lab == comp]
                if zc.min() <= lo[2] + cell_size + tol:
                    rise = (zc.max() - lo[2]) / height
                    best_rise = max(best_rise, rise)
                    if rise >= 0.25:
                        rising += 1
    return CubeCracks(n_top, side_total, above, float(best_rise), rising)


@dataclass(frozen=True)
class PlateCracks:
    breaks_near_edge: int
    """broken springs within ``band`` of the table edge (along x)"""
    breaks_elsewhere: int
    across_fraction: float
    """fraction of the plate's width (y) spanned by broken springs near the edge"""


def plate_cracks(x_rest: np.ndarray, spring_nodes: np.ndarray, broken: np.ndarray,
                 edge_x: float, band: float) -> PlateCracks:
    mid = 0.5 * (x_rest[spring_nodes[broken, 0]] + x_rest[spring_nodes[broken, 1]])
    near = np.abs(mid[:, 0] - edge_x) <= band
    width = x_rest[:, 1].max() - x_rest[:, 1].min()
    if near.any():
        ys = mid[near, 1]
        across = (ys.max() - ys.min()) / width
    else:
        across = 0.0
    return PlateCracks(int(near.sum()), int((~near).sum()), float(across))


def count_fragments(node_count: int, spring_nodes: np.ndarray, alive: np.ndarray) -> int:
    lab = fragments(node_count, spring_nodes, alive)
    used = np.unique(spring_nodes[alive].ravel())
    return int(len(np.unique(lab[used])))
