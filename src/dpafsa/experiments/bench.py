"""Benchmarks behind ``dpafsa bench`` and ``benchmarks/`` (wall times, not tests)."""

from __future__ import annotations

import time

import numpy as np

from dpafsa.experiments.bench_allocation import bench_allocation, host_info


def bench_sa_reallocation(n_calls: int = 2000, *, seed: int = 0) -> dict:
    """Time one warm-started SA reallocation at N = 8 with the paper's schedule.

    Each call sees a fresh swarm scattered around the slots (as between control
    cycles) and the previous call's assignment as its warm start
    (:func:`dpafsa.experiments.bench_allocation.bench_allocation`).
    """
    row = bench_allocation(sizes=(8,), repeats=n_calls, allocators=("sa",), seed=seed)[0]
    return {
        "name": "sa_reallocation_n8",
        "median": row["median_ms"],
        "p99": row["p99_ms"],
        "unit": "ms",
        "target": "< 0.5 ms",
        "calls": row["calls"],
        "optimal_fraction": row["optimal"],
    }


def bench_full_run(
    scenario: str = "paper-obstacles", method: str = "dpaf-sa", *, repeats: int = 3
) -> dict:
    """Wall time of a whole ``dpafsa run`` simulation (no files), after one warm-up run."""
    from dpafsa.experiments.runner import run_config
    from dpafsa.scenario import load_scenario

    cfg = load_scenario(scenario, overrides=[f"run.method={method}"])
    run_config(cfg)  # warm-up: JIT caches, imports
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run_config(cfg)
        times.append(time.perf_counter() - t0)
    return {
        "name": f"full_run_{scenario}_{method}",
        "median": float(np.median(times)),
        "p99": float(np.max(times)),
        "unit": "s",
        "target": "< 2 s",
        "repeats": repeats,
    }


def run_benchmarks(*, repeats: int = 3) -> list[dict]:
    """All headline benchmarks, with the machine they ran on."""
    host = host_info()
    results = [bench_sa_reallocation(), bench_full_run(repeats=repeats)]
    for r in results:
        r["host"] = host
    return results
