"""Quasi-static relaxation: Newton's method with a matrix-free block-Jacobi PCG.

Why this method (MODEL.md section 9): the scenes need 30+ cubes a side (10^5
unknowns), every break needs a re-solve, and a direct factorisation grows too
fast in 3D. Newton on the total potential energy converges in a few iterations
from a warm start (the previous equilibrium); each Newton step solves the
tangent system with preconditioned conjugate gradients whose only operation on
the lattice is a matrix-free tangent product gathered per node (a Taichi
kernel), so the cost per CG iteration is linear in the spring count. The loop
itself is ``tacrack.solvers.newton`` (shared with the implicit integrator). The
block-Jacobi preconditioner is cheap and robust to the 12x skin/core stiffness
contrast; the CG iteration count still grows with resolution (about linearly in
n), which a multigrid preconditioner would remove (not built yet).

Local relaxation (``solver.local_relax``): a break moves mostly its neighbourhood, so
after a break round the lattice is first relaxed in a region around the nodes it
disturbed (``host.disturbed``) with every other node held where it is
(``Mechanics.holding``); the region starts ``LOCAL_RINGS`` rings of lattice neighbours
wide and doubles its ring count while its edge still moves more than the relaxation's
tolerance allows (see ``Region`` and ``QuasiStatic.relax_local``). The next break round
runs on that lattice; before the drying step ends one global relaxation checks
everything (and more break rounds follow if it moves springs past their threshold), so
each step still ends in an equilibrium to the tolerance. The kernels still sweep the
whole lattice in a local solve (held nodes cost a branch in the tangent product, the
vector updates stay whole): what a local solve saves is CG iterations over the springs
outside its region. Measured on cubes up to 32 a side (docs/benchmarks.md, 'Break
rounds'), a break round's disturbance at the tolerance spans most of the lattice, so it
is off by default.
"""
from __future__ import annotations

import math

import numpy as np

from tacrack.physics.topology import csr_rows, fragments
from tacrack.solvers.newton import NewtonPCG, NewtonResult, NewtonSettings, Problem, RelaxationError
from tacrack.solvers.ops import Mechanics

__all__ = ["QuasiStatic", "Region", "RelaxationError", "relax"]


def relax(mech: Mechanics, *, tolerance: float, max_newton: int = 60, cg_tolerance: float = 0.1,
          max_cg: int = 4000) -> NewtonResult:
    """Bring the lattice to rest under springs, gravity and supports from its current
    positions (warm start); leaves x at rest and the spring geometry current."""
    return NewtonPCG(mech, NewtonSettings(tolerance, max_newton, cg_tolerance, max_cg)).solve()


CHECK_KEPT_GEOMETRY = False
"""tests: before every relaxation that starts from the kept spring geometry, recompute it
and require the same values bit for bit (``_check_kept_geometry``)"""
LOCAL_RINGS = 3
"""rings of lattice neighbours around the disturbed nodes a local relaxation starts with"""
LOCAL_GROWTH = 2.0
"""a region whose edge still moves grows to this many times its rings"""
LOCAL_MAX_FRACTION = 0.5
"""a region that would hold more than this fraction of the free nodes is relaxed globally
instead (the kernels sweep the whole lattice either way)"""


class Region:
    """Nodes by lattice distance (springs, over every lattice spring, broken or not) from
    a set of seed nodes, found ring by ring as far as asked (breadth first)."""

    def __init__(self, csr, seeds: np.ndarray):
        self.offsets, self.neighbour = csr[0], csr[1]
        self.dist = np.full(len(seeds), -1, dtype=np.int64)
        """(N,) rings from the seeds (0: a seed), -1 beyond what was explored"""
        self.frontier = np.nonzero(seeds)[0]
        self.dist[self.frontier] = 0
        self.reached = 0

    def explore(self, rings: int):
        """Distances known up to ``rings`` (or the seeds' whole connected part)."""
        while self.reached < rings and len(self.frontier):
            nb = np.unique(csr_rows(self.offsets, self.neighbour, self.frontier))
            nb = nb[self.dist[nb] < 0]
            self.reached += 1
            self.dist[nb] = self.reached
            self.frontier = nb

    def inside(self, rings: int) -> np.ndarray:
        """(N,) bool: within ``rings`` of a seed."""
        self.explore(rings + 1)
        return (self.dist >= 0) & (self.dist <= rings)

    def ring(self, r: int) -> np.ndarray:
        """(N,) bool: exactly ``r`` rings from the seeds."""
        self.explore(r)
        return self.dist == r


class LocalProblem(Problem):
    """The quasi-static problem over a region (the other nodes held), converged to a fixed
    budget instead of a relative residual: sqrt(sum over the region of |f|^2) <= tolerance x
    ``budget``, the budget a share of the whole lattice's summed force scale (the residual
    the global test accepts), so a region meets the global test's residual, not a tighter
    one relative to its own, smaller scale."""

    def __init__(self, budget: float):
        self.budget = budget

    def residual(self, mech):
        res, _ = mech.forces()
        return res * math.sqrt(max(1, mech.free_count)), self.budget


