"""Scene features, asserted through metrics (MODEL.md section 7: what the paper's
simulation and the real clay showed). The default presets are the smallest at which
the features appear (docs/resolution.md); they run for minutes, so they are marked
slow, and CI runs them."""
import numpy as np
import pytest

from tacrack.analysis import cube_cracks, plate_cracks, surface_cracks
from tacrack.scenes import get_scene
from tacrack.simulation import Simulation



def _demo_scene(name, **changes):
    """A scene file of demos/, with ``changes``."""
    from pathlib import Path
    from tacrack import api
    return api.change(api.load_scene(Path(__file__).parent.parent / "demos" / name), **changes)


def _run_keeping_alive(cfg):
    sim = Simulation(cfg)
    broken = {}
    sim.run(on_frame=lambda f: broken.__setitem__(f.time_h, sim.state.spring_broken.copy()))
    return sim, broken


def test_tiny_cube_cracks_only_at_the_foot_of_its_sides():
    # at 8 cubes a side the dried skin is too thick to crack on free faces (MODEL.md
    # section 9: 37 breaks at n = 8, all at the foot); this pins that behaviour
    cfg = get_scene("cube", "tiny")
    sim, broken = _run_keeping_alive(cfg)
    lat = sim.lattice
    c = cube_cracks(sim.model.x_rest, lat.spring_nodes, broken[25.0], lat.cell_size)
    assert 10 <= sum(broken[25.0]) <= 200
    assert c.top_face_breaks == 0


def _cube_at_25h(cfg):
    """Broken springs at 13 / 17 / 25 h, and the 25 h frame's ``cube_cracks`` and
    ``surface_cracks``."""
    sim, broken = _run_keeping_alive(cfg)
    lat, x = sim.lattice, sim.model.x_rest
    counts = {t: int(broken[t].sum()) for t in (13.0, 17.0, 25.0)}
    return (counts, cube_cracks(x, lat.spring_nodes, broken[25.0], lat.cell_size),
            surface_cracks(x, lat.spring_nodes, broken[25.0], lat.cell_size))


def _assert_the_papers_cube_counts(counts, c):
    # cracks grow with time (the paper's photos at 13, 17, 25 h)
    assert 0 < counts[13.0] < counts[17.0] < counts[25.0]
    # cracks on the free faces: on the top face and on the sides above the foot
    assert c.top_face_breaks >= 20
    assert c.side_breaks_above_foot >= 20
    # side cracks that start at the foot and rise at least a quarter of the height
    assert c.rising_cracks >= 2 and c.rise_fraction >= 0.5


@pytest.mark.slow
def test_default_cube_cracks_free_faces_and_rises_from_the_bottom():
    counts, c, s = _cube_at_25h(get_scene("cube", "default"))
    _assert_the_papers_cube_counts(counts, c)
    # ... and cracks that run across the top face, not only cut in from its edges: breaks in
    # its middle, a quarter of the side or more from every edge (measured 89; the diffusion
    # cube below, whose face cracks start at the edges and come in with the drying front, 2:
    # docs/fracture.md)
    assert c.top_middle_breaks >= 20
    # the paper's "cracks run across faces, over the edges from one face to the next", read
    # on 0.25 cm pixels (analysis.surface_cracks; docs/fracture.md, "Cracks over the edges"):
    # one crack or more over each top edge on average (measured 9), one across the top face
    # from edge to edge through its middle (1: the face's cracks are one network) and across
    # half the sides or more (4)
    assert s.top_edge_crossings >= 4 and s.top_spans >= 1 and s.side_spans >= 2


@pytest.mark.slow
def test_diffusion_cube_with_the_papers_curve_meets_the_cube_criteria():
    # demos/cube_diffusion.json: the moisture model with the paper's shrinkage curve and a
    # diffusivity the plate's A(t) admits (D = 4e-6 cm^2/s, plate RMS 0.0020 <= 0.003;
    # docs/fracture.md, "The paper's shrinkage curve"). The surface cube's count criteria
    # above; with the linear curve no admissible D met them (its lowest, 1.05e-5: 4 top-face
    # breaks by 60 h). Not its breaks in the top face's middle: these face cracks start at
    # the edges and have not crossed the face by 25 h (2 breaks there, against the surface
    # cube's 89)
    cfg = _demo_scene("cube_diffusion.json", hours=25.0)
    assert cfg.drying.model == "diffusion" and cfg.moisture.shrinkage_curve == "paper"
    _assert_the_papers_cube_counts(*_cube_at_25h(cfg)[:2])


