"""Calibrate the moisture model on the paper's own measurement (issue 8, deliverable 2,
moisture half; docs/moisture.md records what this prints).

The paper's A(t) is the length ratio of a 10 x 2 x 0.4 cm plate drying on a table
(base sealed). Our estimate of the simulated plate's length ratio: the
volume-weighted (lumped nodal) mean of A(w) = 0.89 + 0.11 clip(w, 0, 1) over the
plate (for a free plate whose sections stay plane, the length ratio is the
mean of the free shrinkage over its volume if the stiffness were uniform). The
fit runs on a quarter of the plate, 5 x 1 x 0.4 cm with the two symmetry planes
x = 0 and y = 0 sealed, which by symmetry holds the whole plate's moisture (``check``
shows it to 4e-14): it evaporates from the top, the long side (y = 1) and the end
(x = 5); of the whole plate's 29.6 cm^2 of drying surface 9.6 cm^2 are its sides,
so lateral faces do matter (the mid-length section alone misses the ends).
``check`` also runs the whole plate (the symmetry reduction) and the plate's
mid-length cross-section (no ends: an infinitely long plate) for comparison.

    python demos/calibrate_moisture.py            # check the defaults of MoistureParams
    python demos/calibrate_moisture.py --fit      # refit beta and E (D_wet fixed)
    python demos/calibrate_moisture.py --scan     # how well A(t) pins D: refit E per D law
    python demos/calibrate_moisture.py --cost     # seconds per moisture step, 24^3 cube
    python demos/calibrate_moisture.py --scan --curve paper --law 3e-6,0   # the paper's curve

RMS over 0-25 h samples every 0.1 h (251 values, t = 0 included), A_paper =
PAPER_CLAY.shrink_ratio (the cubic clamped at 0.89 from 21.03 h).
"""
import argparse
import dataclasses
import time

import numpy as np
import taichi as ti

HOURS = 25.0
SAMPLE_H = 0.1


def paper_curve(t_h):
    from tacrack.physics.material import PAPER_CLAY
    return PAPER_CLAY.shrink_ratio(t_h)


def convex_bound(dt_h=SAMPLE_H, hours=HOURS, iters=40000):
    """Smallest RMS any curve with A(0) = 1 and a non-increasing shrink rate (convex
    A(t)) can reach against the paper's A(t): the floor for a model whose drying rate
    never rises and whose shrinkage is linear in the water lost (accelerated projected
    gradient on the slope increments)."""
    t = np.arange(0.0, hours + 1e-9, dt_h)
    y = paper_curve(t) - 1.0
    n = len(t)
    m = n - 1
    # A_k = 1 + dt sum_{j<k} s_j; s_j = s_0 + sum_{1<=i<=j} d_i with d_i >= 0
    lower = np.tril(np.ones((n, m)), -1) * dt_h
    slopes = np.tril(np.ones((m, m)))
    g = lower @ slopes
    lip = np.linalg.norm(g, 2) ** 2
    v = np.zeros(m)
    v[0] = -0.11 / 21.0
    z, tk = v.copy(), 1.0
    for _ in range(iters):
        vn = z - g.T @ (g @ z - y) / lip
        vn[1:] = np.maximum(vn[1:], 0.0)
        tn = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * tk * tk))
        z = vn + (tk - 1.0) / tn * (vn - v)
        v, tk = vn, tn
    return float(np.sqrt(np.mean((g @ v - y) ** 2)))


def plate_lattice(h, body="quarter"):
    """(lattice, evaporating-face mask) of the plate: ``quarter`` (the fitted body: a
    quarter with its symmetry planes sealed), ``whole``, or ``section`` (the mid-length
    cross-section, one cell long, half the width)."""
    from tacrack.physics.lattice import build_box
    from tacrack.physics.material import PAPER_CLAY
    from tacrack.physics.moisture import exposed_face_mask, plane_face_mask
    if body == "whole":
        lat = build_box((10.0, 2.0, 0.4), h, density=PAPER_CLAY.density)
        sealed = plane_face_mask(lat, 2, 0.0)
    elif body == "quarter":
        lat = build_box((5.0, 1.0, 0.4), h, density=PAPER_CLAY.density)
        sealed = plane_face_mask(lat, 2, 0.0) | plane_face_mask(lat, 1, 0.0) | plane_face_mask(lat, 0, 0.0)
    elif body == "section":
        lat = build_box((h, 1.0, 0.4), h, density=PAPER_CLAY.density)
        sealed = (plane_face_mask(lat, 2, 0.0) | plane_face_mask(lat, 1, 0.0)
                  | plane_face_mask(lat, 0, 0.0) | plane_face_mask(lat, 0, h))
    else:
        raise ValueError(f"unknown body {body!r}")
    return lat, exposed_face_mask(lat, sealed=sealed)


