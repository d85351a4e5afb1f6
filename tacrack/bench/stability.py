"""Stability of the time integrators: measured explicit limit against the predictions.

1. Stability map (tiny cube, 8^3 cubes, glued base, no gravity): from an equilibrium,
   a small random velocity, then ``steps`` undamped symplectic-Euler steps at
   dt = ratio * dt_crit, dt_crit = 2/omega_max from the Gershgorin bound
   (``dynamic.critical_step``). Diverged = kinetic energy grew by more than 1e8
   (or became non-finite). The measured limit is bisected between the last stable and
   the first divergent ratio. Predicted: 1 (Gershgorin, a lower bound of the true
   limit when every spring is in tension or at rest) and 2/omega_true, with
   omega_true^2 = the largest eigenvalue of M^-1 K (dense ``eigvalsh`` of the assembled
   tangent on the free degrees of freedom, also on a 4^3 lattice). States:
   wet (every spring K(1), at rest), dry (every spring K(0.89), at rest) and
   skin-dry (the cube's outer springs dried for 25 h, relaxed, no breaking: the state
   the drying run reaches, skin in tension and core in compression).
2. The same map with the default damping, and for the implicit (backward Euler)
   integrator up to 1000x the explicit limit.
3. Whole drying runs, tiny cube, dynamic: the adaptive step (dt recomputed from
   the current stiffness every drying step) against a fixed step set from the wet
   lattice at dt_factor 0.9 (which must diverge once the skin stiffens).
"""
from __future__ import annotations

import argparse
import csv
import math
import time
from pathlib import Path

import numpy as np


def _model(state: str, n: int):
    """Kernel launchers (``Mechanics``) over the n^3 cube's model and a state of it."""
    from tacrack.model import build_model
    from tacrack.physics.lattice import build_box
    from tacrack.scenes import CUBE_SIZE_CM, local_cube, with_changes
    from tacrack.solvers.ops import Mechanics
    from tacrack.solvers.static import relax
    from tacrack.state import new_state
    cfg = with_changes(local_cube("tiny"), cell_size=CUBE_SIZE_CM / n, gravity=False,
                       **{"drying.threshold_spread": 0.0})
    lat = build_box(cfg.size, cfg.cell_size, density=cfg.clay.density)
    model = build_model(lat, cfg)
    m = Mechanics(model, new_state(model))
    clay = cfg.clay
    if state in ("wet", "dry"):
        a = 1.0 if state == "wet" else clay.shrink_limit
        m.state.set("spring_k", np.full(m.spring_count, float(clay.stiffness(a, cfg.cell_size))))
    elif state == "skin-dry":
        x0 = model.x_rest
        lo, hi = x0.min(axis=0), x0.max(axis=0)
        # the cube's drying faces: top and sides (the base lies on the board and does not dry)
        on = ((np.abs(x0 - lo) < 1e-9) | (np.abs(x0 - hi) < 1e-9))
        on[:, 2] = np.abs(x0[:, 2] - hi[2]) < 1e-9
        face = on.any(axis=1)
        surf = face[lat.spring_nodes].all(axis=1)
        m.state.set("spring_surface", surf)
        m.state.sync()
        m.dry(25.0, incremental=False)
        relax(m, tolerance=1e-10)
    else:
        raise ValueError(state)
    m.geometry()
    return m


def dense_tangent(m) -> tuple[np.ndarray, np.ndarray]:
    """Assembled exact tangent K (3N x 3N) restricted to the free dofs, and their masses."""
    sn = m.model.lattice.spring_nodes
    d = m.spring_dir.to_numpy()
    ha, hb = m.spring_ha.to_numpy(), m.spring_hb.to_numpy()
    alive = m.state.spring_alive
    n = m.node_count
    Kd = np.zeros((3 * n, 3 * n))
    blocks = ha[:, None, None] * np.eye(3) + hb[:, None, None] * d[:, :, None] * d[:, None, :]
    for s in np.nonzero(alive)[0]:
        a, b = sn[s]
        B = blocks[s]
        Kd[3 * a:3 * a + 3, 3 * a:3 * a + 3] += B
        Kd[3 * b:3 * b + 3, 3 * b:3 * b + 3] += B
        Kd[3 * a:3 * a + 3, 3 * b:3 * b + 3] -= B
        Kd[3 * b:3 * b + 3, 3 * a:3 * a + 3] -= B
    fixed = m.state.node_fixed()
    free = np.ones(3 * n, dtype=bool)
    for c in range(3):
        free[3 * np.nonzero((fixed >> c) & 1)[0] + c] = False
    mass = np.repeat(m.model.lattice.node_mass, 3)
    return Kd[np.ix_(free, free)], mass[free]