@pytest.mark.slow
def test_default_plate_sags_cracks_at_the_table_edge_and_breaks():
    _assert_the_papers_plate(get_scene("plate", "default"))


@pytest.mark.slow
def test_diffusion_plate_breaks_in_two_at_the_table_edge():
    # demos/plate_diffusion.json: the moisture model with the cube's law (the paper's curve,
    # D = 4e-6 cm^2/s) at h = 0.125, and the criterion that also breaks a spring carrying more
    # than the press test's breaking force (drying.break_stretch = 'either'). With the paper's
    # geometric criterion alone the same plate hangs on by 13 % of its section from 20 h on,
    # its bottom springs stiffened while compressed by the sag (docs/fracture.md, "A spring
    # that stiffened while compressed")
    cfg = _demo_scene("plate_diffusion.json", hours=25.0)
    assert cfg.drying.model == "diffusion" and cfg.drying.break_stretch == "either"
    _assert_the_papers_plate(cfg)


@pytest.mark.slow
def test_diffusion_plate_with_a_volume_term_breaks_in_two_at_the_table_edge():
    # demos/plate_volume.json: the same moisture law at h = 0.125 with the paper's geometric
    # criterion and the volume term (clay.volume_stiffness = 1), which keeps the crushed
    # bottom at the table edge from folding: the wet sag converges under refinement there
    # (docs/fracture.md, "A volume term")
    cfg = _demo_scene("plate_volume.json", hours=25.0)
    assert cfg.drying.break_stretch == "natural" and cfg.clay.volume_stiffness == 1.0
    _assert_the_papers_plate(cfg)


def _assert_the_papers_plate(cfg):
    sim = Simulation(cfg)
    broken = {}
    sim.run(on_frame=lambda f: broken.__setitem__(f.time_h, sim.state.spring_broken.copy()))
    frames = sim.result.frames
    lat = sim.lattice
    edge = cfg.support.table_x_max
    first_break = sim.result.first_break_h
    # it first sags under gravity (before any crack): at least two cell sizes
    sag0 = frames[0].tip_sag_cm
    assert sag0 > 2 * cfg.cell_size
    assert first_break > 1.0
    # then cracks across its long axis near the table edge: within half a plate
    # thickness of the edge (a quarter of the plate's length) the breaks span the
    # width and are at least twice as dense as over the plate on average
    t_crack = min(t for t, b in broken.items() if b.sum() >= 20)
    band = cfg.size[2] / 2
    pc = plate_cracks(sim.model.x_rest, lat.spring_nodes, broken[t_crack], edge, band=band)
    assert pc.across_fraction >= 0.9
    band_fraction = 2 * band / cfg.size[0]
    assert pc.breaks_near_edge / (pc.breaks_near_edge + pc.breaks_elsewhere) > 2 * band_fraction
    # and breaks there into two pieces late in the run
    t_two = [f.time_h for f in frames if f.fragments >= 2]
    assert t_two, "the plate never broke in two"
    assert t_two[0] > first_break + 10.0
    assert sim.piece_count() >= 2
    # the piece that broke off fell past the table's edge and rests on the floor. Its lowest
    # point is within the contacts' rest penetration: each touching point's normal spring is
    # M w_c^2 (physics.falling), so a point carrying the whole weight M g sinks g / w_c^2
    # (tests/test_film.py); a piece leaning on the table's side face as well can load the
    # floor by more, through the friction there (Coulomb, mu = 0.5, the fall's default):
    # vertically sum N_floor <= M g + mu sum N_side, horizontally sum N_side <= mu sum N_floor,
    # so sum N_floor <= M g / (1 - mu^2), and no point sinks deeper than g / (w_c^2 (1 - mu^2))
    import inspect
    from tacrack.physics.falling import CONTACT_OMEGA_RAD_S, fall
    big = max(sim.result.falls, key=lambda f: len(f.nodes))
    assert big.time_h <= t_two[0]  # it fell when the plate broke in two
    lying = sim.state.pull("x")[big.nodes]
    assert big.result.at_rest
    mu = inspect.signature(fall).parameters["friction"].default  # what Simulation falls with
    assert mu == 0.5
    depth = sim.model.gravity / CONTACT_OMEGA_RAD_S ** 2 / (1.0 - mu * mu)
    assert abs(lying[:, 2].min() + cfg.support.table_height) <= depth
    assert lying[:, 0].mean() > edge


# --- the cup and the dish (issue 10): scenes on the geometry part -----------------------------

