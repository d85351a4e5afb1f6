"""The drying loop's parts: observers see every relaxation, break and frame, and what
they see adds up to the metrics (a conservation of counts, no monkeypatching)."""
import numpy as np

from tacrack.scenes import local_cube, with_changes
from tacrack.simulation import Simulation


def test_observers_see_what_the_metrics_count():
    events = {"relax": [], "break": [], "frame": []}

    def watch(event, **info):
        events[event].append(info)

    cfg = with_changes(local_cube("tiny"), hours=15.0)
    sim = Simulation(cfg, observers=[watch])
    res = sim.run()
    assert len(events["frame"]) == len(res.frames)
    # every Newton iteration counted in the frames came from an observed relaxation
    # (no relaxation stalled in this run: the two counts are equal)
    newton = sum(e["result"].newton_iterations for e in events["relax"])
    cg = sum(e["result"].cg_iterations for e in events["relax"])
    assert newton == sum(f.relax_iterations for f in res.frames) > 0
    assert cg == sum(f.cg_iterations for f in res.frames) > 0
    broken = np.concatenate([e["springs"] for e in events["break"]])
    assert len(events["break"]) == len(res.breaks) > 0
    assert set(broken.tolist()) == res.broken_set()
    assert np.array_equal(np.sort(broken), np.nonzero(sim.state.spring_broken)[0])
