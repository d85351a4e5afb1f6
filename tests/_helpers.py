"""Small builders shared by the physics tests."""
import importlib
import sys
from pathlib import Path

import numpy as np

from tacrack.config import SceneConfig, SolverConfig, SupportConfig, DryingConfig
from tacrack.model import build_model
from tacrack.physics.lattice import Lattice, build_box
from tacrack.solvers.ops import Mechanics
from tacrack.state import new_state


def free_config(size, h, **kw) -> SceneConfig:
    """A scene with no table contact (nothing held unless a test holds it) and no gravity."""
    return SceneConfig(name="test", size=tuple(size), cell_size=h, gravity=kw.pop("gravity", False),
                       support=SupportConfig(kind="glued", table_x_max=-1e9),
                       drying=kw.pop("drying", DryingConfig(threshold_spread=0.0)),
                       solver=kw.pop("solver", SolverConfig()), **kw).validate()


def make_mech(lattice: Lattice, config: SceneConfig) -> Mechanics:
    """Model, fresh state and kernel launchers of a lattice (``mech.model``, ``mech.state``)."""
    model = build_model(lattice, config)
    return Mechanics(model, new_state(model))


def box_model(size, h, **kw):
    cfg = free_config(size, h, **kw)
    lat = build_box(cfg.size, h, density=cfg.clay.density)
    return make_mech(lat, cfg), lat


def spring_lattice(length: float, masses=(1.0, 1.0)) -> Lattice:
    """Two nodes, one vertical spring, no tets."""
    x = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0 + length]])
    e = np.zeros((0,), dtype=np.int32)
    return Lattice(cell_size=length, node_position=x, node_grid=np.zeros((2, 3), dtype=np.int32),
                   node_mass=np.asarray(masses, dtype=float), tet_nodes=e.reshape(0, 4),
                   tet_volume=np.zeros(0), tet_springs=e.reshape(0, 6), tet_faces=e.reshape(0, 4),
                   face_nodes=e.reshape(0, 3), face_springs=e.reshape(0, 3), face_tet_count=e,
                   spring_nodes=np.array([[0, 1]], dtype=np.int32),
                   spring_rest_length=np.array([length]), density=1.0)


def hold(mech: Mechanics, fixed: np.ndarray):
    """Replace the held-component masks (1 = x, 2 = y, 4 = z) and upload them."""
    mech.state.set("node_held", np.asarray(fixed, dtype=np.int32))
    mech.state.sync()


def dry_all_uniformly(mech: Mechanics, t_hours: float, law="total"):
    """Mark every spring surface, exposed at 0 h, and dry them to t_hours."""
    mech.state.set("spring_surface", True)
    mech.state.sync()
    mech.dry(t_hours, incremental=law == "incremental")


def table_push(x, table_z, table_x_max):
    """(dx, dz) per node: how far inside the table block (under its top, up to its edge) a
    node is, as the push out through the nearer face (``kernels._contact``'s rule)."""
    inside = (x[:, 0] <= table_x_max) & (x[:, 2] < table_z)
    side, top = table_x_max - x[:, 0], table_z - x[:, 2]
    dx = np.where(inside & (side < top), side, 0.0)
    dz = np.where(inside & ~(side < top), top, 0.0)
    return np.stack([dx, dz], axis=1)


def numpy_balance(sim):
    """(RMS net force, RMS force scale) over free nodes, in numpy (glued cube: no anchors,
    the base held; the model of kernels.node_force written out again)."""
    st, m, lat = sim.state, sim.model, sim.lattice
    assert not np.any(m.node_anchor_k)  # glued: no friction anchors to write out
    x = st.pull("x")
    alive = st.spring_alive
    a, b = lat.spring_nodes[alive, 0], lat.spring_nodes[alive, 1]
    e = x[b] - x[a]
    length = np.linalg.norm(e, axis=1)
    t = st.pull("spring_k")[alive] * (length - st.pull("spring_rest")[alive])
    f_s = (t / length)[:, None] * e
    n = len(x)
    force = np.zeros((n, 3))
    for c in range(3):
        force[:, c] = np.bincount(a, f_s[:, c], n) - np.bincount(b, f_s[:, c], n)
    force[:, 2] -= lat.node_mass * m.gravity
    push = table_push(x, m.table_z, m.table_x_max)
    force[:, 0] += m.contact_k * push[:, 0]
    force[:, 2] += m.contact_k * push[:, 1]
    scale = lat.node_mass * m.gravity + np.bincount(a, np.abs(t), n) + np.bincount(b, np.abs(t), n)
    fixed = st.node_fixed()
    for c in range(3):
        force[(fixed >> c) & 1 == 1, c] = 0.0
    free = fixed != 7
    return (float(np.sqrt((force[free] ** 2).sum(axis=1).mean())),
            float(np.sqrt((scale[free] ** 2).mean())))


def own_stretch_criterion(snap):
    """A full snapshot's stretch over its base threshold, each spring's own length over its
    own natural length (no gauge, no tooth): the criterion frames stored before they read
    the gauge's or the tooth's, and the negative control of the tests that they do."""
    from tacrack.recorder import stretch_over_threshold
    return stretch_over_threshold(snap["spring_nodes"], snap["node_position"],
                                  snap["spring_rest_length"], snap["spring_ratio_a"],
                                  snap["spring_threshold"], snap["spring_breakable"],
                                  snap["spring_alive"])


DEMOS = Path(__file__).parent.parent / "demos"


def demo_module(name: str):
    """A script of demos/ imported as a module (demos/ is not a package)."""
    if str(DEMOS) not in sys.path:
        sys.path.insert(0, str(DEMOS))
    return importlib.import_module(name)
