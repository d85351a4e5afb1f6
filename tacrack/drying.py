"""Drying parts the loop switches on by the scene: the moisture field of
``drying.model = 'diffusion'``, the dried skin of ``drying.skin_depth`` and the gauge
thresholds of ``drying.threshold_scaling = 'gauge'``. Each keeps its per-run values in the State
(``node_moisture``; ``node_skin_depth``, ``spring_skin``, ``spring_skin2``,
``spring_exposed_time2``; ``spring_gauge_a/b/rest``) and owns only its constant lookups and
solver scratch.
"""
from __future__ import annotations

import numpy as np

from tacrack.physics import fracture, skin
from tacrack.physics.moisture import (MoistureField, MoistureParams, narrow_crack_factor,
                                     surface_distance)
from tacrack.physics.topology import csr_rows
from tacrack.state import Field


class MoistureDrying(MoistureField):
    """The moisture field of a run: nodal values in the state field ``node_moisture``;
    diffusion through intact tets, evaporation from exposed faces that dry (outer
    surface and crack walls; the table and held sides are sealed)."""

    def __init__(self, model, state):
        m = model.config.moisture
        params = MoistureParams(diffusivity_wet=m.diffusivity_wet,
                                diffusivity_decay=m.diffusivity_decay,
                                evaporation_rate=m.evaporation_rate,
                                critical_moisture=m.critical_moisture,
                                residual_moisture=m.residual_moisture,
                                shrinkage_curve=m.shrinkage_curve)
        state.add_field("node_moisture", Field("node", "f8", "device", doc="moisture w"))
        super().__init__(model.lattice, params, w=state.dev["node_moisture"])
        self.model, self.state = model, state
        self.boundary_layer = float(m.crack_boundary_layer)
        """moisture.crack_boundary_layer [cm]; > 0: crack walls evaporate by
        ``narrow_crack_factor`` (``update_masks`` before every moisture step)"""
        self.masks_stale = False
        """breaks since the masks were made: ``Simulation.step`` makes them again before the
        next moisture step, their only reader (once per step, not once per break round)"""
        self.update_masks()

    def update_masks(self):
        """Conducting tets and evaporating faces from the state's intact tets (after breaks);
        with a boundary layer, each crack wall's share of the rate from its depth and the
        crack's current opening (``crack_wall_weights``)."""
        st = self.state
        self.masks_stale = False
        self.set_conducting_tets(st.tet_intact)
        mask = (st.face_intact_tets == 1) & self.model.face_dries
        weight = self.crack_wall_weights(mask) if self.boundary_layer > 0 else None
        self.set_evaporating_faces(mask, weight)

    def crack_wall_weights(self, mask: np.ndarray) -> np.ndarray:
        """(F,) share of the full evaporation rate per face: 1 on the outer surface (faces
        of one tet as built); on a crack wall ``narrow_crack_factor`` of its depth (the
        mean over its nodes of the distance from the outer surface along the exposed
        surface and across the gap, ``surface_distance``) and the crack's opening there
        (the largest over its nodes of the widest gap of a broken spring at the node:
        current length minus natural length, at least 0)."""
        lat, st = self.lattice, self.state
        outer = lat.face_tet_count == 1
        wall = mask & ~outer
        weight = np.ones(lat.face_count)
        if not wall.any():
            return weight
        n = lat.node_count
        exposed = np.zeros(n, dtype=bool)
        exposed[lat.face_nodes[mask].ravel()] = True
        sources = np.zeros(n, dtype=bool)
        sources[lat.face_nodes[mask & outer].ravel()] = True
        edges = np.nonzero(st.spring_surface | st.spring_broken)[0]
        depth = surface_distance(lat, exposed, sources, edges)
        broken = np.nonzero(st.spring_broken)[0]
        opening = np.zeros(n)
        if len(broken):
            x = st.pull("x")
            a, b = lat.spring_nodes[broken].T
            gap = np.maximum(np.linalg.norm(x[b] - x[a], axis=1) - st.pull("spring_rest")[broken], 0.0)
            np.maximum.at(opening, a, gap)
            np.maximum.at(opening, b, gap)
        fn = lat.face_nodes[wall]
        weight[wall] = narrow_crack_factor(depth[fn].mean(axis=1), opening[fn].max(axis=1),
                                           self.boundary_layer)
        return weight

    def mean(self) -> float:
        """Volume-weighted mean moisture."""
        w = self.state.pull("node_moisture")
        return float(np.dot(self.node_volume, w) / self.node_volume.sum())


