"""A break relaxation (or a check) whose break round changed nothing the spring geometry
reads but the dead springs starts from the geometry as it stands (``Simulation.
take_kept_geometry``, ``QuasiStatic.relax``): no pass over every spring. Reference: the
geometry pass itself. With ``static.CHECK_KEPT_GEOMETRY`` every such start recomputes the
geometry and requires the kept values bit for bit, through runs with breaks, checks, pieces
frozen without support and a piece that falls; and a whole run is the same bit for bit with
the shortcut and without it."""
import numpy as np
import pytest

import tacrack.solvers.static as S
from tacrack.scenes import get_scene, with_changes
from tacrack.simulation import Simulation
from tacrack.solvers.newton import NewtonPCG

LOOSE = {"solver.fracture": "local", "solver.local_radius": 1, "solver.drying_step_h": 0.25,
         "solver.preconditioner": "multigrid", "solver.multigrid_cycle": "additive",
         "solver.break_reduction": 0.1}


def _cube(changes: dict):
    cfg = get_scene("cube", "default")
    return with_changes(cfg, cell_size=cfg.size[0] / 12, hours=16.0, **changes)


def _run(cfg, monkeypatch, *, check: bool, keep: bool = True):
    """(simulation, how many relaxations started from the kept geometry)."""
    counted = []
    monkeypatch.setattr(S, "CHECK_KEPT_GEOMETRY", check)
    solve = NewtonPCG.solve

    def counting(self, *args, geometry_current=False, **kw):
        counted.append(geometry_current)
        return solve(self, *args, geometry_current=geometry_current, **kw)

    monkeypatch.setattr(NewtonPCG, "solve", counting)
    if not keep:
        monkeypatch.setattr(Simulation, "take_kept_geometry", lambda self: False)
    sim = Simulation(cfg)
    sim.run()
    return sim, sum(counted)


@pytest.mark.parametrize("changes", [LOOSE, {}], ids=["local-loose", "sequential"])
def test_the_kept_geometry_is_the_geometry_pass(changes, monkeypatch):
    """The 12-cube to 16 h: the loose local setting (break relaxations and checks) and the
    cube's default (sequential breaking, multigrid); every kept start checked."""
    sim, kept = _run(_cube(changes), monkeypatch, check=True)
    assert len(sim.result.breaks) > 20
    assert kept >= len(sim.result.breaks) // 2  # most break relaxations took the shortcut


def test_a_falling_piece_is_not_kept(monkeypatch):
    """The tiny plate with its overhang cut off at 1 h (as tests/test_film.py): the piece
    falls, so the next relaxation passes over every spring; the check holds through."""
    monkeypatch.setattr(S, "CHECK_KEPT_GEOMETRY", True)
    cfg = with_changes(get_scene("plate", "tiny"), hours=3.0, frame_every_h=1.0)
    sim = Simulation(cfg)
    sim.run(hours=1.0)
    x, ends = sim.model.x_rest, sim.lattice.spring_nodes
    cut_x = cfg.support.table_x_max + 0.5 * cfg.cell_size
    across = (x[ends[:, 0], 0] < cut_x) != (x[ends[:, 1], 0] < cut_x)
    sim.break_springs(np.nonzero(across & sim.state.spring_alive)[0])
    assert len(sim.result.falls) == 1
    assert not sim.geometry_kept
    sim.run()


def test_the_same_run_bit_for_bit_without_the_shortcut(monkeypatch):
    kept_sim, kept = _run(_cube(LOOSE), monkeypatch, check=False)
    monkeypatch.undo()
    full_sim, none = _run(_cube(LOOSE), monkeypatch, check=False, keep=False)
    assert kept > 0 and none == 0
    assert [f.broken_springs for f in kept_sim.result.frames] == [
        f.broken_springs for f in full_sim.result.frames]
    assert [(f.relax_iterations, f.cg_iterations, f.elastic_energy)
            for f in kept_sim.result.frames] == [
        (f.relax_iterations, f.cg_iterations, f.elastic_energy) for f in full_sim.result.frames]
    for name in ("x", "spring_alive", "spring_rest", "spring_k"):
        assert np.array_equal(kept_sim.state.pull(name), full_sim.state.pull(name))


def test_the_check_sees_a_stale_geometry(monkeypatch):
    """Negative control: dead springs left with their old geometry fail the check."""
    from tacrack.solvers.ops import Mechanics
    monkeypatch.setattr(Mechanics, "clear_springs", lambda self, springs: None)
    with pytest.raises(AssertionError, match="kept spring_"):
        _run(_cube(LOOSE), monkeypatch, check=True)
