"""A dried skin of a physical thickness for the surface model (``drying.skin_depth``).

In the paper's model only the springs of exposed faces dry, so the dried skin is one cell
thick at any resolution (MODEL.md section 10). With a skin depth S > 0 every spring within S
of an exposed face dries on the surface's clock, weighted by how much of it lies in the skin:

- a node's depth is its shortest distance to a node of an exposed, drying face along alive
  springs (rest lengths); beyond ``depth_limit`` it is inf (``node_depths``);
- a spring stands for the clay between the depths d -/+ h / 2 (d the deeper of its nodes'
  depths, at least h for a spring that is not on an exposed face, the span cut at the
  surface); its weight f is the share of that span within [0, S] (``skin_weights``), and it
  dries as A = 1 - f (1 - A(t - t_exposed)).

So the springs of an exposed face weigh 1 wherever S >= h / 2, and at S = h / 2 no other
spring weighs anything: the paper's model on its own lattice (h = 0.4 cm, S = 0.2 cm) exactly.
As h falls the dried region tends to the layer [0, S] under every exposed face, crack walls
included, whatever the lattice. Plain numpy.
"""
from __future__ import annotations

import numpy as np

from tacrack.physics.topology import csr_rows


def depth_limit(skin_depth: float, h: float) -> float:
    """The depth past which a node cannot matter to a weight: a spring of weight > 0 has its
    deeper node above S + h / 2 (``skin_weights``); the margin to S + 2 h keeps the nodes
    next to those exact as well."""
    return skin_depth + 2.0 * h


def node_depths(spring_nodes: np.ndarray, rest: np.ndarray, alive: np.ndarray,
                sources: np.ndarray, limit: float, depth: np.ndarray | None = None,
                region: np.ndarray | None = None,
                springs: np.ndarray | None = None) -> np.ndarray:
    """(N,) shortest distance along alive springs from each node to a ``sources`` node
    ((N,) bool), inf where it exceeds ``limit``. With ``depth`` and ``region`` ((N,) bool)
    only the region's nodes are recomputed, the others keep ``depth`` as the boundary
    values (the region must hold every node whose distance may have changed); ``springs``
    (indices) then names the springs that touch the region (default: found here)."""
    n = len(sources)
    if depth is None or region is None:
        d = np.full(n, np.inf)
        region = np.ones(n, dtype=bool)
        springs = None
    else:
        d = depth.copy()
        d[region] = np.inf
    d[sources & region] = 0.0
    if springs is None:
        springs = np.nonzero(region[spring_nodes[:, 0]] | region[spring_nodes[:, 1]])[0]
    springs = springs[alive[springs]]
    a, b, w = spring_nodes[springs, 0], spring_nodes[springs, 1], rest[springs]
    into_b, into_a = region[b], region[a]
    # Bellman-Ford over the springs that touch the region: distances within the limit
    # are reached in at most limit / (shortest spring) + 1 rounds
    for _ in range(int(np.ceil(limit / max(float(w.min()) if len(w) else 1.0, 1e-12))) + 2):
        before = d[region].copy()
        np.minimum.at(d, b[into_b], d[a[into_b]] + w[into_b])
        np.minimum.at(d, a[into_a], d[b[into_a]] + w[into_a])
        if np.array_equal(before, d[region]):
            break
    d[d > limit] = np.inf
    return d


def skin_weights(depth: np.ndarray, spring_nodes: np.ndarray, surface: np.ndarray, h: float,
                 skin_depth: float) -> np.ndarray:
    """(S,) share of each spring's depth span [max(0, d - h / 2), d + h / 2] within the skin
    [0, skin_depth]: d the deeper of its nodes' depths, at least h where it is not a
    ``surface`` spring (one through the body between two faces' nodes, at an edge, lies a
    cell deep like the springs of the first layer in)."""
    d = np.maximum(depth[spring_nodes[:, 0]], depth[spring_nodes[:, 1]])
    d = np.where(surface, d, np.maximum(d, h))
    with np.errstate(invalid="ignore"):
        lo = np.maximum(d - 0.5 * h, 0.0)
        hi = d + 0.5 * h
        f = np.clip(np.minimum(hi, skin_depth) - lo, 0.0, None) / (hi - lo)
    f[~np.isfinite(d)] = 0.0
    return np.clip(f, 0.0, 1.0)


def hop_region(offsets: np.ndarray, neighbours: np.ndarray, seeds: np.ndarray,
               hops: int) -> np.ndarray:
    """(N,) bool: nodes within ``hops`` lattice edges of a ``seeds`` node (index array)."""
    inside = np.zeros(len(offsets) - 1, dtype=bool)
    ring = np.unique(seeds)
    inside[ring] = True
    for _ in range(hops):
        if len(ring) == 0:
            break
        nxt = np.unique(csr_rows(offsets, neighbours, ring))
        ring = nxt[~inside[nxt]]
        inside[ring] = True
    return inside