class SkinDrying:
    """The dried skin of ``drying.skin_depth`` > 0 (surface model; tacrack.physics.skin).
    State: each node's depth below the exposed drying faces (``node_skin_depth``), each
    spring's weight in the skin from its first exposure (``spring_skin``, dried on the clock
    ``spring_exposed_time``) and the weight of a later exposure that raised it
    (``spring_skin2`` on ``spring_exposed_time2``: a crack wall opening beside clay that was
    already drying). A spring dries by whichever of the two is drier; a third exposure
    replaces the second (its clock's dryness so far is kept, since A never rises). Weights
    never fall (the skin, once dried, stays). The depths are recomputed only in the region
    a break can change (``hops`` lattice edges around the dead and newly exposed springs'
    nodes), which holds every node whose distance below the limit a new wall or a lost path
    moves (tests/test_skin.py checks it against a recomputation from scratch)."""

    def __init__(self, model, state):
        lat = model.lattice
        self.model, self.state, self.lattice = model, state, lat
        self.skin_depth = float(model.config.drying.skin_depth)
        self.h = float(lat.cell_size)
        self.limit = skin.depth_limit(self.skin_depth, self.h)
        self.hops = int(np.ceil(self.limit / self.h)) + 1
        """lattice edges within which a change can move a depth below the limit (every
        spring is at least h long)"""
        state.add_field("node_skin_depth", Field("node", "f8", "none",
                                                 doc="depth below the exposed drying faces [cm]"))
        for name, doc in (("spring_skin", "weight in the dried skin (first exposure)"),
                          ("spring_skin2", "weight in the skin of a later exposure"),
                          ("spring_exposed_time2", "drying hour of the later exposure")):
            state.add_field(name, Field("spring", "f8", "host", doc=doc))
        depth = skin.node_depths(lat.spring_nodes, lat.spring_rest_length, state.spring_alive,
                                 self._sources(), self.limit)
        state.set("node_skin_depth", depth)
        state.set("spring_skin", skin.skin_weights(depth, lat.spring_nodes, state.spring_surface,
                                                   self.h, self.skin_depth))
        state.sync()

    def _sources(self) -> np.ndarray:
        """(N,) bool: nodes of the exposed faces that dry (a pass over every face: cheaper,
        measured, than gathering the faces of a break's region)."""
        st, lat = self.state, self.lattice
        src = np.zeros(lat.node_count, dtype=bool)
        faces = (st.face_intact_tets == 1) & self.model.face_dries
        src[lat.face_nodes[faces].ravel()] = True
        return src

    def expose(self, dead: np.ndarray, new_surface: np.ndarray, t: float) -> np.ndarray:
        """After breaks (``dead``: the springs broken or released, ``new_surface``: the
        springs just exposed) recompute the depths near them and raise the weights they
        raise, starting those springs' clocks at ``t``; returns the springs raised."""
        st, lat = self.state, self.lattice
        seeds = lat.spring_nodes[np.concatenate([dead, new_surface]).astype(np.int64)].ravel()
        if len(seeds) == 0:
            return np.zeros(0, dtype=np.int64)
        off, nbr, spr = self.model.csr
        region = skin.hop_region(off, nbr, seeds, self.hops)
        touching = np.unique(csr_rows(off, spr, np.nonzero(region)[0]))
        depth = skin.node_depths(lat.spring_nodes, lat.spring_rest_length, st.spring_alive,
                                 self._sources(), self.limit, st.node_skin_depth, region,
                                 touching)
        st.node_skin_depth[...] = depth
        near = touching[st.spring_alive[touching]]
        f = skin.skin_weights(depth, lat.spring_nodes[near], st.spring_surface[near], self.h,
                              self.skin_depth)
        f1, f2 = st.spring_skin[near], st.spring_skin2[near]
        up = f > np.maximum(f1, f2) + 1e-12
        first, later = up & (f1 == 0.0), up & (f1 > 0.0)
        st.spring_skin[near[first]] = f[first]
        st.spring_exposed_time[near[first]] = t
        st.spring_skin2[near[later]] = f[later]
        st.spring_exposed_time2[near[later]] = t
        st.changed("spring_skin", "spring_exposed_time", index=near[first])
        st.changed("spring_skin2", "spring_exposed_time2", index=near[later])
        return near[up]


