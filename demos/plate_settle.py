"""The wet plate settled under gravity at 0 h, against the cell size: its tip sag, how many tets
turn inside out and the smallest tet volume over its rest volume (docs/fracture.md, "A spring
that stiffened while compressed": the plate's wet bending does not converge, since springs
alone have no volume term, MODEL.md section 9; with ``clay.volume_stiffness=1`` it does: "A
volume term").

    python demos/plate_settle.py H [H ...] [KEY=VALUE ...]

e.g. ``python demos/plate_settle.py 0.25 0.125 0.0833333333333333 0.0625
[clay.volume_stiffness=1]``; changes as in
``crack_study`` (e.g. ``size=[4.5,2,1]``). The settle may take up to 400 Newton iterations.
"""
from __future__ import annotations

import argparse
import sys
import time

from crack_study import _value  # demos/: a KEY=VALUE argument's value, as crack_study reads it


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("args", nargs="+", metavar="H | KEY=VALUE",
                    help="cell sizes [cm] and scene changes")
    args = ap.parse_args(argv)
    sizes, extra = [], {}
    for a in args.args:
        if "=" in a:
            k, v = a.split("=", 1)
            extra[k] = _value(v)
            continue
        try:
            h = float(a)
        except ValueError:
            ap.error(f"{a!r} is neither a cell size nor KEY=VALUE")
        if not h > 0:
            ap.error(f"cell size must be positive, got {a}")
        sizes.append(h)
    if not sizes:
        ap.error("give at least one cell size")

    import taichi as ti
    ti.init(arch=ti.cpu, default_fp=ti.f64, log_level=ti.WARN)
    from tacrack.config import ConfigError
    from tacrack.physics.lattice import tet_signed_volume
    from tacrack.scenes import get_scene, with_changes
    from tacrack.simulation import Simulation
    for h in sizes:
        try:
            cfg = with_changes(get_scene("plate", "default"), hours=0.0, cell_size=h,
                               **{"solver.max_newton": 400, **extra})
        except (ConfigError, ValueError, TypeError, KeyError) as exc:
            print(f"plate_settle: {exc}", file=sys.stderr)
            return 2
        t0 = time.time()
        sim = Simulation(cfg)
        sim.run()
        lat = sim.lattice
        ratio = (tet_signed_volume(sim.state.pull("x"), lat.tet_nodes)
                 / tet_signed_volume(sim.model.x_rest, lat.tet_nodes))
        print(f"h {h:g} cm: tip sag {sim.result.frames[0].tip_sag_cm:.3f} cm, inverted tets "
              f"{int((ratio < 0).sum())} of {len(ratio)}, smallest volume ratio {ratio.min():.3f}, "
              f"{time.time() - t0:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
