"""Slower evaporation in narrow cracks (moisture.crack_boundary_layer), measured: one run per
boundary layer l [cm] of a diffusion scene, printing onset, broken springs, water lost and
how much of the crack walls' area evaporates (docs/moisture.md, 'Narrow cracks').

    python demos/narrow_cracks.py layer tiny 0 2 0.5
    python demos/narrow_cracks.py dish tiny 0 2
"""
import sys
import time

import taichi as ti

from tacrack.scenes import get_scene, with_changes
from tacrack.simulation import Simulation


def main(argv):
    if len(argv) < 3:
        sys.exit(__doc__)
    scene, preset = argv[0], argv[1]
    ti.init(arch=ti.cpu, default_fp=ti.f64, log_level=ti.WARN, offline_cache=True)
    for ell in (float(v) for v in argv[2:]):
        cfg = with_changes(get_scene(scene, preset), **{"moisture.crack_boundary_layer": ell})
        sim = Simulation(cfg)
        if sim.moisture is None:
            sys.exit(f"{scene} does not use drying.model = 'diffusion'")
        w0 = sim.moisture.water()
        t0 = time.perf_counter()
        res = sim.run()
        st, mst = sim.state, sim.moisture
        mask = (st.face_intact_tets == 1) & sim.model.face_dries
        wall = mask & (sim.lattice.face_tet_count == 2)
        wall_area = mst.face_area[wall].sum()
        wall_evap = mst.evaporating_area() - mst.face_area[mask & ~wall].sum()
        last = res.frames[-1]
        print(f"{scene}/{preset} l = {ell:g} cm: {time.perf_counter() - t0:.1f} s, first break "
              f"{res.first_break_h:.2f} h, broken {last.broken_springs}, water lost "
              f"{100 * (w0 - mst.water()) / w0:.1f} %, crack walls {wall_area:.2f} cm^2 "
              f"evaporating as {wall_evap:.2f} cm^2", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
