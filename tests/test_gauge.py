"""The gauge of ``drying.threshold_scaling = 'gauge'`` fitted to its length exactly
(``drying.gauge_fit = 'exact'``, tacrack.physics.fracture.gauge_chains).

References: the definition (a straight chain centred on the spring whose rest length is the
gauge length, its end springs counted in part), closed-form readings of two displacement
fields through the solver's own geometry kernel (a uniform stretch reads the stretch at any
fit; an opening delta across one spring reads delta over the chain's rest length), and the
paper's cell, where the gauge is the spring itself with either fit."""
import numpy as np
import pytest

from _helpers import own_stretch_criterion
from tacrack.config import ConfigError
from tacrack.physics.fracture import gauge_chains
from tacrack.physics.lattice import build_box
from tacrack.scenes import get_scene, with_changes
from tacrack.simulation import Simulation

TINY = get_scene("cube", "tiny")
GAUGE = 0.4


def _inner(lat, margin):
    x, sn = lat.node_position, lat.spring_nodes
    lo, hi = x.min(0) + margin, x.max(0) - margin
    return (x[sn].min(axis=1) > lo).all(axis=1) & (x[sn].max(axis=1) < hi).all(axis=1)


@pytest.mark.parametrize("h", [4 / 24, 4 / 36, 4 / 48, 0.1])
def test_exact_gauges_have_the_gauge_length_at_any_h(h):
    """Away from the surface every chain is straight, centred on its spring and exactly
    the gauge length long (round-off: sums of a few h); with whole springs it is the odd
    multiple of the spring's length nearest the gauge, which moves with h."""
    lat = build_box((2.0, 2.0, 2.0), h, density=1.0)
    x, sn, L0 = lat.node_position, lat.spring_nodes, lat.spring_rest_length
    inner = _inner(lat, GAUGE)
    g = gauge_chains(lat, GAUGE, "exact")
    pa = x[g.a] + g.wa[:, None] * (x[g.a2] - x[g.a])
    pb = x[g.b] + g.wb[:, None] * (x[g.b2] - x[g.b])
    assert np.abs(g.rest[inner] - GAUGE).max() < 1e-12
    assert np.allclose(np.linalg.norm(pb - pa, axis=1), g.rest)
    mid = 0.5 * (x[sn[:, 0]] + x[sn[:, 1]])
    assert np.abs(0.5 * (pa + pb) - mid)[inner].max() < 1e-12  # centred on the spring
    cos = np.einsum("ij,ij->i", pb - pa, x[sn[:, 1]] - x[sn[:, 0]]) / (g.rest * L0)
    assert np.allclose(cos, 1.0)
    # the members are the whole springs and the part ones: ceil(gauge / L0) or one more
    count = np.diff(g.offsets)[inner]
    m = GAUGE / L0[inner]
    k = np.floor((m - 1) / 2 + 1e-9)
    part = (m - 1) / 2 - k > 1e-9
    assert np.array_equal(count, (2 * k + 1 + 2 * part).astype(int))
    near = gauge_chains(lat, GAUGE, "nearest")
    kn = np.maximum(0, np.floor((m - 1) / 2 + 0.5 + 1e-9))
    assert np.allclose(near.rest[inner], (2 * kn + 1) * L0[inner])
    assert (near.wa == 0).all() and (near.wb == 0).all()
    assert np.array_equal(near.a2, near.a) and np.array_equal(near.b2, near.b)


def test_at_the_paper_cell_both_fits_are_the_spring_itself():
    """h = 0.4 cm = the gauge: edges are their own gauge, diagonals (longer) too."""
    lat = build_box((3.2, 3.2, 3.2), 0.4, density=1.0)
    e, n = gauge_chains(lat, GAUGE, "exact"), gauge_chains(lat, GAUGE, "nearest")
    for f in ("a", "b", "rest", "offsets", "members", "a2", "b2", "wa", "wb"):
        assert np.array_equal(getattr(e, f), getattr(n, f)), f
    assert np.allclose(e.rest, lat.spring_rest_length)


