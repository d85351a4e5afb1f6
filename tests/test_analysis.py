"""Face statistics against resolution (``tacrack.analysis``).

Reference: one fixed crack pattern, two straight cracks across the top face of a 4 x 4 x 1 cm
box, cut into lattices of h = 0.25, 0.125 and 0.0625 cm. The pattern does not change with h,
so a statistic of the pattern must not either. The cracked area fraction at 0.25 cm pixels
is exact: a line x = 1.3 cm marks the one pixel column it runs through (16 pixels of 256), a
line y = 2.7 cm one row, 31 pixels in all (they share one), so 31 / 256 at every h, to
rounding. The spring fraction of the same pattern halves with h (a line cuts ~L / h of
~A / h^2 face springs): the reason the cracked fraction is read at a fixed resolution in
docs/fracture.md. Pure numpy, no Taichi.
"""
import numpy as np
import pytest

from tacrack.analysis import cracked_area_fraction, face_stats
from tacrack.physics.lattice import build_box

SIZE = (4.0, 4.0, 1.0)


def _cut_by_lines(lat, lines):
    """Springs in the top face whose ends lie on either side of any line (axis, position)."""
    x, sn = lat.node_position, lat.spring_nodes
    top = np.abs(x[:, 2] - SIZE[2]) < 1e-9
    broken = np.zeros(len(sn), dtype=bool)
    for axis, pos in lines:
        side = x[:, axis] > pos
        broken |= top[sn[:, 0]] & top[sn[:, 1]] & (side[sn[:, 0]] != side[sn[:, 1]])
    return broken


@pytest.mark.parametrize("h", [0.25, 0.125, 0.0625])
def test_cracked_area_fraction_of_a_fixed_pattern_does_not_change_with_h(h):
    lat = build_box(SIZE, h, density=1.0)
    broken = _cut_by_lines(lat, [(0, 1.3), (1, 2.7)])
    frac = cracked_area_fraction(lat.node_position, lat.spring_nodes, broken, h, 2, SIZE[2],
                                 pixel_cm=0.25)
    assert frac == pytest.approx(31 / 256, abs=1e-12)
    # the spring fraction of the same cracks: ~ h (two lines of 4 cm cut ~8 / h springs of
    # ~3 x 16 / h^2 face springs): it changes by 2x per halving, the statistic that cannot
    # converge
    springs = face_stats(lat.node_position, lat.spring_nodes, broken, h, 2, SIZE[2])
    assert springs.cracked_fraction == pytest.approx(h / 0.25 * _spring_fraction_at_025(),
                                                     rel=0.1)


def _spring_fraction_at_025():
    lat = build_box(SIZE, 0.25, density=1.0)
    broken = _cut_by_lines(lat, [(0, 1.3), (1, 2.7)])
    return face_stats(lat.node_position, lat.spring_nodes, broken, 0.25, 2,
                      SIZE[2]).cracked_fraction


def test_cracked_area_fraction_counts_a_band_of_parallel_cuts_once():
    """Three parallel cuts 0.0625 cm apart inside one 0.25 cm pixel column read as one
    strip (16 of 256 pixels), as at a coarser lattice; 0.3 cm apart, two columns."""
    h = 0.0625
    lat = build_box(SIZE, h, density=1.0)
    args = (lat.node_position, lat.spring_nodes)
    band = _cut_by_lines(lat, [(0, 1.28), (0, 1.34), (0, 1.40)])
    assert cracked_area_fraction(*args, band, h, 2, SIZE[2]) == pytest.approx(16 / 256)
    two = _cut_by_lines(lat, [(0, 1.28), (0, 1.58)])
    assert cracked_area_fraction(*args, two, h, 2, SIZE[2]) == pytest.approx(32 / 256)
    none = np.zeros(lat.spring_count, dtype=bool)
    assert cracked_area_fraction(*args, none, h, 2, SIZE[2]) == 0.0


def test_cracked_area_fraction_weights_a_short_last_pixel_by_its_area():
    """A 1.1 cm face at 0.25 cm pixels: four whole columns and one of 0.1 cm; a crack in the
    short column marks 0.1 x 1.1 of 1.1 x 1.1 cm^2."""
    h = 0.05
    size = (1.1, 1.1, 0.5)
    lat = build_box(size, h, density=1.0)
    x, sn = lat.node_position, lat.spring_nodes
    top = np.abs(x[:, 2] - size[2]) < 1e-9
    side = x[:, 0] > 1.05
    broken = top[sn[:, 0]] & top[sn[:, 1]] & (side[sn[:, 0]] != side[sn[:, 1]])
    frac = cracked_area_fraction(x, sn, broken, h, 2, size[2])
    assert frac == pytest.approx(0.1 / 1.1, rel=1e-9)


def test_top_middle_breaks_tell_cracks_across_the_face_from_cracks_along_its_edges():
    """Reference: the definition (top-face breaks farther than a quarter of the side from
    every edge), by construction. A crack across the 4 cm face along x = 1.3 cm crosses the
    central square [1, 3]^2 over its 2 cm height: 2 / h = 16 cells at h = 0.125, each cut by
    at least one top-face spring; the same crack cut to its parts within 0.5 cm of an edge
    has none there."""
    from tacrack.analysis import cube_cracks
    h = 0.125
    lat = build_box(SIZE, h, density=1.0)
    x, sn = lat.node_position, lat.spring_nodes
    across = _cut_by_lines(lat, [(0, 1.3)])
    c = cube_cracks(x, sn, across, h)
    assert c.top_face_breaks == int(across.sum()) > 0
    mid = 0.5 * (x[sn[:, 0]] + x[sn[:, 1]])
    central = across & np.all((mid[:, :2] > 1.0) & (mid[:, :2] < 3.0), axis=1)
    assert c.top_middle_breaks == int(central.sum()) >= 16
    inset = np.minimum(np.minimum(mid[:, 0], 4.0 - mid[:, 0]), np.minimum(mid[:, 1], 4.0 - mid[:, 1]))
    edge_only = across & (inset <= 0.5)
    c = cube_cracks(x, sn, edge_only, h)
    assert 0 < c.top_face_breaks < int(across.sum()) and c.top_middle_breaks == 0
    assert cube_cracks(x, sn, np.zeros(len(sn), dtype=bool), h).top_middle_breaks == 0