def _check_kept_geometry(mech: Mechanics):
    names = ("spring_dir", "spring_tension", "spring_ha", "spring_hb", "spring_energy",
             "spring_ratio")
    kept = [getattr(mech, n).to_numpy() for n in names]
    mech.geometry()
    for n, k in zip(names, kept):
        fresh = getattr(mech, n).to_numpy()
        if not np.array_equal(k, fresh):
            raise AssertionError(f"kept {n} differs from the geometry pass at "
                                 f"{int(np.sum(k != fresh))} entries")


class QuasiStatic:
    """The stepper of ``solver.method = 'static'``: relax, break, relax, ... With
    ``local_relax``: relax, break, relax locally, break, ..., relax globally (the check). With
    ``break_reduction``: relax, break, relax until the residual the round left has fallen by
    that fraction, break, ..., relax to the tolerance (the check), and more rounds if that
    moved any spring past its threshold."""

    def __init__(self, mech: Mechanics, settings: NewtonSettings, *, local_relax: bool = False,
                 break_reduction: float | None = None):
        self.mech = mech
        self.newton = NewtonPCG(mech, settings)
        self.local_relax = local_relax
        self.break_reduction = break_reduction
        """a break round's relaxation stops at this fraction of its starting residual (None:
        at the tolerance)"""
        self.local_rings, self.local_growth = LOCAL_RINGS, LOCAL_GROWTH
        self.local_max_fraction = LOCAL_MAX_FRACTION
        self._start_rings = LOCAL_RINGS
        """rings the next local relaxation starts with (what sufficed last time in this step)"""
        self.last_local = []
        """the last local relaxation's solves (rings, grown, region nodes, edge motion, outside
        residual, their limit): tests, benchmarks"""

    def settle(self, host):
        self.relax(host, role="settle")  # under gravity, before drying starts

    def step(self, host, hours: float):
        self.relax(host, role="step")
        self._start_rings = self.local_rings  # per step: a resumed run does the same
        unchecked = False  # a local or loose relaxation since the last one to the tolerance
        while True:
            if host.break_round():
                if self.local_relax:
                    unchecked = self.relax_local(host)  # False: it relaxed globally
                elif self.break_reduction is not None:
                    self.relax(host, role="break", reduction=self.break_reduction)
                    unchecked = True
                else:
                    self.relax(host, role="break")
            elif unchecked:
                self.relax(host, role="check")  # the global check: more rounds if it moved any
                unchecked = False
            else:
                break

    def relax(self, host, role: str = "step", reduction: float | None = None) -> NewtonResult:
        """Bring the lattice to rest. A relaxation that stalls because the lattice is on
        its way through a large motion (a piece swinging down on a thin ligament) has
        springs past their threshold in its last iterate: those break, as they would
        during the swing, and the relaxation resumes. If nothing is past threshold,
        pieces hanging by a hinge are frozen and it resumes; else the error stands.
        ``role`` (what the observers are told): 'settle', 'step' (after drying), 'break'
        (after a break round), 'check' (after local or loose relaxations). ``reduction``:
        stop at that fraction of the starting residual if looser than the tolerance.
        A break relaxation or a check whose break round changed nothing else the spring
        geometry reads (``Simulation.take_kept_geometry``) starts from the geometry as it
        stands, without a pass over every spring; the same values, so the same iterates."""
        take = getattr(host, "take_kept_geometry", None)
        kept = bool(take and take()) and role in ("break", "check")
        while True:
            if kept and CHECK_KEPT_GEOMETRY:
                _check_kept_geometry(self.mech)
            try:
                r = self.newton.solve(reduction=reduction, geometry_current=kept)
            except RelaxationError as exc:
                kept = False  # a retry passes over every spring
                host.count(exc.newton_iterations, exc.cg_iterations)
                self.mech.geometry()
                over = np.nonzero(self.mech.ratio() > 1.0)[0]
                if exc.non_finite:
                    raise
                if len(over) == 0:
                    if host.freeze_hinged():
                        continue
                    raise
                host.log(f"{host.t:.2f} h: relaxation stalled in a large motion; "
                         f"{len(over)} springs past threshold break during it")
                host.fail_springs(over, count=False)
                continue
            if take:
                take()  # what a stalled relaxation's breaks left is not the geometry now
            host.count(r.newton_iterations, r.cg_iterations)
            host.disturbed[:] = False  # all taken into account
            host.notify("relax", result=r, role=role, springs=self.mech.spring_count)
            return r

    def relax_local(self, host) -> bool:
        """Relax near the nodes the last break rounds disturbed, every other node held.

        The disturbed nodes fall into clusters: the connected parts of the region
        ``_start_rings`` (``LOCAL_RINGS`` at a step's first round) rings around them. Each
        cluster in turn is relaxed in its own region, which grows (``LOCAL_GROWTH`` times
        its rings) while, after its solve, either
        - the motion at its edge: the largest |dx_i| k_i over its outermost ring (dx_i the
          node's displacement in the solve, k_i the stiffness of its springs to the ring
          outside: the force that motion puts on the held nodes), or
        - the residual just outside: sqrt(sum_j |df_j|^2) over the held ring just outside
          it (df_j the change of its net force in the solve)
        is above the relaxation's tolerance scale: tolerance x sqrt(sum_i fscale_i^2) over
        the lattice's free nodes (the residual the relaxation's own test, RMS(f) <=
        tolerance RMS(fscale), accepts over the whole lattice), shared between the m
        clusters as that over sqrt(m). A region's own solve ends when sqrt(sum |f|^2) over
        it is within that scale / sqrt(2) (``LocalProblem``: the global test's residual, not
        one relative to the region's smaller scale).
        Returns True when it relaxed locally (a global check is due before the step ends),
        False when it relaxed globally instead (a region over ``LOCAL_MAX_FRACTION`` of the
        free nodes, or a local solve that failed). Observers see each local solve as a
        'relax' event with role 'local', its region (``region``, (N,) bool), the springs it
        visits and these measures."""
        mech, st = self.mech, self.mech.state
        take = getattr(host, "take_kept_geometry", None)
        if take:
            take()  # the local solves move nodes: the global relaxations after them pass over all
        free = st.node_fixed() != 7
        seeds = host.disturbed & free
        self.last_local = []
        if not seeds.any():  # nothing free changed (the broken springs' ends were frozen)
            host.disturbed[:] = False
            return True
        lat = mech.model.lattice
        a, b = lat.spring_nodes.T
        start = Region(mech.model.csr, seeds).inside(self._start_rings)
        lab = fragments(lat.node_count, lat.spring_nodes, start[a] & start[b])
        clusters = [seeds & (lab == c) for c in np.unique(lab[seeds])]
        share = 1.0 / math.sqrt(len(clusters))
        k_alive = st.pull("spring_k") * st.spring_alive
        pending = seeds.copy()
        for cluster in clusters:
            cluster &= pending  # a region grown over another cluster relaxed it too
            if cluster.any():
                inside = self._relax_region(host, cluster, pending, free, k_alive, share)
                if inside is None:
                    return False
                pending &= ~inside
        host.disturbed[:] = False
        return True

    def _relax_region(self, host, seeds, pending, free, k_alive, share):
        """One cluster's local relaxation (``relax_local``); its region's nodes, or None
        when it relaxed globally instead. A region grown over disturbed nodes of clusters
        still ``pending`` takes them in as its own (its rings then count from them too)."""
        mech, st = self.mech, self.mech.state
        a, b = mech.model.lattice.spring_nodes.T
        region = Region(mech.model.csr, seeds)
        tol = self.newton.settings.tolerance
        n_free = int(free.sum())
        rings, grown = self._start_rings, 0
        while True:
            inside = region.inside(rings)
            while (pending & inside & ~seeds).any():
                seeds = seeds | (pending & inside)
                region = Region(mech.model.csr, seeds)
                inside = region.inside(rings)
            solved = inside & free
            n_inside = int(solved.sum())
            info = {"rings": rings, "grown": grown, "nodes": n_inside}
            if n_inside > self.local_max_fraction * n_free:
                self._start_rings = rings  # later rounds of the step: no solve that is too small
                self.last_local.append(dict(info, **{"global": True}))
                self.relax(host, role="break")
                return None
            x0 = st.pull("x")
            mech.geometry()
            _, scale = mech.forces()
            budget = share * scale * math.sqrt(max(1, n_free))  # sqrt(sum fscale^2) x share
            limit = tol * budget
            f0 = mech.force.to_numpy()
            try:
                with mech.holding(~inside):
                    r = self.newton.solve(LocalProblem(budget / math.sqrt(2.0)))
            except RelaxationError as exc:  # a stall: the global relaxation sorts it out
                host.count(exc.newton_iterations, exc.cg_iterations)
                self.last_local.append(dict(info, **{"global": True}))
                self.relax(host, role="break")
                return None
            host.count(r.newton_iterations, r.cg_iterations)
            mech.forces()  # the whole lattice's net forces again (the region's solve is done)
            df = mech.force.to_numpy() - f0
            edge, outer = region.ring(rings), region.ring(rings + 1)
            across = (edge[a] & outer[b]) | (outer[a] & edge[b])
            n = len(free)
            k_out = (np.bincount(a[across], k_alive[across], n)
                     + np.bincount(b[across], k_alive[across], n))
            dx = np.linalg.norm(st.pull("x")[edge] - x0[edge], axis=1)
            motion = float((k_out[edge] * dx).max()) if edge.any() else 0.0
            outside = float(np.sqrt((df[outer] ** 2).sum()))
            info.update(motion=motion, outside=outside, limit=limit,
                        ok=motion <= limit and outside <= limit,
                        springs=int((solved[a] | solved[b]).sum()))
            self.last_local.append(dict(info, **{"global": False}))
            host.notify("relax", result=r, role="local", region=inside, **info)
            if info["ok"]:
                # the step's next round starts from these rings, or fewer if they were plenty
                self._start_rings = (rings if grown else
                                     max(self.local_rings, int(round(rings / self.local_growth))))
                return inside
            rings = max(rings + 1, int(round(rings * self.local_growth)))
            grown += 1
