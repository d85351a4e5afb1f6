"""Smoke tests of the benchmarks' quick paths: they must compute real, checkable numbers.

References: the numpy iteration is an independent implementation of the same PCG
iteration in the same summation order per node, so the two agree to rounding: after 3
iterations the relative difference is a few 1e-15 (measured 2-4e-15 on 8^3-64^3), and 1e-10
leaves 5 orders of margin. The f32 variant rounds its coefficients to 2^-24 = 6e-8
relative, so its iterates differ by O(1e-7) (measured 4-6e-8): bound 1e-5.
"""
import csv
import math

import numpy as np
import pytest

from tacrack.bench import accuracy, scaling, spring, stability


def test_spring_iteration_matches_numpy_and_writes_csv(tmp_path):
    out = spring.run(sizes=(4, 6), out=tmp_path, quick=True, variant=True)
    for row in out["rows"]:
        assert row["agreement_rel"] < 1e-10
        assert row["variant_agreement_rel"] < 1e-5
        assert row["taichi_Msprings_per_s"] > 0 and row["numpy_Msprings_per_s"] > 0
        assert 0 < row["bandwidth_fraction"]
        # the compulsory traffic is ~125-140 bytes per spring (see spring.iteration_bytes)
        assert 100 < row["bytes_per_spring"] < 200
        # f32 storage (solver.tangent_precision): the same iteration to f32 rounding
        # (values rounded by 2^-24 ~ 6e-8, amplified over three CG steps; the variant's
        # bound), from 5 x 4 fewer bytes per spring and 9 x 4 fewer per node
        assert row["f32_agreement_rel"] < 1e-5
        assert row["f32_agreement_rel"] > 0.0  # rounded: the storage really is f32
        nodes_per_spring = row["nodes"] / row["springs"]
        assert abs(row["bytes_per_spring"] - row["f32_bytes_per_spring"]
                   - (20 + 36 * nodes_per_spring)) < 1e-9
        # the solver's own PCG was timed too (rates, not judged: a smoke test)
        assert row["device_Msprings_per_s"] > 0 and row["device32_Msprings_per_s"] > 0
        # and each of its timings beside a bandwidth measured next to it: the median of the
        # three paired fractions cannot exceed their best, and B is a real measurement
        for tag in ("device", "device32", "entry", "entry32"):
            assert row[f"{tag}_paired_fraction_best"] >= row[f"{tag}_paired_fraction"] > 0
            assert row[f"{tag}_paired_GBps"] > 0
            # the cores' speed beside it, and the steal share of the machine's ticks (a share,
            # or NaN where /proc/stat is not there or no tick passed)
            assert row[f"{tag}_paired_Gsteps"] > 0
            steal = row[f"{tag}_paired_steal"]
            assert math.isnan(steal) or 0.0 <= steal <= 1.0
    assert out["bandwidth"]["taichi_check"] == 0.0
    rows = list(csv.DictReader(open(tmp_path / "spring_quick.csv")))
    assert [int(r["n"]) for r in rows] == [4, 6]
    assert all(math.isfinite(float(r["taichi_Msprings_per_s"])) for r in rows)


def test_accuracy_metrics_are_zero_against_themselves_and_pareto_is_right():
    from tacrack.simulation import BreakEvent
    run = {"breaks": [BreakEvent(11.5, np.array([1, 2])), BreakEvent(12.0, np.array([3]))],
           "broken": {1, 2, 3}, "first_break_h": 11.5, "x": np.zeros((4, 3)), "size": 4.0,
           "hours": 14.0}
    e = accuracy.errors(run, run)
    assert e == {"onset_err_h": 0.0, "count_l1": 0.0, "jaccard": 0.0, "pos_rms": 0.0}
    other = dict(run, breaks=[BreakEvent(12.0, np.array([1, 4]))], broken={1, 4},
                 first_break_h=12.0)
    e2 = accuracy.errors(other, run)
    assert e2["onset_err_h"] == 0.5
    assert e2["jaccard"] == 1 - 1 / 4  # {1} over {1, 2, 3, 4}
    # broken(t): ref 2 on [11.5, 12), 3 on [12, 14] -> area 1 + 6 = 7; other 0 then 2:
    # |diff| = 2 * 0.5 + 1 * 2 = 3 -> 3/7 (to the 0.01 h grid's trapezoid error)
    assert abs(e2["count_l1"] - 3 / 7) < 0.01
    pts = [(1.0, 0.5), (2.0, 0.2), (3.0, 0.3), (0.5, 0.9)]
    assert accuracy.pareto(pts) == [3, 0, 1]


def test_true_limit_is_at_or_past_the_gershgorin_step():
    from tacrack.solvers.dynamic import critical_step
    m = stability._model("wet", 3)
    ratio = (2.0 / stability.true_omega_max(m)) / critical_step(m)
    assert ratio >= 1.0
    # and the explicit integrator is stable just below the true limit, divergent past it
    x_eq = m.x.to_numpy()
    dtc = critical_step(m)
    assert stability.explicit_growth(m, x_eq, 0.97 * ratio * dtc, 1500) < stability.DIVERGED
    assert stability.explicit_growth(m, x_eq, 1.1 * ratio * dtc, 1500) > stability.DIVERGED


def test_scaling_fit_recovers_a_power_law():
    p, c = scaling.fit([8, 16, 32], [3 * 8 ** 2.5, 3 * 16 ** 2.5, 3 * 32 ** 2.5])
    assert abs(p - 2.5) < 1e-12 and abs(c - 3) < 1e-9