def _where_cup_breaks(sim, springs):
    """Broken springs of a cup by where their middles lie: in the rim's top cell layer, in the
    bottom cell layer (the foot), at the inner floor's edge (within a cell of the floor's top,
    inside the wall), elsewhere (up the wall)."""
    cfg, x, h = sim.config, sim.model.x_rest, sim.config.cell_size
    m = 0.5 * (x[sim.lattice.spring_nodes[springs, 0]] + x[sim.lattice.spring_nodes[springs, 1]])
    centre = 0.5 * (x[:, :2].min(axis=0) + x[:, :2].max(axis=0))
    r = np.hypot(*(m[:, :2] - centre).T)
    radius, wall = cfg.size[0] / 2, cfg.geometry.wall
    rim = m[:, 2] > cfg.size[2] - h
    foot = m[:, 2] < h
    floor_edge = (np.abs(m[:, 2] - wall) < h) & (r < radius - wall + h)
    return {"rim": int(rim.sum()), "foot": int(foot.sum()), "floor_edge": int(floor_edge.sum()),
            "wall": int((~rim & ~foot & ~floor_edge).sum()), "all": len(springs)}


def test_tiny_cup_cracks_across_its_rim_and_round_its_floor_not_up_its_wall():
    """The cup (5 cm across, 4 cm tall, 1 cm walls, glued, the paper's surface drying): what
    potters see in a cup left to dry, its rim cracking and its floor cracking at the edge where
    the wall meets it (the base or 'S' cracks of Hamer and Hamer, The Potter's Dictionary of
    Materials and Techniques), while the wall between stays whole. Measured here (tiny, 25 h):
    141 breaks from 13.5 h, 52 in the rim, 69 at the floor's edge, 16 at the foot, 4 elsewhere;
    the default preset: 431 from 12.5 h, 176 / 206 / 25 / 24 (README)."""
    sim = Simulation(get_scene("cup", "tiny"))
    res = sim.run()
    assert 10.0 < res.first_break_h < 20.0  # the skin needs time to dry past its strength
    where = _where_cup_breaks(sim, np.array(sorted(res.broken_set()), dtype=np.int64))
    assert where["rim"] >= 20 and where["floor_edge"] >= 20, where
    assert where["wall"] <= 0.1 * where["all"], where


def _components(mask, diagonal=False):
    """Connected groups of True cells of a 2-D array (4-connected, or 8 with ``diagonal``)."""
    steps = [(-1, 0), (1, 0), (0, -1), (0, 1)] + ([(-1, -1), (-1, 1), (1, -1), (1, 1)] if diagonal else [])
    seen, out = np.zeros_like(mask), []
    for start in zip(*np.nonzero(mask)):
        if seen[start]:
            continue
        seen[start], todo, comp = True, [start], []
        while todo:
            i, j = todo.pop()
            comp.append((i, j))
            for di, dj in steps:
                a, b = i + di, j + dj
                if 0 <= a < mask.shape[0] and 0 <= b < mask.shape[1] and mask[a, b] and not seen[a, b]:
                    seen[a, b] = True
                    todo.append((a, b))
        out.append(np.array(comp))
    return out


def top_face_cracks(x, lattice, broken, h):
    """The top face (z = max) as a map of cells: those the body's top covers, and those a broken
    spring lying in the face cuts (a face diagonal cuts its cell, an edge the cells on both
    sides). Returns (covered, cracked) boolean (nx, ny) arrays."""
    lo, top_z = x.min(axis=0), x[:, 2].max()
    on_top = np.abs(x[:, 2] - top_z) < 1e-6 * h
    n = np.round((x.max(axis=0) - lo) / h).astype(int)
    covered = np.zeros((n[0], n[1]), dtype=bool)
    faces = lattice.face_nodes[on_top[lattice.face_nodes].all(axis=1)]
    ij = np.floor((x[faces].mean(axis=1)[:, :2] - lo[:2]) / h).astype(int)
    covered[ij[:, 0], ij[:, 1]] = True
    cracked = np.zeros_like(covered)
    springs = lattice.spring_nodes[broken]
    for a, b in springs[on_top[springs].all(axis=1)]:
        cells = []
        for ax in (0, 1):
            u = np.round((np.array([x[a, ax], x[b, ax]]) - lo[ax]) / h).astype(int)
            cells.append([u.min()] if u.max() > u.min() else [u.min() - 1, u.min()])
        for i in cells[0]:
            for j in cells[1]:
                if 0 <= i < n[0] and 0 <= j < n[1]:
                    cracked[i, j] = True
    return covered, cracked & covered