def _sim(h, fit, n_cells=14):
    cfg = with_changes(TINY, size=(n_cells * h,) * 3, cell_size=h, hours=0.0,
                       **{"drying.threshold_scaling": "gauge", "drying.gauge_fit": fit,
                          "drying.threshold_spread": 0.0, "gravity": False})
    return Simulation(cfg)


def _read(sim, x):
    """The solver's stretch-over-threshold at positions x, times the threshold: the gauge's
    stretch (A = 1 before drying)."""
    sim.state.set("x", x)
    sim.mech.geometry()
    return sim.mech.ratio() * sim.state.dev["spring_threshold"].to_numpy()


@pytest.mark.parametrize("fit", ["nearest", "exact"])
def test_the_kernel_reads_a_uniform_stretch_and_an_opening(fit):
    """x = (1 + eps) X reads 1 + eps at every breakable spring, whatever its gauge. Nodes
    above a plane lifted by delta: a vertical edge crossing the plane, deep inside, reads
    1 + delta / (its chain's rest length), which 'exact' makes 1 + delta / gauge."""
    h = 0.1
    sim = _sim(h, fit)
    X = sim.model.x_rest
    sn = sim.lattice.spring_nodes
    eps = 0.01
    got = _read(sim, (1.0 + eps) * X)
    br = sim.mech.ratio() > 0  # springs that can break report their ratio
    assert br.sum() > 0.5 * len(sn)
    assert np.abs(got[br] - (1.0 + eps)).max() < 1e-12
    z0 = X[:, 2].min() + 5.5 * h  # a plane between node layers 5 and 6
    delta = 0.003
    x = X.copy()
    x[X[:, 2] > z0, 2] += delta
    got = _read(sim, x)
    a, b = X[sn[:, 0]], X[sn[:, 1]]
    vertical = (np.abs(a[:, :2] - b[:, :2]).max(axis=1) < 1e-9)
    crossing = vertical & (np.minimum(a[:, 2], b[:, 2]) < z0) & (np.maximum(a[:, 2], b[:, 2]) > z0)
    lo, hi = X.min(0) + GAUGE, X.max(0) - GAUGE
    inside = crossing & (a[:, :2] > lo[:2]).all(axis=1) & (a[:, :2] < hi[:2]).all(axis=1)
    assert inside.sum() >= 4
    rest = sim.state.spring_gauge_rest[inside]
    assert np.abs(got[inside] - (1.0 + delta / rest)).max() < 1e-12
    want_rest = GAUGE if fit == "exact" else 5 * h  # h = 0.1: 5 springs, 0.5 cm, nearest
    assert np.allclose(rest, want_rest)


def test_a_break_cuts_the_exact_gauges_through_it_to_the_spring_itself():
    """A break in a spring that a chain counts only in part cuts that chain too: it falls
    back to the spring's own stretch (ends the spring's nodes, no part springs, rest its
    length); a chain far from the break keeps its gauge."""
    sim = _sim(0.1, "exact")
    st, sn, L0 = sim.state, sim.lattice.spring_nodes, sim.lattice.spring_rest_length
    s = int(np.nonzero(st.spring_gauge_wb > 0)[0][0])
    ends = sorted((int(st.spring_gauge_b[s]), int(st.spring_gauge_b2[s])))
    p = int(np.nonzero((sn[:, 0] == ends[0]) & (sn[:, 1] == ends[1]))[0][0])
    far = int(np.argmax(np.linalg.norm(sim.model.x_rest[sn[:, 0]] - sim.model.x_rest[sn[p, 0]],
                                       axis=1) * (st.spring_gauge_wa > 0)))
    kept = {f: getattr(st, f)[far] for f in ("spring_gauge_a", "spring_gauge_rest", "spring_gauge_wa")}
    sim._gauge.cut(np.array([p]))
    assert st.spring_gauge_a[s] == sn[s, 0] and st.spring_gauge_b[s] == sn[s, 1]
    assert st.spring_gauge_wa[s] == 0.0 and st.spring_gauge_wb[s] == 0.0
    assert st.spring_gauge_rest[s] == L0[s]
    assert {f: getattr(st, f)[far] for f in kept} == kept and kept["spring_gauge_wa"] > 0