def test_chart_statistics_follow_the_break_events_and_errors_are_relative():
    """The chart's crack statistics at an hour are those of the springs broken by then
    (face_stats of that set), and its errors are |a - b| / b."""
    from tacrack.analysis import face_stats
    from tacrack.bench import chart
    from tacrack.physics.lattice import build_box
    from tacrack.simulation import BreakEvent
    lat = build_box((2.0, 2.0, 2.0), 0.5, density=1.0)
    xr, sn = lat.node_position, lat.spring_nodes
    top = np.nonzero((np.abs(xr[sn[:, 0], 2] - 2.0) < 1e-9) & (np.abs(xr[sn[:, 1], 2] - 2.0) < 1e-9))[0]
    breaks = [BreakEvent(12.0, top[:3]), BreakEvent(20.0, top[3:6])]
    st = chart.statistics(lat, breaks, (13.0, 25.0))
    assert st["broken_13"] == 3 and st["broken_25"] == 6
    for t, n in ((13, 3), (25, 6)):
        broken = np.zeros(len(sn), dtype=bool)
        broken[top[:n]] = True
        ref = face_stats(xr, sn, broken, 0.5, 2, 2.0)
        assert st[f"top_frac_{t}"] == ref.cracked_fraction and ref.cracked_fraction > 0
        assert st[f"top_spacing_{t}"] == ref.spacing_cm
    e = chart.relative_errors({"broken_17": 11, "top_frac_17": 0.2}, {"broken_17": 10, "top_frac_17": 0.25},
                              stages=(17.0,))
    assert e == {"broken_17": pytest.approx(0.1), "top_frac_17": pytest.approx(0.2)}
    assert chart.relative_errors({"top_spacing_17": math.inf}, {"top_spacing_17": math.inf},
                                 stages=(17.0,)) == {"top_spacing_17": 0.0}


def test_memory_bench_counts_the_lattice_springs_and_inverts_its_budget():
    """springs_of(n) is the n^3 cube lattice's spring count (cube edges plus one diagonal per
    face); largest_cube is the largest n whose linear memory model fits the budget."""
    from tacrack.bench import memory
    from tacrack.physics.lattice import build_box
    for n in (1, 2, 3, 5):
        assert memory.springs_of(n) == build_box((n, n, n), 1.0, density=1.0).spring_count
    assert memory.settings(["solver.tangent_layout=entry", "hours=2", 'a.b="c"']) == {
        "solver.tangent_layout": "entry", "hours": 2, "a.b": "c"}
    with pytest.raises(ValueError, match="KEY=VALUE"):
        memory.settings(["entry"])
    n = memory.largest_cube(100.0, 1e6, 1e9)
    assert 1e6 + 100.0 * memory.springs_of(n) <= 1e9 < 1e6 + 100.0 * memory.springs_of(n + 1)


def test_launch_clocks_split_a_run_and_put_taichi_back():
    """``bench launches`` (timer): the wrapper's time holds the native launches' (overhead
    >= 0), the graph runs' native time is inside their own, the run's graph launches are
    counted, and Taichi's call path and program object are restored after."""
    from taichi.lang import impl, kernel_impl

    from tacrack.bench import launches
    call, prog = kernel_impl.Kernel.__call__, impl.get_runtime().prog
    r = launches.measure(6, 12.0)
    assert kernel_impl.Kernel.__call__ is call and impl.get_runtime().prog is prog
    assert r["launches"] > 0 and r["graph_runs"] > 0 and r["cg_iterations"] > 0
    assert r["native_launch_s"] <= r["kernel_calls_s"] + 0.05  # rounding to 0.1 s
    assert 0.0 <= r["graph_native_s"] <= r["graph_s"] + 0.005
    assert 0.0 <= r["python_overhead_share"] < 1.0
    rows = launches.micro(arg_counts=(1, 3), launches=32)
    assert [row["ndarray_args"] for row in rows] == [1, 3]
    assert all(row[k] > 0 for row in rows for k in ("direct_us", "graph_1_us", "graph_16_us"))


def test_multigrid_bench_variants_reach_the_solver():
    """``bench multigrid --variant additive=1,first=5`` must run the additive cycle with 5^3
    first aggregates, not the V-cycle: the variant's keywords reach the solver's Multigrid
    (they were silently overridden for the cycle between 86fd75b and this test)."""
    from tacrack.bench import multigrid as mgb
    for kw, additive in (({}, 0), ({"additive": 1, "first": 5}, 1), ({"additive": 2}, 2)):
        row = mgb.run_one(8, 0.5, "multigrid", **kw)
        assert row["additive"] == additive
        assert row["cg"] > 0


def test_compute_probe_runs_its_chains():
    """The probe's chains really run: each task t ends at the closed form of v <- a v + b
    iterated n times from v0 = 1e-3 t, v0 a^n + b (1 - a^n) / (1 - a) (round-off of n = 1000
    steps of numbers of order 1: 1e-12 relative)."""
    from tacrack.bench.spring import ComputeProbe
    probe = ComputeProbe(iters=1000)
    assert probe.Gsteps(repeats=1) > 0
    a, b, n = 0.9999999, 1e-7, 1000
    v0 = 1e-3 * np.arange(probe.out.shape[0])
    want = v0 * a ** n + b * (1 - a ** n) / (1 - a)
    assert np.allclose(probe.out.to_numpy(), want, rtol=1e-12, atol=1e-15)