def true_omega_max(m) -> float:
    Kf, mf = dense_tangent(m)
    s = 1.0 / np.sqrt(mf)
    lam = np.linalg.eigvalsh(Kf * s[:, None] * s[None, :])
    return math.sqrt(lam[-1])


def explicit_growth(m, x_eq, dt, steps, *, damping=0.0, seed=0) -> float:
    """Largest kinetic-energy growth factor over ``steps`` explicit steps from x_eq and a
    small random velocity (inf if non-finite)."""
    from tacrack.solvers import kernels as K
    rng = np.random.default_rng(seed)
    v0 = rng.standard_normal((m.node_count, 3)) * (m.state.node_fixed() != 7)[:, None]
    v0 *= 1e-6  # [cm/s]: small enough to stay linear
    m.x.from_numpy(x_eq)
    m.v.from_numpy(v0)
    ke0 = 0.5 * float((m.model.lattice.node_mass[:, None] * v0 ** 2).sum())
    worst = 1.0
    for _ in range(steps):
        m.geometry()
        m.forces()
        ke = float(K.explicit_step(m.x, m.v, m.force, m.model.dev.node_mass, m.node_fixed, dt,
                                   damping, m.partial)[0])
        if not math.isfinite(ke):
            return math.inf
        worst = max(worst, ke / ke0)
        if worst > 1e12:
            return worst
    return worst


def implicit_growth(m, x_eq, dt, steps, *, seed=0) -> float:
    from tacrack.solvers.implicit import ImplicitIntegrator
    rng = np.random.default_rng(seed)
    v0 = rng.standard_normal((m.node_count, 3)) * (m.state.node_fixed() != 7)[:, None] * 1e-6
    m.x.from_numpy(x_eq)
    m.v.from_numpy(v0)
    ke0 = 0.5 * float((m.model.lattice.node_mass[:, None] * v0 ** 2).sum())
    integ = ImplicitIntegrator(m, dt_factor=1.0, damping=0.0, tolerance=1e-10)
    integ.dt = dt
    worst = 0.0
    for _ in range(steps):
        integ.advance(dt, hour=0.0)
        worst = max(worst, integ.kinetic / ke0)
    return worst


DIVERGED = 1e8


def measure_limit(m, x_eq, dt_crit, steps, lo=0.5, hi=4.0, iters=12, damping=0.0):
    """Bisected ratio dt/dt_crit at which explicit integration starts to diverge."""
    while explicit_growth(m, x_eq, hi * dt_crit, steps, damping=damping) <= DIVERGED:
        hi *= 1.5
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if explicit_growth(m, x_eq, mid * dt_crit, steps, damping=damping) > DIVERGED:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi), 0.5 * (hi - lo)