def simulate(params, h, dt_h=SAMPLE_H, body="quarter"):
    """Mean shrink ratio at every sample time, plus the run's bookkeeping."""
    from tacrack.physics.moisture import MoistureField
    lat, evap = plate_lattice(h, body)
    field = MoistureField(lat, params)
    field.set_evaporating_faces(evap)
    w0 = field.water()
    per_sample = int(round(SAMPLE_H / dt_h))
    steps = int(round(HOURS / dt_h))
    from tacrack.physics.material import PAPER_CLAY
    from tacrack.physics.moisture import shrink_ratio

    def stiff_mean():
        ratio = shrink_ratio(field.to_numpy(), PAPER_CLAY, params.shrinkage_curve)
        k = field.node_volume * PAPER_CLAY.stiffness(ratio)
        return float(k @ ratio / k.sum())
    a = [field.mean_shrink_ratio()]
    a_k = [stiff_mean()]
    picard = cg = 0
    t0 = time.perf_counter()
    top = lat.node_position[:, 2] > 0.4 - 1e-9
    t_wc = None
    for k in range(1, steps + 1):
        info = field.step(dt_h * 3600.0)
        picard += info["picard"]
        cg += info["cg"]
        if t_wc is None and field.to_numpy()[top].min() < params.critical_moisture:
            t_wc = k * dt_h
        if k % per_sample == 0:
            a.append(field.mean_shrink_ratio())
            a_k.append(stiff_mean())
    wall = time.perf_counter() - t0
    w = field.to_numpy()
    return np.array(a), {"wall_s": wall, "nodes": lat.node_count, "steps": steps,
                         "picard": picard, "cg": cg, "w_mean": float(np.dot(field.node_volume, w) / field.node_volume.sum()),
                         "w_min": float(w.min()), "w_max": float(w.max()),
                         "surface_below_wcrit_h": t_wc,
                         "balance": (w0 - field.water()) - field.evaporated,
                         "area": field.evaporating_area(), "stiffness_weighted": np.array(a_k)}


def rms(a):
    t = np.arange(0.0, HOURS + 1e-9, SAMPLE_H)
    return float(np.sqrt(np.mean((a - paper_curve(t)) ** 2)))


def nelder_mead(f, x0, step, iters=120):
    n = len(x0)
    pts = [np.array(x0, float)] + [np.array(x0, float) + np.eye(n)[i] * step[i] for i in range(n)]
    vals = [f(x) for x in pts]
    for _ in range(iters):
        order = np.argsort(vals)
        pts, vals = [pts[i] for i in order], [vals[i] for i in order]
        if abs(vals[-1] - vals[0]) < 1e-9:
            break
        c = np.mean(pts[:-1], axis=0)
        xr = c + (c - pts[-1])
        fr = f(xr)
        if fr < vals[0]:
            xe = c + 2 * (c - pts[-1])
            fe = f(xe)
            pts[-1], vals[-1] = (xe, fe) if fe < fr else (xr, fr)
        elif fr < vals[-2]:
            pts[-1], vals[-1] = xr, fr
        else:
            xc = c + 0.5 * (pts[-1] - c)
            fc = f(xc)
            if fc < vals[-1]:
                pts[-1], vals[-1] = xc, fc
            else:
                for i in range(1, n + 1):
                    pts[i] = pts[0] + 0.5 * (pts[i] - pts[0])
                    vals[i] = f(pts[i])
    i = int(np.argmin(vals))
    return pts[i], vals[i]


def fit(base, h=0.1):
    """Fit beta and E (D_wet, w_crit, w_res fixed) on the quarter plate at cell h."""
    def f(x):
        if x[0] < 0 or x[1] <= 0:
            return 1.0
        p = dataclasses.replace(base, diffusivity_decay=float(x[0]), evaporation_rate=float(x[1]) * 1e-6)
        return rms(simulate(p, h)[0])
    x, v = nelder_mead(f, [base.diffusivity_decay, base.evaporation_rate * 1e6], [0.5, 0.2])
    return dataclasses.replace(base, diffusivity_decay=round(float(x[0]), 2),
                               evaporation_rate=round(float(x[1]), 3) * 1e-6), v


