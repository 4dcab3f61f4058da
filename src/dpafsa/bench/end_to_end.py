"""End-to-end benchmarks: the commands a user runs (``compare``, ``reproduce``, ``hil demo``).

Each starts ``dpafsa`` in a fresh process (process start, JIT cache loading,
result files included) and is reported beside the naive loop's time for the
same work (:mod:`dpafsa.bench.naive`).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from dpafsa.bench.record import row
from dpafsa.bench.runs import SCENARIO

__all__ = ["bench_compare", "bench_hil_cycle", "bench_reproduce", "bench_sweep"]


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
    return row(
        f"compare_{SCENARIO}_{trials}x3_{workers}workers",
        [wall],
        "s",
        "<= 5 s",
        f"naive loop trial time x {3 * trials} trials / {workers} workers",
        yard,
    )


def bench_sweep(
    naive_trial_s: float, *, trials: int = 100, points: int = 10, workers: int = 2
) -> dict:
    """A sweep of one method on paper-obstacles: ``points`` x ``trials`` trials, end to end.

    ``dpafsa sweep paper-obstacles --grid control.k_u3=...`` (``points`` values of the
    field gain k_u3 around its default) with hungarian-dp, ``trials`` paired trials per
    point, on ``workers`` worker processes: 1,000 trials by default.  Yardstick: the
    naive loop's trial time x the number of trials / the workers.
    """
    values = ",".join(f"{1.0 + 0.05 * i:g}" for i in range(points))
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            *_dpafsa_command(),
            "sweep",
            SCENARIO,
            "--grid",
            f"control.k_u3={values}",
            "--methods",
            "hungarian-dp",
            "--trials",
            str(trials),
            "--workers",
            str(workers),
            "--out",
            str(Path(tmp) / "s"),
        ]
        wall = _timed(cmd)
    n = points * trials
    return row(
        f"sweep_{SCENARIO}_{n}_trials_{workers}workers",
        [wall],
        "s",
        "<= 30 s",
        f"naive loop trial time x {n} trials / {workers} workers",
        naive_trial_s * n / workers,
        trials=n,
    )


def bench_reproduce(naive_trial_s: float, *, trials: int = 30) -> dict:
    """``dpafsa reproduce --trials 30`` end to end (all cores), beside the naive estimate."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "r"
        wall = _timed([*_dpafsa_command(), "reproduce", "--trials", str(trials), "--out", str(out)])
        n_trials = _count_trial_files(out)
    workers = max(1, os.cpu_count() or 1)
    yard = naive_trial_s * n_trials / workers
    return row(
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