class GaugeThresholds:
    """Gauge chains of threshold_scaling = 'gauge': the two end nodes and the rest distance
    of every spring's gauge are state (a chain that a break cuts falls back to the spring
    itself); the member lists are constant (``fracture.gauge_chains``). With
    ``drying.gauge_fit = 'exact'`` the chain's part springs at its ends are state too (the
    nodes beyond its ends and the fractions, ``spring_gauge_a2/b2/wa/wb``)."""

    PART_FIELDS = (("spring_gauge_a2", "i4"), ("spring_gauge_b2", "i4"),
                   ("spring_gauge_wa", "f8"), ("spring_gauge_wb", "f8"))

    def __init__(self, model, state):
        lat = model.lattice
        dry = model.config.drying
        g = fracture.gauge_chains(lat, dry.gauge_length, dry.gauge_fit)
        self.exact = dry.gauge_fit == "exact"
        fields = [("spring_gauge_a", "i4", g.a), ("spring_gauge_b", "i4", g.b),
                  ("spring_gauge_rest", "f8", g.rest)]
        if self.exact:
            fields += [(name, dtype, value) for (name, dtype), value
                       in zip(self.PART_FIELDS, (g.a2, g.b2, g.wa, g.wb))]
        for name, dtype, value in fields:
            state.add_field(name, Field("spring", dtype, "host", doc="gauge chain of the threshold"))
            state.set(name, value)
        state.sync()
        self.lattice, self.state = lat, state
        self.offsets, self.members, self.weight = g.offsets, g.members, g.weight
        if dry.break_stretch != "natural":  # the chains' rest drift (``kernels.spring_geometry``)
            import taichi as ti
            for name, dtype, value in (("gauge_offset", ti.i32, g.offsets),
                                       ("gauge_member", ti.i32, g.members),
                                       ("gauge_weight", ti.f64, g.weight)):
                arr = ti.ndarray(dtype, shape=len(value))
                arr.from_numpy(np.ascontiguousarray(value, dtype=np.int32 if dtype == ti.i32
                                                    else np.float64))
                setattr(model.dev, name, arr)

    def cut(self, dead: np.ndarray):
        """Springs whose gauge chain holds a spring that just stopped carrying load measure
        their own stretch from now on (a gauge across a crack would read its opening)."""
        cut = fracture.chains_through(self.offsets, self.members, dead)
        if len(cut):
            st, lat = self.state, self.lattice
            st.spring_gauge_a[cut] = lat.spring_nodes[cut, 0]
            st.spring_gauge_b[cut] = lat.spring_nodes[cut, 1]
            st.spring_gauge_rest[cut] = lat.spring_rest_length[cut]
            st.changed("spring_gauge_a", "spring_gauge_b", "spring_gauge_rest")
            if self.exact:
                st.spring_gauge_a2[cut] = lat.spring_nodes[cut, 0]
                st.spring_gauge_b2[cut] = lat.spring_nodes[cut, 1]
                st.spring_gauge_wa[cut] = 0.0
                st.spring_gauge_wb[cut] = 0.0
                st.changed(*(name for name, _ in self.PART_FIELDS))


class SofteningTeeth:
    """The saw-tooth springs of threshold_scaling = 'cohesive': the tooth each spring is on
    is state (``spring_tooth``, 0 = intact); the teeth themselves are the model's
    (``Model.tooth_strain``, ``tooth_stiffness``)."""

    def __init__(self, model, state):
        state.add_field("spring_tooth", Field("spring", "i4", "host",
                                              doc="tooth of the cohesive spring (0: intact)"))
        state.changed("spring_tooth")
        state.sync()
        self.state = state
        self.last = len(model.tooth_strain) - 1

    def advance(self, springs: np.ndarray) -> np.ndarray:
        """Springs past their tooth's strain: each moves to its next, softer tooth; those
        already on the last tooth are returned instead (they break)."""
        st = self.state
        springs = np.asarray(springs, dtype=np.int64)
        last = st.spring_tooth[springs] >= self.last
        if (~last).any():
            st.spring_tooth[springs[~last]] += 1
            st.changed("spring_tooth")
        return springs[last]