def drying_runs(hours: float):
    """Adaptive-step and fixed-step dynamic runs of the tiny cube; returns their records."""
    from tacrack.scenes import local_cube, with_changes
    from tacrack.simulation import Simulation
    from tacrack.solvers.dynamic import DivergenceError
    out = {}
    for label, adaptive, dtf in (("adaptive dt_factor 0.9", True, 0.9),
                                 ("fixed (wet) dt_factor 0.9", False, 0.9)):
        cfg = with_changes(local_cube("tiny"), hours=hours, frame_every_h=1.0,
                           **{"solver.method": "dynamic", "solver.adaptive_step": adaptive,
                              "solver.dt_factor": dtf})
        trace = []
        sim = Simulation(cfg)
        integ = sim.stepper

        def watch(event, integ=integ, sim=sim, trace=trace, **info):
            # after each integrated slice: its step, the limit now, the kinetic energy
            if event == "advance":
                from tacrack.solvers.dynamic import critical_step
                trace.append((sim.t, integ.dt, critical_step(integ.mech), integ.kinetic))

        sim.observers.append(watch)
        t0 = time.perf_counter()
        err = ""
        try:
            sim.run()
        except DivergenceError as exc:
            err = str(exc)
        wall = time.perf_counter() - t0
        x = sim.mech.x.to_numpy()
        out[label] = {"trace": np.array(trace), "error": err, "wall_s": wall,
                      "finite": bool(np.isfinite(x).all()), "t_end": sim.t,
                      "broken": len(sim.result.broken_set())}
        print(f"  {label}: {'DIVERGED at %.2f h' % sim.t if err else 'completed %.1f h' % sim.t}, "
              f"{wall:.1f} s, {out[label]['broken']} broken, positions finite: {out[label]['finite']}"
              + (f"\n    {err}" if err else ""), flush=True)
    return out


def run(*, out: Path, quick: bool = False):
    from tacrack.solvers.dynamic import critical_step, default_damping
    ratios = [0.25, 0.5, 0.75, 1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7, 1.8, 2.0]
    steps = 600 if quick else 3000
    n = 4 if quick else 8
    rows, limits = [], []
    # true largest eigenvalue on the 4^3 lattice (the brief's small case) and on the map's lattice
    for state in (("wet",) if quick else ("wet", "dry", "skin-dry")):
        for nn in sorted({4, n}):
            m = _model(state, nn)
            x_eq = m.x.to_numpy()
            dtc = critical_step(m)
            w_true = true_omega_max(m)
            true_ratio = (2.0 / w_true) / dtc
            row = {"state": state, "n": nn, "dt_crit_gershgorin_s": dtc,
                   "dt_true_s": 2.0 / w_true, "true_over_gershgorin": true_ratio}
            if nn == n:
                lim, tol = measure_limit(m, x_eq, dtc, steps, iters=8 if quick else 12)
                row["measured_ratio"] = lim
                row["measured_pm"] = tol
                row["measured_over_true"] = lim / true_ratio
                damp = default_damping(m)
                row["default_damping_per_s"] = damp
                lim_d, _ = measure_limit(m, x_eq, dtc, steps, iters=8 if quick else 10, damping=damp)
                row["measured_ratio_damped"] = lim_d
                for r in ratios:
                    g = explicit_growth(m, x_eq, r * dtc, steps)
                    gd = explicit_growth(m, x_eq, r * dtc, steps, damping=damp)
                    rows.append({"integrator": "explicit", "state": state, "ratio": r, "growth": g,
                                 "damped_growth": gd, "diverged": g > DIVERGED})
                if state == "wet":
                    for r in ([1.0, 10.0, 1000.0] if quick else [0.5, 1.0, 2.0, 10.0, 100.0, 1000.0]):
                        g = implicit_growth(m, x_eq, r * dtc, 10 if quick else 40)
                        rows.append({"integrator": "implicit", "state": state, "ratio": r,
                                     "growth": g, "damped_growth": "", "diverged": g > DIVERGED})
            limits.append(row)
            msg = (f"{state:8s} n={nn}: Gershgorin dt_crit {dtc:.3e} s, true 2/omega_max "
                   f"{2 / w_true:.3e} s (= {true_ratio:.3f} dt_crit)")
            if "measured_ratio" in row:
                msg += (f"; measured explicit limit {row['measured_ratio']:.4f} +- {row['measured_pm']:.4f} "
                        f"dt_crit (= {row['measured_over_true']:.4f} x true); with default damping "
                        f"{row['measured_ratio_damped']:.3f}")
            print(msg, flush=True)
    print("\nstability map (kinetic-energy growth over %d steps; diverged > %.0e):" % (steps, DIVERGED))
    print(f"{'integrator':>10} {'state':>9} {'dt/dt_crit':>10} {'growth':>10} {'damped':>10}")
    for r in rows:
        dg = r["damped_growth"]
        print(f"{r['integrator']:>10} {r['state']:>9} {r['ratio']:>10g} {r['growth']:>10.3g} "
              f"{(f'{dg:.3g}' if dg != '' else '-'):>10}")
    out.mkdir(parents=True, exist_ok=True)
    stem = "stability_quick" if quick else "stability"
    _write(out, stem, limits, rows, {})
    runs = drying_runs(6.0 if quick else 25.0)
    _write(out, stem, limits, rows, runs)
    _plot(rows, limits, runs, out / f"{stem}.png")
    print(f"wrote {out / (stem + '.png')} and {stem}_limits/map/runs.csv")
    return {"limits": limits, "map": rows, "runs": runs}