def test_gauge_fit_belongs_to_the_gauge_threshold():
    with pytest.raises(ConfigError, match="gauge_fit"):
        with_changes(TINY, **{"drying.gauge_fit": "exact"}).validate()
    with pytest.raises(ConfigError, match="gauge_fit"):
        with_changes(TINY, **{"drying.threshold_scaling": "gauge",
                              "drying.gauge_fit": "longest"}).validate()


@pytest.mark.parametrize("fit", ["nearest", "exact"])
def test_a_frame_stores_the_gauge_stretch_the_solver_breaks_by(fit, tmp_path):
    """A gauge run's frames (compact and exported) carry the solver's own criterion, the
    stretch over each spring's gauge: the last full frame compacted equals ``mech.ratio()``
    at the run's end to float16 rounding (relative 2^-11); each spring's own stretch, the
    negative control, is farther off than that."""
    from tacrack import recorder
    from tacrack.export import _spring_ratio, load_snapshot
    # h = 0.125: whole gauges of three springs, exact ones of 3.2
    cfg = with_changes(TINY, size=(1.5, 1.5, 1.5), cell_size=0.125, hours=13.0,
                       **{"drying.threshold_scaling": "gauge", "drying.gauge_fit": fit})
    sim = Simulation(cfg, out_dir=tmp_path / "run")
    sim.run()
    want = sim.mech.ratio()
    last = sorted((tmp_path / "run" / "snapshots").glob("*.npz"))[-1]
    full = recorder.read_frame(last)
    assert not recorder.is_compact(full) and float(full["time_h"]) == 13.0
    back = recorder.expand_snapshot(recorder.compact_snapshot(full))
    tol = 2.0 ** -11 * np.abs(want) + 1e-12
    assert np.all(np.abs(back["spring_ratio"] - want) <= tol)
    exported = _spring_ratio({k: full[k] for k in full if k != "spring_ratio"}, sim.lattice,
                             np.asarray(full["node_position"], np.float64), full["spring_alive"])
    assert np.abs(exported - want).max() < 1e-12
    # and through the export's reader, which keeps only the keys it knows: the gauge chains
    # must be among them (a full snapshot holds no spring_ratio of its own)
    assert "spring_ratio" not in full
    read = load_snapshot(last, sim.lattice).spring_ratio
    assert np.abs(read - want).max() < 1e-12
    own = own_stretch_criterion(full)
    assert np.any(np.abs(own - want) > tol)



def _tip_concentration(h, scaling, eps=1e-3):
    """A 4 x 4 x 0.5 cm plate (no gravity, no spread) stretched by eps along x with its two
    x faces held at (1 + eps) X; a through crack of 1 cm cut across the plane x = 2 + h/2
    (between node planes), y in (1.5, 2.5); relaxed. Returns the largest strain the
    criterion reads among the x springs within 1 cm of the crack's plane, over eps."""
    from tacrack.solvers.static import relax
    cfg = with_changes(TINY, size=(4.0, 4.0, 0.5), cell_size=h, hours=0.0,
                       **{"drying.threshold_scaling": scaling,
                          "drying.gauge_fit": "exact" if scaling == "gauge" else "nearest",
                          "drying.threshold_spread": 0.0, "gravity": False})
    sim = Simulation(cfg)
    X, sn = sim.model.x_rest, sim.lattice.spring_nodes
    held = np.where((X[:, 0] < 1e-9) | (X[:, 0] > 4.0 - 1e-9), 7, 0).astype(np.int32)
    sim.state.set("node_held", held)
    sim.state.set("x", (1.0 + eps) * X)
    a, b = X[sn[:, 0]], X[sn[:, 1]]
    xc, ymid = 2.0 + 0.5 * h, 0.5 * (a[:, 1] + b[:, 1])
    cut = np.nonzero((np.minimum(a[:, 0], b[:, 0]) < xc) & (np.maximum(a[:, 0], b[:, 0]) > xc)
                     & (ymid > 1.5) & (ymid < 2.5))[0]
    assert len(cut) > 0
    sim.break_springs(cut)
    sim.state.sync()
    relax(sim.mech, tolerance=1e-8)
    sim.mech.geometry()
    strain = sim.mech.ratio() * sim.state.dev["spring_threshold"].to_numpy() - 1.0
    along_x = (np.abs(b[:, 0] - a[:, 0]) > 1e-9) & (np.abs(b[:, 1:] - a[:, 1:]).max(axis=1) < 1e-9)
    near = along_x & sim.state.spring_alive & (np.abs(0.5 * (a[:, 0] + b[:, 0]) - xc) < 1.0)
    return float(strain[near].max()) / eps