SCAN_LAWS = [(1e-4, 0.0), (1e-4, 1.3), (1e-4, 2.3), (1e-4, 3.0), (1e-4, 4.0),
             (5e-5, 0.0), (3e-5, 0.0), (2e-5, 0.0), (1e-5, 0.0)]


def scan(base, h=0.2, laws=SCAN_LAWS):
    """For several diffusivity laws, refit E alone (golden section) on the quarter plate
    at cell h and print the RMS: which D laws the plate's A(t) can tell apart."""
    print(f"scan: E refitted per law, quarter plate h = {h}, shrinkage curve {base.shrinkage_curve}")
    print(f"{'D_wet':>8s} {'beta':>5s} {'D(0)':>8s} {'E':>9s} {'RMS':>8s}")
    for d_wet, beta in laws:
        law = dataclasses.replace(base, diffusivity_wet=d_wet, diffusivity_decay=beta)

        def f(e):
            return rms(simulate(dataclasses.replace(law, evaporation_rate=e * 1e-6), h)[0])
        lo, hi = 3.0, 5.0
        g = 0.5 * (np.sqrt(5.0) - 1.0)
        a, b = hi - g * (hi - lo), lo + g * (hi - lo)
        fa, fb = f(a), f(b)
        for _ in range(14):
            if fa < fb:
                hi, b, fb = b, a, fa
                a = hi - g * (hi - lo)
                fa = f(a)
            else:
                lo, a, fa = a, b, fb
                b = lo + g * (hi - lo)
                fb = f(b)
        e, v = (a, fa) if fa < fb else (b, fb)
        print(f"{d_wet:8.2e} {beta:5.2f} {float(law.diffusivity(0.0)):8.2e} {e * 1e-6:9.4e} {v:8.5f}",
              flush=True)


def check(params):
    print(f"params: D_wet = {params.diffusivity_wet:.3g} cm^2/s, beta = {params.diffusivity_decay:g} "
          f"(D(0) = {float(params.diffusivity(0.0)):.3g}, D(w_res) = {float(params.diffusivity(params.residual_moisture)):.3g}), "
          f"E = {params.evaporation_rate:.4g} cm/s, w_crit = {params.critical_moisture:g}, "
          f"w_res = {params.residual_moisture:g}")
    print(f"floor (best convex A(t), non-increasing shrink rate): RMS = {convex_bound():.5f}")
    t = np.arange(0.0, HOURS + 1e-9, SAMPLE_H)
    runs = [("quarter", 0.2, SAMPLE_H), ("quarter", 0.1, SAMPLE_H), ("quarter", 0.05, SAMPLE_H),
            ("quarter", 0.1, SAMPLE_H / 4), ("whole", 0.2, SAMPLE_H), ("section", 0.1, SAMPLE_H),
            ("section", 0.05, SAMPLE_H)]
    curves = {}
    print(f"{'body':8s} {'h':>6s} {'dt_h':>6s} {'nodes':>6s} {'RMS':>8s} {'max|err|':>8s} "
          f"{'A(10h)':>7s} {'A(21h)':>7s} {'w_mean25':>8s} {'w_surf<wc':>9s} {'balance':>9s} {'wall_s':>7s}")
    for body, h, dt_h in runs:
        a, info = simulate(params, h, dt_h, body)
        curves[(body, h, dt_h)] = a
        if (body, h, dt_h) == ("quarter", 0.1, SAMPLE_H):
            stiff = info["stiffness_weighted"]
        err = a - paper_curve(t)
        twc = info["surface_below_wcrit_h"]
        print(f"{body:8s} {h:6.3f} {dt_h:6.3f} {info['nodes']:6d} {rms(a):8.5f} {np.abs(err).max():8.5f} "
              f"{a[100]:7.4f} {a[210]:7.4f} {info['w_mean']:8.4f} "
              f"{(f'{twc:.1f} h' if twc is not None else '-'):>9s} {info['balance']:9.1e} {info['wall_s']:7.2f}")
    ref = curves[("quarter", 0.05, SAMPLE_H)]
    for key in [("quarter", 0.2, SAMPLE_H), ("quarter", 0.1, SAMPLE_H), ("quarter", 0.1, SAMPLE_H / 4),
                ("whole", 0.2, SAMPLE_H), ("section", 0.1, SAMPLE_H)]:
        print(f"max |A - A(quarter, h=0.05)| over 0-25 h, {key[0]} h={key[1]} dt={key[2]:g} h: "
              f"{np.abs(curves[key] - ref).max():.2e}")
    print("max |A(whole, h=0.2) - A(quarter, h=0.2)|: "
          f"{np.abs(curves[('whole', 0.2, SAMPLE_H)] - curves[('quarter', 0.2, SAMPLE_H)]).max():.2e}")
    print("other estimate of the length (not fitted): K(A)-weighted mean of A (parallel fibres, "
          f"uniform strain), quarter h=0.1: RMS {rms(stiff):.5f}")
    print("A(t) every 2.5 h: paper / quarter h=0.1 / quarter h=0.05 / section h=0.1 / K-weighted h=0.1")
    for k in range(0, 251, 25):
        print(f"  {t[k]:5.1f} h  {float(paper_curve(t[k])):.4f}  {curves[('quarter', 0.1, SAMPLE_H)][k]:.4f}  "
              f"{curves[('quarter', 0.05, SAMPLE_H)][k]:.4f}  {curves[('section', 0.1, SAMPLE_H)][k]:.4f}  "
              f"{stiff[k]:.4f}")


