"""Surface bookkeeping under breaks, checked against its definition recomputed from
scratch (docs/model.md: intact tets, exposed faces, lonely tets crumble, loose
strands are released)."""
import numpy as np

from types import SimpleNamespace

from tacrack.physics.lattice import build_box
from tacrack.physics.surface_state import break_springs, initial_surface
from tacrack.physics.topology import fragment_count


def _state(lat):
    """The host arrays the surface bookkeeping works on (as tacrack.state.State holds them)."""
    tet_intact, face_intact, surface = initial_surface(lat, np.ones(lat.face_count, dtype=bool))
    host = dict(tet_intact=tet_intact, face_intact_tets=face_intact, spring_surface=surface,
                spring_alive=np.ones(lat.spring_count, dtype=bool),
                spring_released=np.zeros(lat.spring_count, dtype=bool))
    return SimpleNamespace(host=host, **host)


def _reference(lat, broken):
    alive = np.ones(lat.spring_count, dtype=bool)
    alive[broken] = False
    intact = alive[lat.tet_springs].all(axis=1)
    while True:  # crumble tets without an intact face neighbour, to the fixpoint
        count = np.bincount(lat.tet_faces[intact].ravel(), minlength=lat.face_count)
        lonely = intact & (count[lat.tet_faces] == 1).all(axis=1)
        if not lonely.any():
            break
        intact &= ~lonely
    held = np.zeros(lat.spring_count, dtype=bool)
    held[lat.tet_springs[intact].ravel()] = True
    released = alive & ~held
    count = np.bincount(lat.tet_faces[intact].ravel(), minlength=lat.face_count)
    exposed_edges = np.unique(lat.face_springs[count == 1].ravel())
    return intact, released, exposed_edges


def test_incremental_surface_matches_the_definition():
    lat = build_box((2, 2, 2), 0.5, density=1.27)
    rng = np.random.default_rng(0)
    st = _state(lat)
    assert set(np.nonzero(st.spring_surface)[0]) == set(np.unique(lat.face_springs[lat.boundary_faces()].ravel()))
    broken = []
    for _ in range(12):
        alive = np.nonzero(st.spring_alive)[0]
        pick = rng.choice(alive, size=min(15, len(alive)), replace=False)
        break_springs(lat, st, np.ones(lat.face_count, dtype=bool), pick)
        broken.extend(pick.tolist())
        # the fixpoint of the whole history equals the incremental state
        ref_intact, ref_released, ref_exposed = _reference(lat, np.array(broken))
        assert np.array_equal(st.tet_intact, ref_intact)
        assert set(np.nonzero(st.spring_released)[0]) == set(np.nonzero(ref_released)[0])
        # every edge of an exposed face that is still alive is surface (surface is for good)
        alive_exposed = ref_exposed[st.spring_alive[ref_exposed]]
        assert st.spring_surface[alive_exposed].all()
        assert not (st.spring_alive & st.spring_released).any()


def test_fragments_of_a_cut_bar():
    lat = build_box((2, 0.5, 0.5), 0.5, density=1.27)
    alive = np.ones(lat.spring_count, dtype=bool)
    assert fragment_count(lat.node_count, lat.spring_nodes, alive) == 1
    x = lat.node_position
    mid = (x[lat.spring_nodes[:, 0], 0] - 1.25) * (x[lat.spring_nodes[:, 1], 0] - 1.25) < 0
    alive[mid] = False  # cut every spring crossing the plane x = 1.25
    assert fragment_count(lat.node_count, lat.spring_nodes, alive) == 2


def _reference_with_crumbs(lat, broken, fixed):
    """The fixpoint of both debris rules from scratch: lone tets, and crumbs (pieces of face-
    joined intact tets of at most CRUMB_TETS tets not held: held is a small piece with a fixed
    node, or one that shares three nodes off one line with the larger pieces and the small
    pieces held already). Both rules only ever take tets away, and taking tets away keeps a
    crumb a crumb, so the fixpoint does not depend on the order they are applied in."""
    from tacrack.physics.surface_state import CRUMB_TETS
    from tacrack.physics.topology import tet_pieces
    alive = np.ones(lat.spring_count, dtype=bool)
    alive[broken] = False
    intact = alive[lat.tet_springs].all(axis=1)
    while True:
        count = np.bincount(lat.tet_faces[intact].ravel(), minlength=lat.face_count)
        lonely = intact & (count[lat.tet_faces] == 1).all(axis=1)
        lab = tet_pieces(lat, intact)
        size = np.bincount(lab[intact], minlength=lat.tet_count)
        small = [p for p in np.unique(lab[intact]) if size[p] <= CRUMB_TETS]
        held = {p: bool(fixed[lat.tet_nodes[lab == p]].any()) for p in small}
        grew = True
        while grew:
            grew = False
            for p in small:
                if held[p]:
                    continue
                ground = intact & (lab != p) & np.array([size[q] > CRUMB_TETS or held.get(q, False)
                                                         for q in np.maximum(lab, 0)])
                pts = np.intersect1d(lat.tet_nodes[lab == p].ravel(), lat.tet_nodes[ground].ravel())
                if len(pts) > 2:
                    q = lat.node_position[pts]
                    if np.linalg.svd(q - q.mean(axis=0), compute_uv=False)[1] > 1e-9:
                        held[p] = grew = True
        crumb = np.isin(lab, [p for p in small if not held[p]]) & intact
        if not (lonely | crumb).any():
            return intact
        intact &= ~(lonely | crumb)