def test_the_gauge_bounds_the_crack_tip_concentration_under_refinement():
    """Reference: linear elastic fracture mechanics. Ahead of a crack tip the strain grows
    as r^(-1/2), so a spring's own stretch, read at r ~ h, grows by sqrt(2) = 1.41 per
    halving of h (a little less while the spring's length and the crack's discretisation
    still matter: at least 1.25 asserted; 1.34 / 1.36 measured); a gauge of fixed length
    reads the field averaged over 0.4 cm, which stays finite as h -> 0 (the integral of
    r^(-1/2) converges), so its reading must grow less and less (at most 1.15 at the last
    halving, measured 1.10, and by less than the spring's own stretch does by 0.15 or more).
    Why it matters: a criterion that reads a sharper peak on a finer lattice makes the finer
    lattice a more brittle clay (docs/fracture.md, 'The crack tip under refinement')."""
    own = [_tip_concentration(h, "fixed") for h in (0.25, 0.125, 0.0625)]
    gauge = [_tip_concentration(h, "gauge") for h in (0.25, 0.125, 0.0625)]
    assert own[1] / own[0] >= 1.25 and own[2] / own[1] >= 1.25
    assert gauge[2] / gauge[1] <= 1.15
    assert gauge[2] / gauge[1] <= own[2] / own[1] - 0.15
    assert all(g > 1.5 for g in gauge)  # a concentration it reads (1.89 / 2.35 / 2.58)


def test_a_band_is_the_parallel_springs_of_the_cross_section_at_the_same_depth():
    """``fracture.band_companions`` on a 2 cm cube at h = 0.25 (its drying faces: all but
    the table's), radius 0.25 = h: a top-face x spring in the face's middle has itself and the
    two x springs beside it in the face (y +- h; the one below it, z - h, is deeper); an x
    spring deep inside has the four beside it only where they are as deep (none of the
    cross-section's neighbours of a spring on the cube's axis plane is)."""
    from tacrack.physics.fracture import band_companions
    from tacrack.model import build_model
    cfg = with_changes(TINY, size=(2.0, 2.0, 2.0), cell_size=0.25,
                       **{"drying.threshold_scaling": "gauge", "drying.gauge_band": 0.25})
    lat = build_box(cfg.size, cfg.cell_size, density=cfg.clay.density)
    model = build_model(lat, cfg)
    X, sn = model.x_rest, lat.spring_nodes
    off, mem = band_companions(X, sn, model.node_depth, 0.25, 0.25)
    a, b = X[sn[:, 0]], X[sn[:, 1]]
    mid = 0.5 * (a + b)
    along_x = (np.abs(b[:, 0] - a[:, 0]) > 1e-9) & (np.abs(b[:, 1:] - a[:, 1:]).max(axis=1) < 1e-9)

    def at(x, y, z):
        return int(np.nonzero(along_x & (np.abs(mid - [x, y, z]).max(axis=1) < 1e-9))[0][0])

    s = at(0.875, 1.0, 2.0)
    got = sorted(mem[off[s]:off[s + 1]].tolist())
    assert got == sorted([s, at(0.875, 0.75, 2.0), at(0.875, 1.25, 2.0)])
    # every band holds its own spring, and only springs parallel to it in its cross-section
    rows = np.repeat(np.arange(len(sn)), np.diff(off))
    assert np.all(np.diff(off) >= 1) and np.all(np.isin(np.arange(len(sn)), mem[rows == np.arange(len(sn))[rows]]))
    d = (b - a) / np.linalg.norm(b - a, axis=1)[:, None]
    assert np.all(np.abs(np.abs((d[rows] * d[mem]).sum(axis=1)) - 1.0) < 1e-9)
    assert np.all(np.abs(((mid[mem] - mid[rows]) * d[rows]).sum(axis=1)) < 1e-9)
    assert np.all(np.linalg.norm(mid[mem] - mid[rows], axis=1) <= 0.25 + 1e-9)