def _write(out, stem, limits, rows, runs):
    with open(out / f"{stem}_limits.csv", "w", newline="") as fh:
        keys = sorted({k for r in limits for k in r}, key=lambda k: list(limits[-1]).index(k)
                      if k in limits[-1] else 99)
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(limits)
    with open(out / f"{stem}_map.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    with open(out / f"{stem}_runs.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["run", "hour", "dt_s", "dt_crit_s", "kinetic_erg"])
        for label, rec in runs.items():
            for t, dt, dc, ke in rec["trace"]:
                w.writerow([label, t, dt, dc, ke])


def _plot(rows, limits, runs, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 5))
    cols = {"wet": "tab:blue", "dry": "tab:orange", "skin-dry": "tab:green"}
    for state, col in cols.items():
        rs = [r for r in rows if r["integrator"] == "explicit" and r["state"] == state]
        if not rs:
            continue
        ax.plot([r["ratio"] for r in rs], [min(r["growth"], 1e13) for r in rs], "o-", color=col,
                label=f"explicit, {state}, undamped")
        ax.plot([r["ratio"] for r in rs], [min(r["damped_growth"], 1e13) for r in rs], "x:",
                color=col, label=f"explicit, {state}, default damping")
        lim = [l for l in limits if l["state"] == state and "measured_ratio" in l][0]
        ax.axvline(lim["true_over_gershgorin"], color=col, ls="--", lw=1,
                   label=f"true limit 2/omega_true ({state}) = {lim['true_over_gershgorin']:.3f}")
        ax.axvline(lim["measured_ratio"], color=col, ls="-", lw=0.6, alpha=0.6)
    imp = [r for r in rows if r["integrator"] == "implicit"]
    if imp:
        ax.plot([r["ratio"] for r in imp], [max(r["growth"], 1e-3) for r in imp], "s-",
                color="tab:purple", label="implicit (backward Euler), wet, undamped")
    ax.axvline(1.0, color="k", lw=1, label="Gershgorin 2/omega_max (dt_crit)")
    ax.axhline(DIVERGED, color="r", lw=0.8, ls=":", label="divergence threshold")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("dt / dt_crit (Gershgorin)")
    ax.set_ylabel("max kinetic-energy growth")
    ax.set_title("stability map, tiny cube")
    ax.legend(fontsize=6.5)
    ax.grid(True, which="both", alpha=0.3)
    for label, rec in runs.items():
        tr = rec["trace"]
        if len(tr) == 0:
            continue
        ax2.plot(tr[:, 0], tr[:, 1], label=f"dt, {label}" + (" (diverged)" if rec["error"] else ""))
    tr = list(runs.values())[0]["trace"]
    ax2.plot(tr[:, 0], tr[:, 2], "k--", label="dt_crit (Gershgorin, current stiffness)")
    ax2.set_yscale("log")
    ax2.set_xlabel("drying time [h]")
    ax2.set_ylabel("time step [s]")
    ax2.set_title("dynamic drying run, tiny cube")
    ax2.legend(fontsize=7)
    ax2.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m tacrack.bench stability", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="4^3 lattice, wet only, 6 h runs")
    ap.add_argument("--out", type=Path, default=Path("docs/bench"))
    args = ap.parse_args(argv)
    return run(out=args.out, quick=args.quick)