def test_crumbs_hanging_by_an_edge_crumble_as_lone_tets_do():
    """With the fixed nodes given, break_springs's incremental state is the fixpoint of the lone
    tet and crumb rules recomputed from scratch after every round; the crumb rule fires in
    this history (else the test would only repeat the one above)."""
    lat = build_box((2, 2, 2), 0.5, density=1.27)
    fixed = lat.node_position[:, 2] < 1e-9  # the glued base
    rng = np.random.default_rng(3)
    st = _state(lat)
    broken, fired = [], 0
    for _ in range(14):
        alive = np.nonzero(st.spring_alive)[0]
        pick = rng.choice(alive, size=min(12, len(alive)), replace=False)
        break_springs(lat, st, np.ones(lat.face_count, dtype=bool), pick, fixed=fixed)
        broken.extend(pick.tolist())
        ref = _reference_with_crumbs(lat, np.array(broken), fixed)
        assert np.array_equal(st.tet_intact, ref)
        lone_only, _, _ = _reference(lat, np.array(broken))
        fired += int((lone_only & ~ref).sum())
        held = np.zeros(lat.spring_count, dtype=bool)
        held[lat.tet_springs[st.tet_intact].ravel()] = True
        assert not (st.spring_alive & ~held).any()  # a crumb's own springs are released
    assert fired > 0


def test_two_tets_on_an_edge_crumble_unless_held():
    """The measured case: two face-joined tets left meeting the body along one edge (or at a
    vertex of it: the cut may crumble the edge's other tets). Cut
    free by breaking every other spring at its nodes, they crumble; with one of their free
    nodes fixed they stay (a held piece is the supports' to judge)."""
    from tacrack.physics.surface_state import hanging_crumbs
    from tacrack.physics.topology import topology
    lat = build_box((1.5, 1.5, 1.5), 0.5, density=1.27)
    topo = topology(lat)
    # two face-joined tets inside the box, and an edge of their shared face
    p = lat.node_position
    inner = ((p > 1e-9) & (p < 1.5 - 1e-9)).all(axis=1)
    pair = next(q for q in topo.face_pairs if inner[lat.tet_nodes[q]].sum() >= 3)
    nodes = np.unique(lat.tet_nodes[pair].ravel())
    common = np.intersect1d(lat.tet_nodes[pair[0]], lat.tet_nodes[pair[1]])  # the shared face
    hinge = common[:2]
    free = np.setdiff1d(nodes, hinge)
    # every spring at a free node that is not one of the pair's breaks
    own = np.unique(lat.tet_springs[pair].ravel())
    at_free = np.isin(lat.spring_nodes, free).any(axis=1)
    cut = np.nonzero(at_free & ~np.isin(np.arange(lat.spring_count), own))[0]
    for fixed_node, expect in ((None, True), (free[0], False)):
        st = _state(lat)
        fixed = np.zeros(lat.node_count, dtype=bool)
        if fixed_node is not None:
            fixed[fixed_node] = True
        break_springs(lat, st, np.ones(lat.face_count, dtype=bool), cut, fixed=fixed)
        others = st.tet_intact.copy()
        others[pair] = False
        assert others.any()  # the body is still there
        assert bool((~st.tet_intact[pair]).all()) == expect, (fixed_node, st.tet_intact[pair])
        if not expect:  # the pair stayed: it meets the body's intact tets at the hinge alone
            meet = np.intersect1d(lat.tet_nodes[pair].ravel(), lat.tet_nodes[others].ravel())
            assert len(meet) and np.isin(meet, hinge).all(), (meet, hinge)
        if expect:  # what is left has no crumb near it
            assert len(hanging_crumbs(lat, topo, st.tet_intact, np.arange(lat.tet_count), fixed)) == 0