def test_a_band_reads_a_uniform_stretch_as_it_is_and_drops_its_broken_springs():
    """References: a mean of equal values is that value, so x = (1 + eps) X reads 1 + eps
    with a band of 0.3 cm as without one; and with the x stretch growing along y, x =
    (X (1 + eps (1 + Y)), Y, Z), an x spring's own gauge reads 1 + eps (1 + y) exactly (its
    chain's ends share its y), so its band must read the mean of that over its band's members
    (numpy), and after a member breaks, the mean over the others."""
    from tacrack.physics.fracture import band_companions
    cfg = with_changes(TINY, size=(14 * 0.1,) * 3, cell_size=0.1, hours=0.0,
                       **{"drying.threshold_scaling": "gauge", "drying.gauge_fit": "exact",
                          "drying.gauge_band": 0.3, "drying.threshold_spread": 0.0,
                          "gravity": False})
    sim = Simulation(cfg)
    X, sn = sim.model.x_rest, sim.lattice.spring_nodes
    eps = 1e-3
    got = _read(sim, (1.0 + eps) * X)
    br = sim.mech.ratio() > 0
    assert br.sum() > 0.5 * len(got)
    assert np.abs(got[br] - (1.0 + eps)).max() < 1e-12
    off, mem = band_companions(X, sn, sim.model.node_depth, 0.1, 0.3)
    a, b = X[sn[:, 0]], X[sn[:, 1]]
    along_x = (np.abs(b[:, 0] - a[:, 0]) > 1e-9) & (np.abs(b[:, 1:] - a[:, 1:]).max(axis=1) < 1e-9)
    own = 1.0 + eps * (1.0 + 0.5 * (a[:, 1] + b[:, 1]))
    x = X.copy()
    x[:, 0] = X[:, 0] * (1.0 + eps * (1.0 + X[:, 1]))

    def want(alive):
        out = np.zeros(len(sn))
        for t in np.nonzero(along_x & br & alive)[0]:
            m = mem[off[t]:off[t + 1]]
            m = m[br[m] & alive[m]]
            out[t] = own[m].mean()
        return out

    alive = np.ones(len(sn), bool)
    got = _read(sim, x)
    check = along_x & br
    assert np.abs(got[check] - want(alive)[check]).max() < 1e-12
    sizes = np.diff(off) * check
    s = int(np.argmax(sizes))
    members = mem[off[s]:off[s + 1]]
    assert (br[members] & (members != s)).sum() >= 4
    sim.break_springs(np.array([s]))
    sim.mech.clear_springs(np.array([s]))
    after = sim.mech.ratio() * sim.state.dev["spring_threshold"].to_numpy()
    alive[s] = False
    expect = want(alive)
    assert after[s] == 0.0
    assert np.abs(after[check & alive] - expect[check & alive]).max() < 1e-12
    moved = members[(members != s) & br[members]]
    assert np.any(np.abs(after[moved] - got[moved]) > 1e-9)  # s left its members' bands


