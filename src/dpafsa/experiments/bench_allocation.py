"""Wall time of one reallocation: simulated annealing (Eq. 5) versus Hungarian.

Run ``python benchmarks/bench_allocation.py [--sizes 8 50 200] [--json PATH]``.
Each call sees a fresh swarm scattered around its slots (as between control
cycles) and the previous call's assignment as its warm start, which is how
the controller calls an allocator.  JIT compilation and cache loading happen
in untimed warm-up calls.  Besides time, every SA result is compared with
the Hungarian optimum of the same cost matrix (``optimal`` = fraction of calls
at the optimum, ``gap`` = mean relative excess cost).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Sequence

import numba
import numpy as np
from scipy.optimize import linear_sum_assignment

from dpafsa.allocation import cost_matrix, make_allocator
from dpafsa.formation.slots import make_slots

__all__ = ["bench_allocation", "host_info", "main"]

_WARMUP_CALLS = 20
_MIN_CALLS = 20


def _slots(n: int) -> np.ndarray:
    """The paper's square for N = 8, else a near-square grid with 30 m spacing."""
    return make_slots("paper-square", 8) if n == 8 else make_slots("grid", n, spacing_m=30.0)


def bench_allocation(
    sizes: Sequence[int] = (8,),
    repeats: int = 2000,
    *,
    allocators: Sequence[str] = ("sa", "hungarian"),
    seed: int = 0,
    noise_m: float = 15.0,
    max_seconds: float | None = None,
) -> list[dict]:
    """Time warm-started reallocations for every allocator and swarm size.

    Parameters
    ----------
    sizes : sequence of int
        Swarm sizes N (square problems, S = N).
    repeats : int
        Timed calls per (allocator, size), after ``20`` untimed warm-up calls.
    allocators : sequence of str
        Registered allocator names with default parameters.
    seed : int
        Seed of the swarm positions and of the allocators' generator.
    noise_m : float
        Standard deviation of the vehicles' scatter around their slots [m].
    max_seconds : float, optional
        Stop a cell early once this much time was spent on it (at least 20
        calls are always timed); ``calls`` in the result says how many ran.

    Returns
    -------
    list of dict
        One row per (allocator, size): ``allocator``, ``n_vehicles``,
        ``n_slots``, ``calls``, ``median_ms``, ``p99_ms``, ``mean_ms``,
        ``min_ms``, ``optimal`` (fraction of calls returning the Hungarian
        optimum) and ``gap`` (mean relative excess over it).
    """
    if repeats < 1:
        raise ValueError(f"repeats: must be >= 1, got {repeats!r}")
    rows = []
    for n in sizes:
        offsets = _slots(int(n))
        for name in allocators:
            alloc = make_allocator(name)
            rng = np.random.default_rng([seed, int(n)])
            previous = None
            times, excess = [], []
            spent = 0.0
            for k in range(_WARMUP_CALLS + repeats):
                p = offsets + rng.normal(0.0, noise_m, size=offsets.shape)
                cost, _ = cost_matrix(p, offsets)
                t0 = time.perf_counter()
                res = alloc.allocate(cost, previous, rng=rng)
                dt = time.perf_counter() - t0
                previous = res.slot_of
                if k < _WARMUP_CALLS:
                    continue
                times.append(dt)
                spent += dt
                rows_, cols = linear_sum_assignment(cost)
                best = float(cost[rows_, cols].sum())
                excess.append((res.cost - best) / best if best > 0.0 else 0.0)
                if max_seconds is not None and spent > max_seconds and len(times) >= _MIN_CALLS:
                    break
            ms = np.asarray(times) * 1e3
            gaps = np.asarray(excess)
            rows.append(
                {
                    "allocator": name,
                    "n_vehicles": int(n),
                    "n_slots": int(n),
                    "calls": len(times),
                    "median_ms": float(np.median(ms)),
                    "p99_ms": float(np.percentile(ms, 99)),
                    "mean_ms": float(ms.mean()),
                    "min_ms": float(ms.min()),
                    "optimal": float(np.mean(gaps <= 1e-9)),
                    "gap": float(gaps.mean()),
                }
            )
    return rows


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def host_info() -> dict:
    """The machine and library versions a benchmark ran on (to compare results fairly)."""
    import scipy

    from dpafsa import __version__
    from dpafsa.experiments.executors import available_cpus

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return {
        "dpafsa": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "numba": numba.__version__,
        "machine": platform.machine(),
        "cpu": _cpu_model(),
        "cpus": available_cpus(),
        "load_1min": load,
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def _print_table(rows: list[dict]) -> None:
    head = (
        f"{'allocator':<10} {'N':>5} {'calls':>6} {'median ms':>10} {'p99 ms':>8} "
        f"{'min ms':>8} {'optimal':>8} {'gap':>9}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        print(
            f"{r['allocator']:<10} {r['n_vehicles']:>5} {r['calls']:>6} {r['median_ms']:>10.3f} "
            f"{r['p99_ms']:>8.3f} {r['min_ms']:>8.3f} {r['optimal']:>8.1%} {r['gap']:>9.2e}"
        )


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the process exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[8, 50, 200])
    parser.add_argument("--repeats", type=int, default=2000, help="timed calls per cell")
    parser.add_argument(
        "--max-seconds", type=float, default=5.0, help="time budget per cell (default 5 s)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=str, default=None, help="also write the results here")
    args = parser.parse_args(argv)

    rows = bench_allocation(args.sizes, args.repeats, seed=args.seed, max_seconds=args.max_seconds)
    host = host_info()
    print(
        f"python {host['python']}, numpy {host['numpy']}, numba {host['numba']}, "
        f"{host['cpus']} cpus, load {host['load_1min']}"
    )
    _print_table(rows)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"host": host, "results": rows}, fh, indent=2)
            fh.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