def test_tiny_dish_breaks_into_polygons():
    """Mud in a round dish (8 cm, 0.5 cm thick, glued to the floor, free rim; diffusion drying,
    gauge threshold): a drying layer held by its floor cracks into a connected network that
    cuts its top into polygons whose size is set by its thickness (Groisman and Kaplan 1994,
    Europhys. Lett. 25, 415: cell size proportional to the layer's thickness). Measured here
    (tiny, h = 0.25 cm, 25 h, weak places of 0.4 cm): first break 12 h, 18 polygons of at
    least 4 cells, the crack network spanning the whole dish, polygons about 1.3 cm (2.6
    thicknesses) across; the default preset (h = 0.125): 21 polygons of 1.3 cm, the network
    across 95 % (README)."""
    cfg = get_scene("dish", "tiny")
    sim = Simulation(cfg)
    res = sim.run()
    assert res.first_break_h >= 10.0
    broken = sim.state.spring_broken
    covered, cracked = top_face_cracks(sim.model.x_rest, sim.lattice, broken, cfg.cell_size)
    # one crack network runs across the dish (8-connected cracked cells, along x or y)
    span = max(max(np.ptp(c[:, 0]) + 1, np.ptp(c[:, 1]) + 1) for c in _components(cracked, diagonal=True))
    assert span >= 0.9 * covered.shape[0], span
    # and cuts the top into polygons (4-connected uncracked cells, at least 4 each)
    pieces = [len(c) for c in _components(covered & ~cracked) if len(c) >= 4]
    assert len(pieces) >= 8, pieces
    side = np.sqrt(np.mean(pieces)) * cfg.cell_size  # the typical polygon's side [cm]
    thickness = cfg.size[2]
    assert thickness <= side <= 10 * thickness, side


def _broken_springs(cfg):
    """The springs a whole run of ``cfg`` has broken (bool per spring)."""
    sim = Simulation(cfg)
    sim.run()
    return sim.state.spring_broken.copy()


def _jaccard_distance(a, b):
    """1 - |a & b| / |a | b| of two broken sets: 0 the same springs, 1 none shared."""
    return 1.0 - (a & b).sum() / (a | b).sum()


def test_layer_default_matches_the_converged_reference_on_the_tiny_layer():
    # the layer's default (sequential, 0.1 h, tolerance 1e-4, block-Jacobi:
    # scenes.SEQUENTIAL_JACOBI_SOLVER) was chosen at the layer's cell size against the converged
    # reference (sequential, 0.1 h, tolerance 1e-6: docs/benchmarks.md section 8; with multigrid
    # instead of Jacobi the reference breaks exactly the same springs). On the tiny layer (659
    # breaks at 25 h) it must break nearly the same springs: Jaccard distance under 0.01, a
    # handful of springs the looser tolerance may flip (measured: 0.0015, one spring); the
    # local policy at 0.25 h it replaced breaks as many springs (655) but mostly other ones
    # (distance 0.61), so this can fail
    from tacrack.scenes import with_changes
    cfg = get_scene("layer", "tiny")
    assert cfg.solver.fracture == "sequential" and cfg.solver.drying_step_h == 0.1
    ours = _broken_springs(cfg)
    ref = _broken_springs(with_changes(cfg, **{"solver.tolerance": 1e-6}))
    assert ref.sum() > 500
    assert _jaccard_distance(ours, ref) < 0.01


def test_cube_default_matches_the_converged_reference_on_the_tiny_cube():
    # the cube's default (sequential, 0.1 h, tolerance 1e-4, multigrid: scenes.SEQUENTIAL_SOLVER)
    # was chosen at 24^3 against the chart's converged reference (sequential, 0.1 h,
    # tolerance 1e-6, block-Jacobi: docs/benchmarks.md section 8). On the tiny cube (38
    # breaks) it must break the same springs up to one (Jaccard distance < 1/38); the local
    # policy at 0.25 h it replaced differs by two (0.053), so this can fail
    from tacrack.scenes import with_changes
    cfg = get_scene("cube", "tiny")
    assert cfg.solver.fracture == "sequential" and cfg.solver.drying_step_h == 0.1
    ours = _broken_springs(cfg)
    ref = _broken_springs(with_changes(cfg, **{"solver.tolerance": 1e-6,
                                               "solver.preconditioner": "jacobi"}))
    assert ref.sum() > 20 and _jaccard_distance(ours, ref) < 1.0 / ref.sum()