def cost(params, n=24, size=4.0, steps=10):
    from tacrack.physics.lattice import build_box
    from tacrack.physics.material import PAPER_CLAY
    from tacrack.physics.moisture import MoistureField, exposed_face_mask, plane_face_mask
    lat = build_box((size, size, size), size / n, density=PAPER_CLAY.density)
    field = MoistureField(lat, params)
    field.set_evaporating_faces(exposed_face_mask(lat, sealed=plane_face_mask(lat, 2, 0.0)))
    field.step(60.0)  # compile
    print(f"cube {n}^3 ({size} cm): {lat.node_count} nodes, {lat.tet_count} tets")
    def timed(dt_h, label):
        t0 = time.perf_counter()
        infos = [field.step(dt_h * 3600.0) for _ in range(steps)]
        el = (time.perf_counter() - t0) / steps
        print(f"  {label}, dt = {dt_h:5.2f} h: {el * 1e3:7.1f} ms/step, Picard "
              f"{np.mean([i['picard'] for i in infos]):.1f}, CG {np.mean([i['cg'] for i in infos]):.0f} per step")
    for dt_h in (0.05, 0.1, 0.25, 1.0):
        field.set_moisture(1.0)
        timed(dt_h, "wet (t = 0)")
    field.set_moisture(1.0)
    t0 = time.perf_counter()
    for _ in range(48):
        field.step(0.25 * 3600.0)
    print(f"  0 -> 12 h in 48 steps of 0.25 h: {time.perf_counter() - t0:.2f} s")
    timed(0.25, "at 12 h")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fit", action="store_true", help="refit beta and E on the h = 0.1 quarter plate first")
    ap.add_argument("--cost", action="store_true", help="only time moisture steps on a 24^3 cube")
    ap.add_argument("--scan", action="store_true", help="only refit E for several D laws (h = 0.2 quarter)")
    from tacrack.physics.moisture import SHRINKAGE_CURVES
    ap.add_argument("--curve", choices=SHRINKAGE_CURVES, default="linear",
                    help="the shrinkage curve A(w) (moisture.shrinkage_curve): linear in the water "
                         "lost (default) or the paper's A(t) read against the water lost")
    ap.add_argument("--law", action="append", default=[], metavar="D_WET,BETA",
                    help="with --scan: scan these laws instead (repeatable), e.g. --law 1.05e-5,0")
    args = ap.parse_args(argv)
    laws = []
    for text in args.law:
        try:
            d_wet, beta = (float(v) for v in text.split(","))
        except ValueError:
            ap.error(f"--law {text!r}: expected D_WET,BETA, e.g. 1.05e-5,0")
        if not (d_wet > 0 and beta >= 0):
            ap.error(f"--law {text!r}: D_WET must be > 0 and BETA >= 0")
        laws.append((d_wet, beta))
    ti.init(arch=ti.cpu, default_fp=ti.f64, random_seed=0, offline_cache=True, log_level=ti.WARN)
    from tacrack.physics.moisture import MoistureParams
    params = MoistureParams(shrinkage_curve=args.curve)
    if args.cost:
        cost(params)
        return
    if args.scan:
        scan(params, laws=laws or SCAN_LAWS)
        return
    if args.fit:
        params, v = fit(params)
        print(f"fit (quarter plate, h = 0.1): beta = {params.diffusivity_decay}, "
              f"E = {params.evaporation_rate:.4g} cm/s, RMS {v:.5f} before rounding")
    check(params)


if __name__ == "__main__":
    main()
