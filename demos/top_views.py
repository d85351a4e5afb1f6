"""The README's view from above of the dish and the layer (docs/img/dish_top.png).

    python demos/top_views.py DISH_RUN LAYER_RUN [OUT.png]

DISH_RUN and LAYER_RUN are the folders of `python -m tacrack.demo dish --no-video --out
DISH_RUN` and `python -m tacrack.demo layer --no-video --out LAYER_RUN`; the dish is shown at
14.5, 16.5 and 25 h, the layer at 20.5 h (the last snapshot at or before each hour).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) < 2 or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    import taichi as ti
    ti.init(arch=ti.cpu, default_fp=ti.f64, log_level=ti.WARN)
    import imageio.v3 as iio
    from tacrack.animate import RunRenderer, list_snapshots
    dish, layer = Path(argv[0]), Path(argv[1])
    out = Path(argv[2]) if len(argv) > 2 else Path("docs/img/dish_top.png")
    tiles = []
    for folder, name, hours in ((dish, "dish", (14.5, 16.5, 25.0)), (layer, "layer", (20.5,))):
        rr = RunRenderer(folder, width=480, height=360, azimuth_deg=-90, elevation_deg=85)
        snaps = list_snapshots(folder)
        for hour in hours:
            snap = [s for s in snaps if s.time_h <= hour + 1e-9][-1]
            tiles.append(rr.render(snap.path, label=f"{name}, {snap.time_h:.1f} h"))
    gap = np.full((360, 10, 3), 255, dtype=np.uint8)
    row = [tiles[0]]
    for t in tiles[1:]:
        row += [gap, t]
    iio.imwrite(out, np.concatenate(row, axis=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