def test_a_band_bounds_the_crack_tip_concentration_faster():
    """The tip test above with ``drying.gauge_band = 0.2`` (half the gauge): the reading
    across the tip is averaged over 0.4 cm as along it, so it moves by little under
    refinement (measured 1.892 / 1.996 / 1.956: at most 6 % a halving asserted, against the
    line gauge's 24 % and 10 %)."""
    orig = globals()["with_changes"]

    def banded(base, **kw):
        return orig(base, **{**kw, "drying.gauge_band": 0.2})
    globals()["with_changes"] = banded
    try:
        got = [_tip_concentration(h, "gauge") for h in (0.25, 0.125, 0.0625)]
    finally:
        globals()["with_changes"] = orig
    assert abs(got[1] / got[0] - 1.0) <= 0.06 and abs(got[2] / got[1] - 1.0) <= 0.06
    assert all(g > 1.5 for g in got)


def test_a_band_runs_frames_store_the_solvers_criterion(tmp_path):
    """A band's mean is not recomputed from a frame's arrays: the snapshot stores the solver's
    ``spring_ratio``, which the compact frame keeps (float16) and the export reads."""
    from tacrack import recorder
    from tacrack.export import load_snapshot
    cfg = with_changes(TINY, size=(1.5, 1.5, 1.5), cell_size=0.125, hours=13.0,
                       **{"drying.threshold_scaling": "gauge", "drying.gauge_fit": "exact",
                          "drying.gauge_band": 0.2})
    sim = Simulation(cfg, out_dir=tmp_path / "run")
    sim.run()
    want = sim.mech.ratio()
    last = sorted((tmp_path / "run" / "snapshots").glob("*.npz"))[-1]
    full = recorder.read_frame(last)
    assert np.array_equal(full["spring_ratio"], want)
    back = recorder.expand_snapshot(recorder.compact_snapshot(full))
    assert np.all(np.abs(back["spring_ratio"] - want) <= 2.0 ** -11 * np.abs(want) + 1e-12)
    assert np.abs(load_snapshot(last, sim.lattice).spring_ratio - want).max() == 0.0
    # the gauge alone, the negative control: another number than the band's
    alone = {k: full[k] for k in full if k != "spring_ratio"}
    assert np.abs(recorder.compact_snapshot(alone)["spring_ratio"] - want).max() > 1e-3


def test_gauge_band_belongs_to_the_gauge_threshold():
    with pytest.raises(ConfigError, match="gauge_band"):
        with_changes(TINY, **{"drying.gauge_band": 0.2}).validate()


def test_a_jittered_lattice_keeps_the_grids_bands_and_runs(tmp_path):
    """``geometry.jitter``: the bands are found on the grid the jittered nodes came from, so
    they are the regular lattice's, row for row (reference: the same topology and depths);
    and a tiny cube on a jittered lattice with the band dries, cracks and gives the same
    cracks from the same seed."""
    from tacrack.model import build_model
    from tacrack.physics.geometry import build_body
    base = with_changes(TINY, size=(2.0, 2.0, 2.0), cell_size=0.25,
                        **{"drying.threshold_scaling": "gauge", "drying.gauge_band": 0.25})
    bands = []
    for jitter in (0.0, 0.15):
        cfg = with_changes(base, **{"geometry.jitter": jitter})
        lat, cfg = build_body(cfg)
        model = build_model(lat, cfg)
        bands.append((model.dev.band_offset.to_numpy(), model.dev.band_member.to_numpy()))
    assert not np.array_equal(build_body(cfg)[0].node_position, build_box(
        base.size, base.cell_size, density=base.clay.density).node_position)
    assert all(np.array_equal(p, q) for p, q in zip(bands[0], bands[1]))
    run = with_changes(TINY, hours=16.0, **{"drying.threshold_scaling": "gauge",
                                            "drying.gauge_band": 0.2, "geometry.jitter": 0.1})
    broken = []
    for k in range(2):
        sim = Simulation(run, out_dir=tmp_path / f"run{k}")
        sim.run()
        assert np.isfinite(sim.state.pull("x")).all()
        broken.append(sim.state.spring_broken.copy())
    assert broken[0].sum() > 0 and np.array_equal(broken[0], broken[1])
