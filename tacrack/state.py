"""The state: everything a step changes, with one owner per quantity.

Fields come in two kinds (``FIELDS``):
- *device* fields (positions, velocities, the drying-dependent spring values) live on
  the device and are only read back (``pull``) for a snapshot;
- *host* fields (which springs are alive and surface, exposure clocks, held and frozen
  masks, intact tets) change between solves, in numpy; ``sync`` uploads the ones
  marked changed. The solver's node mask ``node_fixed`` is derived there: the held
  components, with frozen nodes fully held.
``sync`` and ``pull`` are the only places where host and device copies meet.
``add_field`` makes room for more (the moisture field).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tacrack.model import Model


@dataclass(frozen=True)
class Field:
    where: str
    """'node', 'spring', 'tet' or 'face': the lattice entity it is indexed by"""
    dtype: str
    """numpy dtype of the host copy"""
    device: str
    """'device' (authoritative on the device), 'host' (authoritative in numpy, uploaded by
    sync), or 'none' (host only)"""
    vector: bool = False
    doc: str = ""


FIELDS = {
    "x": Field("node", "f8", "device", True, "positions [cm]"),
    "node_anchor": Field("node", "f8", "device", True,
                         "where each node's base friction anchor holds it [cm] (resting support; "
                         "moves where the bond slips)"),
    "v": Field("node", "f8", "device", True, "velocities [cm/s] (dynamic solvers)"),
    "spring_rest": Field("spring", "f8", "device", doc="natural length L [cm]"),
    "spring_k": Field("spring", "f8", "device", doc="stiffness k [dyn/cm]"),
    "spring_threshold": Field("spring", "f8", "device", doc="critical elongation with spread"),
    "spring_ratio_a": Field("spring", "f8", "device", doc="shrink ratio A (1 wet .. 0.89 dry)"),
    "spring_alive": Field("spring", "bool", "host", doc="not broken, not released"),
    "spring_surface": Field("spring", "bool", "host", doc="exposed: dries"),
    "spring_exposed_time": Field("spring", "f8", "host", doc="drying hour it was exposed"),
    "spring_broken": Field("spring", "bool", "none", doc="broken past its threshold"),
    "spring_released": Field("spring", "bool", "none", doc="released as debris (no intact tet)"),
    "node_held": Field("node", "i4", "none", doc="held-component bit mask (1 x, 2 y, 4 z)"),
    "node_frozen": Field("node", "bool", "none", doc="frozen where it is (unsupported/hinged piece)"),
    "tet_intact": Field("tet", "bool", "none", doc="intact tets (what the renderer draws)"),
    "face_intact_tets": Field("face", "i4", "none", doc="intact tets sharing each face"),
}


class State:
    """Host and device arrays of one run's changing quantities."""

    def __init__(self, model: Model):
        import taichi as ti
        self.model = model
        self.fields = dict(FIELDS)
        self.t = 0.0
        """drying hour"""
        self.host: dict[str, np.ndarray] = {}
        self.dev = {}
        self._dirty: set[str] = set()
        self._partial: dict[str, list] = {}
        """host fields changed at some entries only: the index arrays (``changed``)"""
        self._ti = ti
        for name in list(self.fields):
            self._allocate(name)
        self.dev["node_fixed"] = ti.ndarray(ti.i32, shape=model.node_count)
        self._dirty.add("node_fixed")

    # --- fields ----------------------------------------------------------------------
    def _count(self, where: str) -> int:
        lat = self.model.lattice
        return {"node": lat.node_count, "spring": lat.spring_count, "tet": lat.tet_count,
                "face": lat.face_count}[where]

    def _allocate(self, name: str):
        f = self.fields[name]
        ti = self._ti
        n = self._count(f.where)
        shape = (n, 3) if f.vector else (n,)
        if f.device == "device":
            self.dev[name] = (ti.Vector.ndarray(3, ti.f64, shape=n) if f.vector
                              else ti.ndarray(ti.f64 if f.dtype == "f8" else ti.i32, shape=n))
        else:
            self.host[name] = np.zeros(shape, dtype=f.dtype)
            if f.device == "host":
                self.dev[name] = ti.ndarray(ti.i32 if f.dtype in ("bool", "i4") else ti.f64, shape=n)

    def add_field(self, name: str, field: Field):
        """Room for more state (e.g. a moisture field): allocated now, saved in snapshots."""
        if name in self.fields:
            raise ValueError(f"state field {name!r} exists already")
        self.fields[name] = field
        self._allocate(name)

    def __getattr__(self, name):
        # host fields read as attributes: state.spring_alive, state.node_frozen, ...
        host = self.__dict__.get("host")
        if host is not None and name in host:
            return host[name]
        raise AttributeError(name)

    def set(self, name: str, value):
        """Replace a field's values (host fields: marked for the next sync; device fields:
        uploaded now)."""
        f = self.fields[name]
        if f.device == "device":
            self.dev[name].from_numpy(np.ascontiguousarray(value, dtype=np.float64))
        else:
            self.host[name][...] = value
            self.changed(name)

    def changed(self, *names: str, index=None):
        """Mark host fields edited in place; ``sync`` uploads them. ``index``: only these
        entries changed (``sync`` uploads just them: a break edits a few springs of
        hundreds of thousands)."""
        for n in names:
            if n in ("node_held", "node_frozen"):
                self._dirty.add("node_fixed")
            elif self.fields[n].device == "host":
                if index is None:
                    self._dirty.add(n)
                    self._partial.pop(n, None)
                elif n not in self._dirty:
                    self._partial.setdefault(n, []).append(np.asarray(index, dtype=np.int64))

    def sync(self):
        """Upload every host field marked changed (the one host -> device path): whole, or
        the entries ``changed(..., index=)`` named."""
        for name in sorted(self._dirty):
            if name == "node_fixed":
                fixed = self.node_fixed()
                self._free = int((fixed != 7).sum())
                self.dev[name].from_numpy(fixed)
            else:
                a = self.host[name]
                self.dev[name].from_numpy(a.astype(np.int32) if a.dtype == bool else a)
        if self._partial:
            from tacrack.solvers.kernels import scatter  # (taichi kernels: imported on use)
        for name, parts in sorted(self._partial.items()):
            idx = np.unique(np.concatenate(parts))
            if len(idx):
                a = self.host[name][idx]
                scatter(self.dev[name], idx,
                        a.astype(np.int32 if a.dtype == bool or a.dtype.kind == "i" else np.float64))
        self._dirty.clear()
        self._partial.clear()

    def pull(self, name: str) -> np.ndarray:
        """Numpy copy of a field (device fields read back: the one device -> host path)."""
        if self.fields[name].device == "device":
            return self.dev[name].to_numpy()
        return self.host[name].copy()

    def node_fixed(self) -> np.ndarray:
        """The solver's node mask: held components, frozen nodes fully held."""
        f = self.host["node_held"].astype(np.int32).copy()
        f[self.host["node_frozen"]] = 7
        return f

    @property
    def free_count(self) -> int:
        """Nodes with a free component (as the device mask has it after ``sync``)."""
        if "node_fixed" in self._dirty:
            return int((self.node_fixed() != 7).sum())
        return self._free

    # --- snapshots ---------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Every field as numpy, keyed by name (what a snapshot holds of the state)."""
        return {name: self.pull(name) for name in self.fields}

    def load(self, data: dict):
        """Set every field from ``to_dict`` output (a checkpoint); missing fields refused."""
        missing = [n for n in self.fields if n not in data]
        if missing:
            raise KeyError(f"state lacks {', '.join(missing)}")
        for name in self.fields:
            self.set(name, np.asarray(data[name]))
        self.sync()


def new_state(model: Model) -> State:
    """The state of the body as built: wet (A = 1), whole, at rest positions."""
    from tacrack.physics.surface_state import initial_surface
    clay, lat = model.config.clay, model.lattice
    st = State(model)
    st.set("x", model.x_rest)
    st.set("node_anchor", model.x_rest)
    st.set("v", np.zeros((model.node_count, 3)))
    st.set("spring_rest", lat.spring_rest_length)
    st.set("spring_k", float(clay.stiffness(1.0, lat.cell_size)) * model.spring_weight)
    c1 = float(clay.critical_elongation(1.0))
    st.set("spring_threshold", 1.0 + (c1 - 1.0) * (1.0 + model.spring_spread) * model.threshold_gain)
    st.set("spring_ratio_a", np.ones(model.spring_count))
    tet_intact, face_intact, surface = initial_surface(lat, model.face_dries)
    st.set("tet_intact", tet_intact)
    st.set("face_intact_tets", face_intact)
    st.set("spring_surface", surface)
    st.set("spring_alive", True)
    st.set("node_held", model.held0)
    st.sync()
    return st

