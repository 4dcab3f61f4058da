"""Whole runs and control steps of paper-obstacles, and one SA reallocation, beside yardsticks.

Yardsticks: the naive NumPy loop of :mod:`dpafsa.bench.naive` (the same law on
the same scenario, no compilation; it flies the same trajectory) and scipy's
``linear_sum_assignment`` on the same cost matrices.
"""

from __future__ import annotations

import time

import numpy as np

from dpafsa.bench.record import row

__all__ = ["SCENARIO", "bench_full_runs", "bench_naive", "bench_sa_reallocation", "bench_step"]

SCENARIO = "paper-obstacles"


def bench_sa_reallocation(n_calls: int = 2000, *, seed: int = 0) -> dict:
    """One warm-started SA reallocation at N = 8 with the paper's schedule, beside scipy.

    :func:`dpafsa.bench.allocation.bench_sa`: each call sees a fresh
    swarm scattered around the slots and the previous call's assignment as its
    warm start; scipy's exact solver runs on the same matrices.  ``ratio`` =
    SA / scipy (how many times slower than the exact solver).
    """
    from dpafsa.bench.allocation import bench_sa

    r = bench_sa(n_calls, n=8, seed=seed)
    return {
        "name": "sa_reallocation_n8",
        "median": r["median_ms"],
        "p99": r["p99_ms"],
        "unit": "ms",
        "target": "<= 0.25 ms",
        "yardstick": "scipy linear_sum_assignment, same cost matrices",
        "yardstick_value": r["scipy_median_ms"],
        "ratio": r["ratio_to_scipy"],
        "calls": r["calls"],
        "optimal_fraction": r["optimal_fraction"],
    }


def _problem(method: str, overrides=()):
    from dpafsa.scenario import build_problem, load_scenario

    cfg = load_scenario(SCENARIO, overrides=[f"run.method={method}", *overrides])
    return cfg, build_problem(cfg, method=method, field=None, rng=None)


def bench_naive(*, repeats: int = 3, allocation: str = "hungarian", overrides=()) -> dict:
    """The yardstick: the naive NumPy loop flying paper-obstacles (hungarian-dp or static)."""
    from dpafsa.bench.naive import naive_run

    method = "hungarian-dp" if allocation == "hungarian" else "static"
    _, prob = _problem(method, overrides)
    times = [naive_run(prob, allocation=allocation)["wall_s"] for _ in range(repeats)]
    return {"median_s": float(np.median(times)), "steps": prob.n_steps, "times": times}


def bench_full_runs(*, repeats: int = 3, naive_s: float | None = None) -> list[dict]:
    """Whole paper-obstacles runs (120 s of flight, build + simulate + metrics, no files).

    After one warm-up run per method (JIT caches, imports), the median of
    ``repeats``; beside the naive loop's time for the same flight.
    """
    from dpafsa.experiments.runner import run_config

    if naive_s is None:
        naive_s = bench_naive(repeats=max(1, repeats // 2))["median_s"]
    targets = {
        "static": "<= 0.03 s, >= 50x the naive loop",
        "hungarian-dp": "<= 0.03 s, >= 50x the naive loop",
        "dpaf-sa": "<= 0.25 s",
    }
    rows = []
    for method, target in targets.items():
        cfg, _ = _problem(method)
        run_config(cfg)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            run_config(cfg)
            times.append(time.perf_counter() - t0)
        rows.append(
            row(
                f"full_run_{SCENARIO}_{method}",
                times,
                "s",
                target,
                "naive NumPy loop (hungarian-dp, same scenario)",
                naive_s,
                repeats=repeats,
            )
        )
    return rows


def bench_step(*, repeats: int = 5) -> dict:
    """Per-step cost at N = 8 without allocation (one at t = 0), beside the naive loop."""
    from dpafsa.sim import simulate

    over = ["allocation.period_s=1000000"]
    _, prob = _problem("static", over)
    simulate(prob, rng=np.random.default_rng(0))
    per_step = []
    for _ in range(repeats):
        res = simulate(prob, rng=np.random.default_rng(0))
        per_step.append(
            (res.wall_time_s - float(np.nansum(res.alloc_times_s))) / prob.n_steps * 1e6
        )
    naive = bench_naive(repeats=1, allocation="static", overrides=over)
    naive_us = naive["median_s"] / naive["steps"] * 1e6
    return row(
        "step_n8_no_allocation",
        per_step,
        "us",
        "<= 15 us",
        "naive NumPy loop, per step (static allocation)",
        naive_us,
    )
