"""demos/face_load.py: a face's load against its strength, read from a run whose critical
stretches are all raised so that nothing breaks.

Reference: identity. Before any spring breaks, C enters only the thresholds, not the
mechanics, so a run with C raised moves every node exactly as the run with the real C does,
and its criterion over the threshold the spring would have had is the real run's ratio. The
tolerance: the raised threshold is about 11, the real one about 1.05, so taking the raise off
again cancels about one digit; 1e-12 relative is a thousand times the f64 rounding that
leaves."""

import numpy as np

from tacrack.scenes import get_scene, with_changes
from tacrack.simulation import Simulation

from _helpers import demo_module


def _face_load():
    return demo_module("face_load")


def test_the_raised_run_reads_the_real_runs_ratio_before_any_break():
    face_load = _face_load()
    # the tiny cube with the gauge (a gain of 1, chains) and the paper's spread of +-10 %: its
    # first break comes after 10 h, so at 8 h nothing has broken in either run
    cfg = with_changes(get_scene("cube", "tiny"), hours=8.0, frame_every_h=8.0,
                       **{"drying.threshold_scaling": "gauge", "drying.skin_depth": 0.2})
    assert cfg.drying.threshold_spread > 0
    real, high = Simulation(cfg), Simulation(face_load.raised(cfg))
    real.run()
    high.run()
    assert not real.state.spring_broken.any() and not high.state.spring_broken.any()
    assert np.array_equal(real.state.pull("x"), high.state.pull("x"))  # C is not in the mechanics
    real.mech.geometry()
    want = real.mech.ratio()
    got = face_load.load_over_strength(high)
    assert want.max() > 0.85  # the skin is loaded within 15 % of its strength: worth checking
    assert np.abs(got - want).max() < 1e-12 * want.max()
    # negative control: without each spring's draw in the raise taken off, the reading is off
    # by far more than the tolerance on the springs drawn away from the mean
    thr = high.state.dev["spring_threshold"].to_numpy()
    naive = high.mech.ratio() * thr / (thr - face_load.RAISE * high.model.threshold_gain)
    assert np.abs(naive - want).max() > 1e3 * 1e-12 * want.max()


def test_the_face_masks_leave_out_the_edges():
    """Every face spring more than the inset from the face's edges, and none closer."""
    face_load = _face_load()
    sim = Simulation(get_scene("cube", "tiny"))
    x, sn = sim.model.x_rest, sim.lattice.spring_nodes
    mid = 0.5 * (x[sn[:, 0]] + x[sn[:, 1]])
    lo, hi = x.min(0), x.max(0)
    for name, mask in face_load.face_masks(x, sn, 1.0):
        ax = 2 if name == "top" else (0 if name[0] == "x" else 1)
        assert mask.any()
        on = (np.abs(x[sn[:, 0], ax] - x[sn[:, 1], ax]) < 1e-12)
        assert on[mask].all()
        for other in {0, 1, 2} - {ax}:
            d = np.minimum(mid[:, other] - lo[other], hi[other] - mid[:, other])
            assert (d[mask] > 1.0).all()
