"""Benchmarks behind ``dpafsa bench`` and ``benchmarks/`` (wall times, not tests).

Every figure is reported beside a yardstick measured in the same run on the
same machine, and the ratio between them, so results compare across machines
(ours have measured 3x apart in absolute times):

- whole runs and the per-step cost: the naive NumPy loop of
  :mod:`dpafsa.experiments.bench_naive` (the same law on the same scenario, no
  compilation; it flies the same trajectory);
- allocation: ``scipy.optimize.linear_sum_assignment`` on the same cost matrices;
- end-to-end experiments (``dpafsa compare``, ``dpafsa reproduce``, the HIL
  companion): the naive loop's measured trial time, scaled to the same work.

Each row: ``name``, ``median``, ``p99`` (max over repeats where few), ``unit``,
``target``, ``yardstick`` (name), ``yardstick_value`` (same unit), ``ratio``
(yardstick / ours: how many times faster than the yardstick; for the SA row,
ours / scipy: how many times slower than the exact solver).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from dpafsa.experiments.bench_allocation import host_info

SCENARIO = "paper-obstacles"


def _row(name, times, unit, target, yardstick, yard_value, *, ratio=None, **extra) -> dict:
    med = float(np.median(times))
    return {
        "name": name,
        "median": med,
        "p99": float(np.percentile(times, 99)) if len(times) > 20 else float(np.max(times)),
        "unit": unit,
        "target": target,
        "yardstick": yardstick,
        "yardstick_value": float(yard_value),
        "ratio": float(ratio if ratio is not None else yard_value / med),
        **extra,
    }


def bench_sa_reallocation(n_calls: int = 2000, *, seed: int = 0) -> dict:
    """One warm-started SA reallocation at N = 8 with the paper's schedule, beside scipy.

    :func:`dpafsa.experiments.bench_allocation.bench_sa`: each call sees a fresh
    swarm scattered around the slots and the previous call's assignment as its
    warm start; scipy's exact solver runs on the same matrices.  ``ratio`` =
    SA / scipy (how many times slower than the exact solver).
    """
    from dpafsa.experiments.bench_allocation import bench_sa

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
    from dpafsa.experiments.bench_naive import naive_run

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
    targets = {"static": "<= 0.1 s", "hungarian-dp": "<= 0.1 s", "dpaf-sa": "<= 0.4 s"}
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
            _row(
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
    return _row(
        "step_n8_no_allocation",
        per_step,
        "us",
        "<= 15 us",
        "naive NumPy loop, per step (static allocation)",
        naive_us,
    )


def _dpafsa_command() -> list[str]:
    exe = Path(sys.executable).with_name("dpafsa")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "dpafsa.cli"]


def _timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["?"]
        raise RuntimeError(f"{' '.join(cmd[:3])} ... failed: {tail[0]}")
    return wall


def bench_compare(naive_trial_s: float, *, trials: int = 30, workers: int = 2) -> dict:
    """``dpafsa compare paper-obstacles`` 30 trials x 3 methods on 2 workers, end to end.

    The command a user runs (process start, JIT cache loading, result files,
    summary and figures included).  Yardstick: the naive loop's trial time x the
    number of trials / the workers (what a naive script would need on them).
    """
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            *_dpafsa_command(),
            "compare",
            SCENARIO,
            "--methods",
            "dpaf-sa,hungarian-dp,static",
            "--trials",
            str(trials),
            "--workers",
            str(workers),
            "--out",
            str(Path(tmp) / "c"),
        ]
        wall = _timed(cmd)
    yard = naive_trial_s * 3 * trials / workers
    return _row(
        f"compare_{SCENARIO}_{trials}x3_{workers}workers",
        [wall],
        "s",
        "<= 10 s",
        f"naive loop trial time x {3 * trials} trials / {workers} workers",
        yard,
    )


def bench_reproduce(naive_trial_s: float, *, trials: int = 30) -> dict:
    """``dpafsa reproduce --trials 30`` end to end (all cores), beside the naive estimate."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "r"
        wall = _timed([*_dpafsa_command(), "reproduce", "--trials", str(trials), "--out", str(out)])
        n_trials = _count_trial_files(out)
    workers = max(1, os.cpu_count() or 1)
    yard = naive_trial_s * n_trials / workers
    return _row(
        f"reproduce_{trials}_trials",
        [wall],
        "s",
        "<= 60 s",
        f"naive loop trial time x {n_trials} trials / {workers} workers",
        yard,
        n_trials=n_trials,
    )


def _count_trial_files(folder: Path) -> int:
    return sum(1 for _ in folder.rglob("trial-*.json"))


def bench_hil_cycle(naive_step_us: float, *, t_end_s: float = 20.0) -> dict:
    """The HIL companion's control cycle at N = 8, 50 Hz (``hil demo paper-open`` at 1x).

    A real simulator process and companion process on 127.0.0.1; the cycle time
    is the companion's own measurement (telemetry in, controller, setpoints
    out).  Yardstick: the naive loop's per-step cost (the control law alone).
    """
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "h"
        _timed(
            [
                *_dpafsa_command(),
                "hil",
                "demo",
                "paper-open",
                "--speed",
                "1",
                "--rate",
                "50",
                "--t-end",
                str(t_end_s),
                "--out",
                str(out),
            ]
        )
        doc = json.loads((out / "hil.json").read_text())
    tm = _find_timing(doc)
    return {
        "name": "hil_companion_cycle_n8_50hz",
        "median": tm["cycle_ms_median"],
        "p99": tm["cycle_ms_p99"],
        "unit": "ms",
        "target": "p99 <= 2 ms",
        "yardstick": "naive NumPy loop, one control step",
        "yardstick_value": naive_step_us / 1e3,
        "ratio": naive_step_us / 1e3 / tm["cycle_ms_median"],
        "n_cycles": tm.get("n_cycles"),
    }


def _find_timing(doc) -> dict:
    """The dict holding ``cycle_ms_p99`` anywhere in hil.json."""
    if isinstance(doc, dict):
        if "cycle_ms_p99" in doc:
            return doc
        for v in doc.values():
            found = _find_timing(v)
            if found:
                return found
    return {}


def run_benchmarks(*, repeats: int = 3, experiments: bool = True) -> list[dict]:
    """All headline benchmarks of ``dpafsa bench``, with the machine they ran on.

    ``experiments=False`` skips the end-to-end ones (compare, reproduce, HIL),
    which start processes and take about two minutes together.
    """
    host = host_info()
    naive = bench_naive(repeats=max(1, repeats // 2))
    results = [
        bench_sa_reallocation(),
        *bench_full_runs(repeats=repeats, naive_s=naive["median_s"]),
    ]
    step = bench_step()
    results.append(step)
    if experiments:
        results.append(bench_compare(naive["median_s"]))
        results.append(bench_reproduce(naive["median_s"]))
        results.append(bench_hil_cycle(step["yardstick_value"]))
    for r in results:
        r["host"] = host
    return results
