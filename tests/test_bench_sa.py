"""The SA benchmark helpers return what `dpafsa bench` reads (keys, units, yardstick)."""

import math

from dpafsa.bench.allocation import bench_sa, sa_time_breakdown


def test_bench_sa_reports_sa_beside_scipy():
    row = bench_sa(n_calls=5)
    assert row["name"] == "sa_reallocation_n8" and row["unit"] == "ms"
    assert row["calls"] == 5 and row["n_vehicles"] == 8
    for key in ("median_ms", "p99_ms", "scipy_median_ms", "scipy_p99_ms"):
        assert math.isfinite(row[key]) and row[key] > 0.0, key
    assert row["ratio_to_scipy"] == row["median_ms"] / row["scipy_median_ms"]
    assert row["optimal_fraction"] == 1.0  # N = 8 with the paper's schedule
    assert row["target_ms"] == 0.25


def test_sa_time_breakdown_has_every_part():
    parts = sa_time_breakdown(count=2)
    names = [
        "allocate",
        "kernel",
        "all_rejected",
        "all_accepted",
        "kernel_swap_only",
        "rng",
        "exp_25600",
        "segment_kernel",
        "segment_swap_only",
        "segment_reversal_only",
        "segment_insertion_only",
        "scipy",
    ]
    for name in names:
        assert parts[f"{name}_ms"] > 0.0, name
    assert parts["moves"] == 25_600 and parts["n_vehicles"] == 8
