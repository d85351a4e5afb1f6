"""Supports and freezing rules: functions that return node masks (plain numpy).

Held components are bit masks per node (1 = x, 2 = y, 4 = z; 7 = fully held, e.g.
glued to the table). A frozen node is held in all three components where it is:
the rule for pieces the quasi-static solve cannot carry (no support, or hanging by
a hinge). The drying loop combines held and frozen into the solver's mask
(``State.sync``).
"""
from __future__ import annotations

import numpy as np

from tacrack.physics.topology import fragments, tet_pieces

HELD_X, HELD_Y, HELD_Z, HELD_ALL = 1, 2, 4, 7


def on_table_nodes(x_rest: np.ndarray, table_x_max: float) -> np.ndarray:
    """Nodes lying on the table top (z = 0, x <= table edge)."""
    return (x_rest[:, 2] <= 1e-9) & (x_rest[:, 0] <= table_x_max + 1e-9)


def initial_held(x_rest: np.ndarray, on_table: np.ndarray, config) -> np.ndarray:
    """Held-component masks at the start: the glued base, and with ``drying.hold_sides``
    the side faces held against sideways motion (the infinite-layer test)."""
    held = np.zeros(len(x_rest), dtype=np.int32)
    if config.drying.hold_sides:
        lo, hi = x_rest.min(axis=0), x_rest.max(axis=0)
        for axis, bit in ((0, HELD_X), (1, HELD_Y)):
            side = (np.abs(x_rest[:, axis] - lo[axis]) < 1e-9) | (np.abs(x_rest[:, axis] - hi[axis]) < 1e-9)
            held[side] |= bit
    if config.support.kind == "glued":
        held[on_table] = HELD_ALL
    return held


def face_on_table(lattice, x_rest: np.ndarray, table_x_max: float) -> np.ndarray:
    """Boundary faces whose three nodes lie on the table top."""
    on = (np.abs(x_rest[:, 2]) < 1e-9) & (x_rest[:, 0] <= table_x_max + 1e-9)
    return on[lattice.face_nodes].all(axis=1) & (lattice.face_tet_count == 1)


def side_faces(lattice, x_rest: np.ndarray) -> np.ndarray:
    """Boundary faces lying in one of the four vertical side planes of the body's box."""
    lo, hi = x_rest.min(axis=0), x_rest.max(axis=0)
    out = np.zeros(lattice.face_count, dtype=bool)
    for ax in (0, 1):
        for v in (lo[ax], hi[ax]):
            on = np.abs(x_rest[:, ax] - v) < 1e-9
            out |= on[lattice.face_nodes].all(axis=1)
    return out & (lattice.face_tet_count == 1)


def face_dries(lattice, x_rest: np.ndarray, config, table_x_max: float) -> np.ndarray:
    """Faces that dry once exposed: not those on the table (unless the base dries), not
    the held sides of an infinite layer (cuts through the layer)."""
    dries = np.ones(lattice.face_count, dtype=bool)
    if not config.support.base_dries:
        dries &= ~face_on_table(lattice, x_rest, table_x_max)
    if config.drying.hold_sides:
        dries &= ~side_faces(lattice, x_rest)
    return dries


def supporting_nodes(held: np.ndarray, anchor_k: np.ndarray) -> np.ndarray:
    """Nodes that can carry a piece's weight: held vertically (glued, or z held) or
    anchored to the table. A node held only sideways (an infinite layer's side) does not
    carry weight: a piece hanging on such nodes alone would slide down them."""
    return ((held & HELD_Z) != 0) | (anchor_k > 0)


def holding_nodes(held: np.ndarray, anchor_k: np.ndarray) -> np.ndarray:
    """Nodes that hold a piece still: fully held (glued) or anchored to the table. A piece
    with none of them that meets the rest only at an edge or a vertex turns about it
    (``hinged_nodes``; the crumbs of ``surface_state.hanging_crumbs``)."""
    return (held == HELD_ALL) | (anchor_k > 0)


def unsupported_nodes(lattice, spring_alive, held, anchor_k, frozen, *, labels=False):
    """Not-yet-frozen nodes of pieces (joined by alive springs) with no supporting node: a
    quasi-static solve of a free piece under gravity has no equilibrium. ``labels``: also
    return the pieces' labels (``topology.fragments`` of ``spring_alive``)."""
    lab = fragments(lattice.node_count, lattice.spring_nodes, spring_alive)
    supported = np.unique(lab[supporting_nodes(held, anchor_k)])
    loose = ~np.isin(lab, supported) & ~frozen
    return (loose, lab) if labels else loose


def hinged_nodes(lattice, tet_intact, held, anchor_k, frozen) -> np.ndarray:
    """Not-yet-frozen nodes of pieces that hang by a hinge: face-connected bodies of intact
    tets with no fully held or anchored node, which meet the rest only at edges or
    vertices. Springs have no bending stiffness, so such a piece is a mechanism."""
    lab = tet_pieces(lattice, tet_intact)
    intact = lab >= 0
    tet_held = holding_nodes(held, anchor_k)[lattice.tet_nodes].any(axis=1) & intact
    loose = intact & ~np.isin(lab, np.unique(lab[tet_held]))
    out = np.zeros(lattice.node_count, dtype=bool)
    out[lattice.tet_nodes[loose].ravel()] = True
    return out & ~frozen


def base_area(lattice, x_rest: np.ndarray, table_x_max: float) -> np.ndarray:
    """(N,) each node's share of the area [cm^2] the body rests on: a third of every
    face on the table it belongs to."""
    faces = np.nonzero(face_on_table(lattice, x_rest, table_x_max))[0]
    tri = x_rest[lattice.face_nodes[faces]]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    out = np.zeros(len(x_rest))
    np.add.at(out, lattice.face_nodes[faces].ravel(), np.repeat(area / 3.0, 3))
    return out


def slip_anchors(x: np.ndarray, anchor: np.ndarray, anchor_k: np.ndarray,
                 capacity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The friction anchors after the bond slipped where it is overloaded (a return
    mapping): an anchor whose elastic pull ``anchor_k |x - anchor|`` (horizontal) exceeds
    ``capacity`` moves towards its node until that pull equals the capacity, which is what
    the capped anchor pulled already. Returns (new anchors, the nodes that slipped)."""
    d = x[:, :2] - anchor[:, :2]
    pull = anchor_k * np.linalg.norm(d, axis=1)
    slipped = (anchor_k > 0) & (pull > capacity)
    out = anchor.copy()
    if slipped.any():
        keep = capacity[slipped] / pull[slipped]  # the share of the offset the bond still holds
        out[slipped, :2] = x[slipped, :2] - d[slipped] * keep[:, None]
    return out, slipped
