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


BOX = (4.0, 4.0, 2.0)


def _cuts(lat, face, plane, keep):
    """Springs lying in the box face ``face`` (axis, value) whose ends lie on either side of
    the plane (axis, position) and both satisfy ``keep(x)``: a crack drawn on that face."""
    x, sn = lat.node_position, lat.spring_nodes
    on = np.abs(x[:, face[0]] - face[1]) < 1e-9
    side = x[:, plane[0]] > plane[1]
    ok = keep(x)
    return on[sn[:, 0]] & on[sn[:, 1]] & (side[sn[:, 0]] != side[sn[:, 1]]) \
        & ok[sn[:, 0]] & ok[sn[:, 1]]


@pytest.mark.parametrize("h", [0.25, 0.125, 0.0625])
def test_surface_cracks_count_cracks_over_the_edges_at_every_h(h):
    """Reference: the definition, on one pattern drawn on a 4 x 4 x 2 cm box and cut into
    three lattices; the pattern does not change with h, so the counts must not. Drawn: a crack
    across the top face along x = 1.3 cm that runs over both top edges y = 0 and y = 4 and
    1 cm down those sides (two top-edge crossings; a crack across the top, touching two
    opposite edges); a horizontal crack at z = 1.4 cm round the vertical edge (x = 0, y = 0),
    1 cm into each face (one vertical-edge crossing); a crack rising from the foot to the top
    edge on the x = 4 side at y = 2.7 that stops there (a side span, no crossing); a band
    0.3 cm wide along the top edge x = 4 on both faces (shallower than the 0.5 cm reach: no
    crossing, although it touches the rising crack)."""
    from tacrack.analysis import surface_cracks
    lat = build_box(BOX, h, density=1.0)
    x, sn = lat.node_position, lat.spring_nodes
    every = lambda x: np.ones(len(x), dtype=bool)
    broken = _cuts(lat, (2, 2.0), (0, 1.3), every)
    for y in (0.0, 4.0):
        broken |= _cuts(lat, (1, y), (0, 1.3), lambda x: x[:, 2] >= 1.0 - 1e-9)
    near = lambda x: (x[:, 0] <= 1.0 + 1e-9) & (x[:, 1] <= 1.0 + 1e-9)
    broken |= _cuts(lat, (0, 0.0), (2, 1.4), near) | _cuts(lat, (1, 0.0), (2, 1.4), near)
    broken |= _cuts(lat, (0, 4.0), (1, 2.7), every)
    on_top = np.abs(x[:, 2] - 2.0) < 1e-9
    on_xp = np.abs(x[:, 0] - 4.0) < 1e-9
    band_top = on_top & (x[:, 0] >= 3.7 - 1e-9)
    band_side = on_xp & (x[:, 2] >= 1.7 - 1e-9)
    for band in (band_top, band_side):
        broken |= band[sn[:, 0]] & band[sn[:, 1]]
    s = surface_cracks(x, sn, broken, h)
    # edges: top with the x-, x+, y-, y+ sides, then vertical (x-,y-), (x-,y+), (x+,y-), (x+,y+)
    assert s.per_edge == (0, 0, 1, 1, 1, 0, 0, 0)
    assert (s.top_edge_crossings, s.vertical_edge_crossings) == (2, 1)
    assert s.top_edge_spacing_cm == pytest.approx(16.0 / 2)
    assert (s.top_spans, s.side_spans) == (1, 1)
    # each crossing is one 0.25 cm pixel of edge (the crack plane lies inside one), of the
    # four top edges' 64
    assert s.top_edge_crossed == pytest.approx(2 / 64)
    # without the drawing nothing; the band alone crosses nothing either
    none = surface_cracks(x, sn, np.zeros(len(sn), dtype=bool), h)
    assert none.per_edge == (0,) * 8 and none.top_spans == none.side_spans == 0
    assert none.top_edge_spacing_cm == np.inf
    bands = np.zeros(len(sn), dtype=bool)
    for band in (band_top, band_side):
        bands |= band[sn[:, 0]] & band[sn[:, 1]]
    assert surface_cracks(x, sn, bands, h).per_edge == (0,) * 8


def test_surface_cracks_refuse_pixels_finer_than_the_cell():
    from tacrack.analysis import surface_cracks
    lat = build_box(BOX, 0.5, density=1.0)
    with pytest.raises(ValueError, match="at least the cell size"):
        surface_cracks(lat.node_position, lat.spring_nodes,
                       np.zeros(lat.spring_count, dtype=bool), 0.5)


def test_surface_net_runs_a_crack_over_the_top_edges_without_a_break():
    """Reference: the net's layout (the sides folded out from the top's edges). The crack
    across the top along x = 1.3 cm that runs 1 cm down the y = 0 and y = 4 sides is, in the
    net, one unbroken column of cracked pixels (pixel column 1.25-1.5 cm along x): the 4 cm of
    the top and the upper 1 cm (4 pixels) of each side, 24 pixels, and nothing else in it."""
    from tacrack.analysis import surface_net
    h = 0.125
    lat = build_box(BOX, h, density=1.0)
    x, sn = lat.node_position, lat.spring_nodes
    broken = _cuts(lat, (2, 2.0), (0, 1.3), lambda x: np.ones(len(x), dtype=bool))
    for y in (0.0, 4.0):
        broken |= _cuts(lat, (1, y), (0, 1.3), lambda x: x[:, 2] >= 1.0 - 1e-9)
    net = surface_net(x, sn, broken, h)
    nz, n = 8, 16
    assert net.shape == (n + 2 * nz, n + 2 * nz)
    column = net[nz + 5]
    assert np.array_equal(np.nonzero(column == 1)[0], np.arange(nz - 4, nz + n + 4))
    assert np.nansum(net) == 24
    # the x sides fold out the same way: a crack in the upper 1 cm of each, along y = 2.7 cm
    # (pixel row 2.5-2.75 cm), lies in the 4 pixels next to the top's edge; its spring on
    # the edge itself lies in the top face too and marks the top's edge pixel there: 2 x 5 more
    for xv in (0.0, 4.0):
        broken |= _cuts(lat, (0, xv), (1, 2.7), lambda x: x[:, 2] >= 1.0 - 1e-9)
    net = surface_net(x, sn, broken, h)
    assert np.nansum(net) == 34
    assert net[nz, nz + 10] == 1 and net[nz + n - 1, nz + 10] == 1
    assert (net[nz - 4:nz, nz + 10] == 1).all() and (net[nz + n:nz + n + 4, nz + 10] == 1).all()
    # outside the net: the four corner squares
    assert np.isnan(net[:nz, :nz]).all() and np.isnan(net[-nz:, -nz:]).all()
    assert not np.isnan(net[nz:nz + n, :]).any()


