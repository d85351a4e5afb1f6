"""Why the diffusion model does not crack the cube's faces (docs/fracture.md, "The paper's
features with the diffusion model"): the moisture of the drying 4 cm cube alone (no
mechanics), every 5 h, at the top face's centre, a side face's centre, the foot of that side
and the cube's centre, and the most a spring at the top face's centre could be stretched by
the moisture's spread.

    python demos/cube_moisture.py [--cells N] [--hours H] [KEY=VALUE ...]

KEY=VALUE change scene fields (e.g. the diffusivity pinned by the cube's onset:
moisture.diffusivity_wet=1.05e-5 moisture.diffusivity_decay=0
moisture.evaporation_rate=3.8589e-6).

A face spring of moisture w_s breaks when its length over its natural length L0 A(w_s)
passes C(A(w_s)) (1 + xi), xi down to -spread for the weakest. Away from the glued foot
(which the table holds at its original length: where the cracks start), the clay under a
face is no wetter than the cube's centre (w_c), so it holds the face at most at the length
of clay shrunk by A(w_c): the stretch the moisture's spread can put on a face spring is
about A(w_c) / A(w_s) at most (an estimate, not a proof: the body's length lies between the
skin's and the core's, so real face springs stay below it). ``best`` prints it over the
threshold of a spring at the top face's centre (w_s read there), ``weakest`` over the
weakest one's: below 1, the face's middle cannot crack. Edges dry from two faces and corners
from three, so they crack first: this estimate is not about them.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np
from crack_study import _value  # demos/: a KEY=VALUE argument's value, as crack_study reads it


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cells", type=int, default=24, help="cells a side (default 24)")
    ap.add_argument("--hours", type=float, default=60.0, help="drying hours (default 60)")
    ap.add_argument("--step", type=float, default=0.25, help="moisture step [h] (default 0.25)")
    ap.add_argument("changes", nargs="*", metavar="KEY=VALUE")
    args = ap.parse_intermixed_args(argv)
    if any("=" not in c for c in args.changes):
        ap.error("changes are KEY=VALUE, e.g. moisture.diffusivity_decay=0")
    extra = {k: _value(v) for k, v in (c.split("=", 1) for c in args.changes)}
    if args.cells < 2 or args.hours <= 0 or args.step <= 0:
        ap.error("--cells must be at least 2, --hours and --step positive")

    import taichi as ti
    ti.init(arch=ti.cpu, default_fp=ti.f64, log_level=ti.WARN)
    from tacrack.config import ConfigError
    from tacrack.physics.moisture import shrink_ratio
    from tacrack.scenes import get_scene, with_changes
    from tacrack.simulation import Simulation
    try:
        cfg = with_changes(get_scene("cube", "default"), **{"drying.model": "diffusion", **extra})
        cfg = with_changes(cfg, cell_size=cfg.size[0] / args.cells)
    except (ConfigError, ValueError, TypeError) as exc:
        print(f"cube_moisture: {exc}", file=sys.stderr)
        return 2
    sim = Simulation(cfg)
    field, clay = sim.moisture, cfg.clay
    x, h = sim.model.x_rest, cfg.cell_size
    lo, hi = x.min(axis=0), x.max(axis=0)
    c = 0.5 * (lo + hi)
    near = lambda ax, v: np.abs(x[:, ax] - v) < 0.51 * h
    at = lambda ax, v: np.abs(x[:, ax] - v) < 1e-9 * h
    points = {"top": at(2, hi[2]) & near(0, c[0]) & near(1, c[1]),
              "side": at(0, hi[0]) & near(1, c[1]) & near(2, c[2]),
              "foot": at(0, hi[0]) & near(1, c[1]) & at(2, lo[2])}
    centre = int(np.argmin(((x - c) ** 2).sum(axis=1)))
    p = field.params
    spread = cfg.drying.threshold_spread
    print(f"cube {cfg.size[0]:g} cm, {args.cells} cells a side, D_wet {p.diffusivity_wet:g} cm^2/s, beta "
          f"{p.diffusivity_decay:g}, E {p.evaporation_rate:g} cm/s, {cfg.moisture.shrinkage_curve} "
          f"shrinkage curve; threshold spread {spread:g}")
    print("    t   w_top  w_side  w_foot  w_centre  centre-top  best  weakest")
    worst = 0.0
    steps = int(round(args.hours / args.step))
    for k in range(1, steps + 1):
        field.step(args.step * 3600.0)
        t = k * args.step
        if abs(t / 5.0 - round(t / 5.0)) > 1e-9 and k != steps:
            continue
        w = field.to_numpy()
        ws = {name: float(w[m].mean()) for name, m in points.items()}
        wc = float(w[centre])
        curve = cfg.moisture.shrinkage_curve
        a_s, a_c = (float(shrink_ratio(v, clay, curve)) for v in (ws["top"], wc))
        cap = float(clay.critical_elongation(a_s))
        best = (a_c / a_s) / cap
        weakest = (a_c / a_s) / (1.0 + (cap - 1.0) * (1.0 - spread))
        worst = max(worst, weakest)
        print(f"{t:5.1f} h  {ws['top']:6.3f}  {ws['side']:6.3f}  {ws['foot']:6.3f}  {wc:8.3f}  "
              f"{wc - ws['top']:10.3f}  {best:.3f}  {weakest:.3f}")
    verdict = ("its weakest springs can break" if worst > 1 else
               "no spring there can break (edges and corners dry faster: read them apart)")
    print(f"largest estimate over the weakest threshold at the top face's centre: {worst:.3f} "
          f"({verdict})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
