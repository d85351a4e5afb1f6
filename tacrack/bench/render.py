"""Renderer benchmark: frames/s at 1280x720 for the default cube's surface and a 200k-triangle sphere.

Run: ``python -m tacrack.bench render`` (or ``python -m tacrack.bench.render``).
Times render_mesh only (image array in memory); PNG/MP4 encoding is excluded.
"""
from __future__ import annotations

import argparse
import time

import numpy as np


def uv_sphere(radius: float, n_lat: int, n_lon: int, centre=(0.0, 0.0, 0.0)):
    """Closed UV sphere with 2 * n_lon * (n_lat - 1) triangles, outward oriented."""
    theta = np.linspace(0.0, np.pi, n_lat + 1)[1:-1]
    phi = np.linspace(0.0, 2 * np.pi, n_lon, endpoint=False)
    T, P = np.meshgrid(theta, phi, indexing="ij")
    ring = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    verts = np.concatenate([[[0, 0, 1]], ring, [[0, 0, -1]]]) * radius + np.asarray(centre)
    tris = []
    j = np.arange(n_lon)
    j1 = (j + 1) % n_lon
    tris.append(np.stack([np.zeros(n_lon, int), 1 + j, 1 + j1], 1))
    for i in range(n_lat - 2):
        a, b = 1 + i * n_lon + j, 1 + i * n_lon + j1
        c, d = a + n_lon, b + n_lon
        tris += [np.stack([a, c, d], 1), np.stack([a, d, b], 1)]
    last = len(verts) - 1
    base = 1 + (n_lat - 2) * n_lon
    tris.append(np.stack([np.full(n_lon, last), base + j1, base + j], 1))
    return verts, np.concatenate(tris).astype(np.int32)


def _time(fn, frames: int) -> tuple[float, float]:
    """(frames/s by wall clock, CPU seconds per frame summed over threads).
    The CPU figure tells a busy machine apart: on 2 free cores wall < CPU."""
    fn()  # warm-up: compiles the kernels (or loads them from the offline cache)
    fn()
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(frames):
        fn()
    return frames / (time.perf_counter() - t0), (time.process_time() - c0) / frames


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m tacrack.bench render", description=__doc__)
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--ssaa", type=int, default=2)
    parser.add_argument("--frames", type=int, default=10)
    parser.add_argument("--cube-cells", type=int, default=48,
                        help="cells per side of the 4 cm cube (48 -> 27,648 surface triangles)")
    parser.add_argument("--sphere-triangles", type=int, default=200_000)
    args = parser.parse_args(argv)

    import taichi as ti
    ti.init(arch=ti.cpu, offline_cache=True, log_level=ti.WARN)
    from render import Camera, Ground, render_mesh
    from tacrack.physics.lattice import build_box
    from tacrack.surface import merge_meshes, surface_mesh, table_mesh

    n = args.cube_cells
    lattice = build_box((4.0, 4.0, 4.0), 4.0 / n, density=1.27)
    alive = np.ones(lattice.spring_count, bool)
    dry = np.clip(lattice.node_position[lattice.spring_nodes].mean(axis=1)[:, 2] / 4.0, 0, 1)
    body = surface_mesh(lattice, lattice.node_position, alive, dry)
    table = table_mesh(-6.0, 10.0, -6.0, 10.0, 0.0, top=False)
    ground = Ground(0.0, -6.0, 10.0, -6.0, 10.0)
    cube = merge_meshes(body, table)
    cam = Camera.framing((0, 0, 0), (4, 4, 4), width=args.width, height=args.height)

    n_lon = int(round(np.sqrt(args.sphere_triangles)))
    n_lat = int(round(args.sphere_triangles / (2 * n_lon))) + 1
    sv, st = uv_sphere(2.0, n_lat, n_lon, centre=(2.0, 2.0, 2.0))
    sc = np.tile([0.8, 0.72, 0.6], (len(st), 1))
    sphere = merge_meshes(body.__class__(sv, st, sc, np.zeros(len(st), np.int8),
                                         np.ones(len(st)), np.full(len(sv), -1)), table)

    results = {}
    for name, mesh in (("cube", cube), ("sphere", sphere)):
        def frame(mesh=mesh):
            render_mesh(mesh.vertices, mesh.triangles, mesh.face_color, cam, ssaa=args.ssaa,
                        ground=ground)
        fps, cpu = _time(frame, args.frames)
        results[name] = {"triangles": int(len(mesh.triangles)), "fps": fps, "cpu_s_per_frame": cpu}
        print(f"{name:6s} {len(mesh.triangles):8d} triangles  {args.width}x{args.height} "
              f"ssaa={args.ssaa}: {fps:6.2f} frames/s  ({1000 / fps:6.1f} ms/frame wall, "
              f"{1000 * cpu:6.1f} ms CPU)")
    return results


if __name__ == "__main__":
    main()