@pytest.mark.parametrize("h", [0.25, 0.125])
def test_top_gap_spread_is_zero_for_even_cracks_and_exact_for_uneven_ones(h):
    """Reference: the definition, computed by hand. Cracks across the top face along x =
    0.6, 1.6, 2.6, 3.6 cm (each inside one 0.25 cm pixel column: columns 2, 6, 10, 14): along
    each of the 16 pixel rows the gaps are 1, 1, 1 cm, so the mean gap is 1 cm and its
    coefficient of variation 0; the columns cross no crack (each pixel column is one run
    along its length: no gap). Moved to x = 0.6, 1.1, 2.6, 3.6 cm (columns 2, 4, 10, 14): gaps
    0.5, 1.5, 1.0 cm on every row, mean 1, standard deviation sqrt(1/6), so CV 0.408."""
    from tacrack.analysis import surface_cracks
    lat = build_box(BOX, h, density=1.0)
    x, sn = lat.node_position, lat.spring_nodes
    every = lambda x: np.ones(len(x), dtype=bool)
    even = np.zeros(len(sn), dtype=bool)
    for pos in (0.6, 1.6, 2.6, 3.6):
        even |= _cuts(lat, (2, 2.0), (0, pos), every)
    s = surface_cracks(x, sn, even, h)
    assert s.top_gap_mean_cm == pytest.approx(1.0) and s.top_gap_cv == pytest.approx(0.0, abs=1e-12)
    uneven = np.zeros(len(sn), dtype=bool)
    for pos in (0.6, 1.1, 2.6, 3.6):
        uneven |= _cuts(lat, (2, 2.0), (0, pos), every)
    s = surface_cracks(x, sn, uneven, h)
    assert s.top_gap_mean_cm == pytest.approx(1.0)
    assert s.top_gap_cv == pytest.approx(np.std([0.5, 1.5, 1.0]) / 1.0, rel=1e-12)
    # one crack: no gap between cracks
    assert np.isnan(surface_cracks(x, sn, _cuts(lat, (2, 2.0), (0, 1.3), every), h).top_gap_cv)


def test_ligament_is_the_weakest_sections_intact_springs():
    """Reference: the max-flow min-cut theorem, checked by counting. A 4 x 2 x 1 cm plate at
    h = 0.25, from its end x = 0 to its end x = 4: whole, the ligament is the fewest springs
    crossing any plane between two node planes (each such plane's springs cut it in two,
    and no cut is smaller on this lattice: checked as the flow's equality with that count).
    With the upper half of the section at x = 1.875 broken, what is left of that section;
    with all of it, 0. A cut that wanders from x = 1.875 to 2.125 at y = 1 and breaks the
    whole height: 0 as well, though no single plane is cut through."""
    from tacrack.analysis import ligament
    lat = build_box((4.0, 2.0, 1.0), 0.25, density=1.0)
    x, sn = lat.node_position, lat.spring_nodes
    a, b = np.abs(x[:, 0]) < 1e-9, np.abs(x[:, 0] - 4.0) < 1e-9

    def crossing(p):
        return (x[sn[:, 0], 0] - p) * (x[sn[:, 1], 0] - p) < 0

    intact = np.ones(len(sn), dtype=bool)
    fewest = min(int(crossing(p).sum()) for p in np.arange(0.125, 4.0, 0.25))
    assert ligament(sn, intact, a, b) == fewest
    upper = (x[sn[:, 0], 2] >= 0.5) & (x[sn[:, 1], 2] >= 0.5)
    cut = crossing(1.875) & upper
    assert ligament(sn, intact & ~cut, a, b) == int((crossing(1.875) & ~cut).sum())
    assert ligament(sn, intact & ~crossing(1.875), a, b) == 0
    left = (x[sn[:, 0], 1] <= 1.0) & (x[sn[:, 1], 1] <= 1.0)
    right = (x[sn[:, 0], 1] >= 1.0) & (x[sn[:, 1], 1] >= 1.0)
    wander = (crossing(1.875) & left) | (crossing(2.125) & right)
    # the wandering cut leaves the springs along y = 1 between x = 1.875 and 2.125 joining
    # the two halves: break those too (the crack's step from one plane to the other)
    step = (np.abs(x[sn[:, 0], 1] - 1.0) < 0.3) & (np.abs(x[sn[:, 1], 1] - 1.0) < 0.3) \
        & (np.minimum(x[sn[:, 0], 0], x[sn[:, 1], 0]) >= 1.75) \
        & (np.maximum(x[sn[:, 0], 0], x[sn[:, 1], 0]) <= 2.25)
    assert ligament(sn, intact & ~(wander | step), a, b) == 0
    assert ligament(sn, intact & ~wander, a, b) > 0
