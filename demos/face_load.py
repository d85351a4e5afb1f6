"""How close a drying cube's faces come to their strength when nothing breaks (docs/fracture.md,
"The cube's top face ends at its strength"): the cube dried with every spring's critical stretch
raised by RAISE (so that none breaks, and nothing else changes: C enters only the thresholds),
and every few hours, over each face's springs more than --inset cm from its edges, the
criterion the solver breaks by (the spring's own stretch, its gauge's, or its band's) over the
threshold the spring would have had: the median, the 99th percentile and the largest. A face
whose median ends within a fraction of a percent of 1 cracks where and when its weak springs
and the lattice's smallest errors decide, so its crack statistics at a given hour cannot be
expected to converge under refinement faster than those errors shrink.

    python demos/face_load.py [--cells N] [--hours 11,13,...] [--inset CM] [KEY=VALUE ...]

KEY=VALUE change scene fields of the default cube (e.g. drying.skin_depth=0.2
drying.threshold_scaling=gauge drying.gauge_fit=exact drying.gauge_band=0.2). The threshold's
spread is kept: a spring's threshold is 1 + (C - 1) (1 + xi) g (xi its draw, g the scaling's
gain), so the raised one is that plus RAISE (1 + xi) g, which is taken off again.
"""
from __future__ import annotations

import argparse
import math
import sys

import numpy as np
from crack_study import _value  # demos/: a KEY=VALUE argument's value, as crack_study reads it

RAISE = 10.0
"""added to clay.elongation_offset (C at every A): no spring reaches a stretch of 11"""


def face_masks(x_rest, spring_nodes, inset: float):
    """(name, (S,) bool) for the top face and the four sides: springs with both ends on the
    face whose middles lie more than ``inset`` from the face's edges."""
    lo, hi = x_rest.min(0), x_rest.max(0)
    a, b = x_rest[spring_nodes[:, 0]], x_rest[spring_nodes[:, 1]]
    mid = 0.5 * (a + b)
    tol = 1e-9 * float(np.max(hi - lo))
    out = []
    for name, ax, v in (("top", 2, hi[2]), ("x-", 0, lo[0]), ("x+", 0, hi[0]),
                        ("y-", 1, lo[1]), ("y+", 1, hi[1])):
        on = (np.abs(a[:, ax] - v) < tol) & (np.abs(b[:, ax] - v) < tol)
        inner = np.ones(len(mid), dtype=bool)
        for other in range(3):
            if other != ax:
                inner &= (mid[:, other] - lo[other] > inset) & (hi[other] - mid[:, other] > inset)
        out.append((name, on & inner))
    return out


def raised(cfg):
    """``cfg`` with every spring's critical stretch C raised by ``RAISE``."""
    from tacrack.scenes import with_changes
    return with_changes(cfg, **{"clay.elongation_offset": cfg.clay.elongation_offset + RAISE})


def load_over_strength(sim):
    """(S,) each spring's criterion over the threshold it would have without the raise, at
    the positions now (a run of ``raised(cfg)``): its threshold is 1 + (C - 1) (1 + xi) g,
    raised by RAISE (1 + xi) g."""
    model = sim.model
    sim.mech.geometry()
    thr = sim.state.dev["spring_threshold"].to_numpy()
    return sim.mech.ratio() * thr / (thr - RAISE * (1.0 + model.spring_spread) * model.threshold_gain)


def _common_step(hours) -> float:
    """The longest frame interval whose multiples hit every hour asked for (to 1e-3 h)."""
    return math.gcd(*(round(t * 1000) for t in hours)) / 1000.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cells", type=int, default=24, help="cells a side (default 24)")
    ap.add_argument("--hours", default="11,13,15,17,19,21,25",
                    help="hours to read, comma-separated (default 11,13,15,17,19,21,25)")
    ap.add_argument("--inset", type=float, default=0.5,
                    help="leave out springs this close to a face's edges [cm] (default 0.5)")
    ap.add_argument("changes", nargs="*", metavar="KEY=VALUE")
    args = ap.parse_intermixed_args(argv)
    if any("=" not in c for c in args.changes):
        ap.error("changes are KEY=VALUE, e.g. drying.skin_depth=0.2")
    try:
        hours = sorted({round(float(v), 6) for v in args.hours.split(",")})
    except ValueError:
        ap.error(f"--hours must be numbers separated by commas, got {args.hours!r}")
    if args.cells < 2 or not hours or hours[0] <= 0 or args.inset < 0:
        ap.error("--cells must be at least 2, --hours positive, --inset not negative")
    extra = {k: _value(v) for k, v in (c.split("=", 1) for c in args.changes)}

    import taichi as ti
    ti.init(arch=ti.cpu, default_fp=ti.f64, log_level=ti.WARN)
    from tacrack.config import ConfigError
    from tacrack.scenes import get_scene, with_changes
    from tacrack.simulation import Simulation
    try:
        cfg = with_changes(get_scene("cube", "default"), **extra)
        if cfg.drying.threshold_scaling == "cohesive":
            raise ConfigError("the cohesive threshold softens springs on their way to breaking; "
                              "this diagnostic reads the load of unbroken, unsoftened springs")
        step = cfg.solver.drying_step_h
        off = [t for t in hours if abs(t / step - round(t / step)) > 1e-6]
        if off:  # the run's clock visits only multiples of its step
            raise ConfigError(f"--hours must be multiples of the drying step ({step:g} h), "
                              f"got {', '.join(f'{t:g}' for t in off)}")
        cfg = raised(with_changes(cfg, cell_size=cfg.size[0] / args.cells, hours=hours[-1],
                                  frame_every_h=_common_step(hours)))
    except (ConfigError, ValueError, TypeError) as exc:
        print(f"face_load: {exc}", file=sys.stderr)
        return 2
    sim = Simulation(cfg)
    model = sim.model
    masks = face_masks(model.x_rest, sim.lattice.spring_nodes, args.inset)
    print(f"cube {args.cells}^3 (h = {cfg.cell_size:.4f} cm), {sim.lattice.spring_count} springs; "
          f"criterion over strength, springs > {args.inset:g} cm from the edges: "
          "median / 99th percentile / largest")
    print("hour  " + "  ".join(f"{name:^23s}" for name, _ in masks))

    def read(frame):
        t = round(sim.t, 6)
        if t not in hours:
            return
        load = load_over_strength(sim)
        cells = []
        for _, m in masks:
            q = load[m]
            cells.append(f"{np.median(q):.4f}/{np.percentile(q, 99):.4f}/{q.max():.4f}"
                         if len(q) else f"{'-':^23s}")
        print(f"{t:5.2f} " + "  ".join(cells), flush=True)

    sim.run(on_frame=read)
    if sim.state.spring_broken.any():  # RAISE too small for this scene
        print("face_load: springs broke although C was raised; the figures above are not the "
              "unbroken body's", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
