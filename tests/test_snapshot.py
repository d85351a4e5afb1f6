"""Snapshots stand on their own. Reference: the quasi-static relaxation ends when
RMS(net force over free nodes) <= tolerance * RMS(force scale) (tacrack.solvers.newton);
a frame is written after the step's last relaxation, so the net force recomputed from
the snapshot file alone, in plain numpy, must meet the same criterion."""
import json

import numpy as np
import pytest

from _helpers import table_push
from tacrack import recorder
from tacrack.scenes import local_cube, with_changes
from tacrack.simulation import Simulation


def net_force(z):
    """Net node force and force scale from a snapshot's arrays, in numpy (the model of
    tacrack.solvers.kernels.node_force written out again)."""
    mech = json.loads(str(z["mechanics"]))
    x = z["node_position"]
    sn = z["spring_nodes"]
    alive = z["spring_alive"]
    a, b = sn[alive, 0], sn[alive, 1]
    e = x[b] - x[a]
    length = np.linalg.norm(e, axis=1)
    t = z["spring_k"][alive] * (length - z["spring_rest"][alive])
    f_s = (t / length)[:, None] * e  # pulls a towards b
    n = len(x)
    force = np.zeros((n, 3))
    scale = z["node_mass"] * mech["gravity"]
    for c in range(3):
        force[:, c] += np.bincount(a, f_s[:, c], n) - np.bincount(b, f_s[:, c], n)
    scale = scale + np.bincount(a, np.abs(t), n) + np.bincount(b, np.abs(t), n)
    force[:, 2] -= z["node_mass"] * mech["gravity"]
    push = table_push(x, mech["table_z"], mech["table_x_max"])
    force[:, 0] += mech["contact_k"] * push[:, 0]
    force[:, 2] += mech["contact_k"] * push[:, 1]
    ka = z["node_anchor_k"]
    force[:, :2] -= ka[:, None] * (x[:, :2] - z["node_rest_position"][:, :2])
    fixed = z["node_held"].copy()
    fixed[z["node_frozen"]] = 7
    for c in range(3):
        force[(fixed >> c) & 1 == 1, c] = 0.0
    free = fixed != 7
    return force[free], scale[free]


@pytest.mark.parametrize("support", ["glued", "resting"])
def test_force_balance_from_a_snapshot_file_alone(tmp_path, support):
    cfg = with_changes(local_cube("tiny"), hours=15.0, **{"support.kind": support})
    Simulation(cfg, out_dir=tmp_path).run()
    snaps = sorted((tmp_path / "snapshots").glob("frame_*.npz"))
    assert len(snaps) > recorder.FULL_FRAMES
    checked = 0
    for path in snaps:
        with np.load(path) as z:
            z = {k: z[k] for k in z.files}
        if recorder.is_compact(z):  # an older frame keeps the film's part only
            continue
        f, scale = net_force(z)
        rel = np.sqrt((f ** 2).sum(axis=1).mean()) / np.sqrt((scale ** 2).mean())
        # the solver compares with max(scale at the start of its last relaxation, now);
        # the scale moves by far less than 2x within one relaxation, so 2 x tolerance
        # bounds what the file alone can show (measured: below 1 x tolerance)
        assert rel <= 2 * cfg.solver.tolerance, (path.name, rel)
        checked += 1
        # the held base, read back from the snapshot, has not moved
        base = z["node_held"] == 7
        assert np.array_equal(z["node_position"][base], z["node_rest_position"][base]) or support == "resting"
    assert checked == recorder.FULL_FRAMES  # the newest ones stand on their own


def test_snapshot_is_the_whole_state(tmp_path):
    """Every state field is in the snapshot, and a run continued from a snapshot's state
    (loaded into a fresh simulation) gives the same next frame as the run that wrote it."""
    cfg = with_changes(local_cube("tiny"), hours=15.0)
    sim = Simulation(cfg, out_dir=tmp_path / "a")
    sim.run(hours=12.0)
    from tacrack.recorder import state_from_snapshot
    last = sorted((tmp_path / "a" / "snapshots").glob("frame_*.npz"))[-1]
    with np.load(last) as z:
        data = state_from_snapshot({k: z[k] for k in z.files})
        t = float(z["time_h"])
    assert set(sim.state.fields) <= set(data)
    other = Simulation(cfg)
    other.state.load(data)
    other.state.t = t
    other.released_count = int(np.sum(data["spring_released"]))
    for s in (sim, other):
        s.step(t + cfg.solver.drying_step_h)
    assert np.array_equal(sim.mech.x.to_numpy(), other.mech.x.to_numpy())
    assert np.array_equal(sim.state.spring_alive, other.state.spring_alive)


def test_full_frames_store_the_members_that_do_not_deflate(tmp_path):
    """Reference: the bytes themselves. With ``store_noisy`` (full frames) a member whose
    sample deflates to more than STORE_ABOVE of itself (uniform random doubles: about 0.9
    at level 1) is stored, one that deflates well (zeros) is deflated; without it (compact
    frames, the lattice) every member is deflated. Both read back equal, bit for bit."""
    import zipfile

    rng = np.random.default_rng(0)
    arrays = {"noisy": rng.random(200_000), "zeros": np.zeros(200_000), "small": rng.random(10),
              "name": np.asarray("cube")}
    kinds = {}
    for store in (True, False):
        path = recorder._save_npz(tmp_path / f"f{int(store)}.npz", arrays, store_noisy=store)
        with zipfile.ZipFile(path) as zf:
            kinds[store] = {i.filename: i.compress_type for i in zf.infolist()}
        with np.load(path) as z:
            assert all(np.array_equal(z[k], v) for k, v in arrays.items())
    assert kinds[True] == {"noisy.npy": zipfile.ZIP_STORED, "zeros.npy": zipfile.ZIP_DEFLATED,
                           "small.npy": zipfile.ZIP_DEFLATED, "name.npy": zipfile.ZIP_DEFLATED}
    assert set(kinds[False].values()) == {zipfile.ZIP_DEFLATED}
