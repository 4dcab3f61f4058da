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
import sys
import time
from collections.abc import Sequence

import numpy as np
from numba import njit
from scipy.optimize import linear_sum_assignment

from dpafsa.allocation import cost_matrix, make_allocator
from dpafsa.bench.record import host_info
from dpafsa.formation.slots import make_slots
from dpafsa.numerics.splitmix import splitmix64

__all__ = ["bench_allocation", "bench_sa", "main", "sa_time_breakdown"]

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


def _problems(n: int, count: int, seed: int, noise_m: float) -> list[np.ndarray]:
    """``count`` cost matrices of a swarm scattered around the slots of :func:`_slots`."""
    offsets = _slots(n)
    rng = np.random.default_rng([seed, n, 1])
    return [
        cost_matrix(offsets + rng.normal(0.0, noise_m, size=offsets.shape), offsets)[0]
        for _ in range(count)
    ]


def bench_sa(n_calls: int = 2000, *, n: int = 8, seed: int = 0, noise_m: float = 15.0) -> dict:
    """One warm-started SA reallocation with the paper's schedule, beside scipy on the same costs.

    Every call sees a fresh cost matrix (a swarm scattered around its slots) and
    the previous call's result as its warm start; SA (``allocate``, Python
    overhead included) and ``scipy.optimize.linear_sum_assignment`` are timed
    in the same loop on the same matrices, after 20 untimed warm-up calls.

    Returns
    -------
    dict
        ``name`` ("sa_reallocation_n<N>"), ``n_vehicles``, ``calls``,
        ``median_ms``, ``p99_ms`` (SA), ``scipy_median_ms``, ``scipy_p99_ms``,
        ``ratio_to_scipy`` (SA median / scipy median), ``optimal_fraction``
        (calls where SA's cost equals scipy's optimum to 1e-9 relative),
        ``target_ms`` (0.25, the SA reallocation target of ``dpafsa bench``) and ``unit`` ("ms").
    """
    if n_calls < 1:
        raise ValueError(f"n_calls: must be >= 1, got {n_calls!r}")
    costs = _problems(n, _WARMUP_CALLS + n_calls, seed, noise_m)
    sa = make_allocator("sa")
    rng = np.random.default_rng([seed, n])
    previous = None
    t_sa, t_lsa, hits = [], [], 0
    for k, cost in enumerate(costs):
        t0 = time.perf_counter()
        res = sa.allocate(cost, previous, rng=rng)
        t1 = time.perf_counter()
        rows, cols = linear_sum_assignment(cost)
        t2 = time.perf_counter()
        previous = res.slot_of
        if k < _WARMUP_CALLS:
            continue
        t_sa.append(t1 - t0)
        t_lsa.append(t2 - t1)
        best = float(cost[rows, cols].sum())
        hits += abs(res.cost - best) <= 1e-9 * max(1.0, best)
    ms_sa, ms_lsa = np.asarray(t_sa) * 1e3, np.asarray(t_lsa) * 1e3
    median, scipy_median = float(np.median(ms_sa)), float(np.median(ms_lsa))
    return {
        "name": f"sa_reallocation_n{n}",
        "n_vehicles": n,
        "calls": n_calls,
        "median_ms": median,
        "p99_ms": float(np.percentile(ms_sa, 99)),
        "scipy_median_ms": scipy_median,
        "scipy_p99_ms": float(np.percentile(ms_lsa, 99)),
        "ratio_to_scipy": median / scipy_median,
        "optimal_fraction": hits / n_calls,
        "target_ms": 0.25,
        "unit": "ms",
    }


@njit(cache=True)
def _draw_loop(count, seed):
    """``count`` SplitMix64 outputs, xor-folded (what the SA kernel's draws cost alone)."""
    state = np.uint64(seed)
    acc = np.uint64(0)
    for _ in range(count):
        state, z = splitmix64(state)
        acc ^= z
    return acc


@njit(cache=True)
def _exp_loop(count, x0):
    """``count`` calls of exp on distinct arguments, summed."""
    acc = 0.0
    x = x0
    for _ in range(count):
        acc += np.exp(-x)
        x += 1e-4
    return acc


def _median_ms(fn, items, repeats: int = 3) -> float:
    """Best of ``repeats`` medians of ``fn(item)`` over ``items`` [ms]."""
    best = np.inf
    for _ in range(repeats):
        times = []
        for item in items:
            t0 = time.perf_counter()
            fn(item)
            times.append(time.perf_counter() - t0)
        best = min(best, float(np.median(times)))
    return best * 1e3


def sa_time_breakdown(count: int = 200, *, seed: int = 0, noise_m: float = 15.0) -> dict:
    """What one SA reallocation at N = 8 costs, part by part (medians in ms, same run).

    The parts come from the production kernels run under controlled conditions,
    not from modified copies: ``allocate_ms`` (the whole call), ``kernel_ms``
    (the compiled small kernel alone; the difference is Python overhead),
    ``all_rejected_ms`` (the same 25,600 moves at temperatures so low that every
    uphill move is rejected: no accept work, every branch predictable),
    ``all_accepted_ms`` (temperatures so high that nearly every move is
    accepted), ``kernel_swap_only_ms`` (only swaps: the small kernel has no branch
    on the move kind, so this is ~ ``kernel_ms``), ``rng_ms`` (the 51,200
    SplitMix64 draws alone), ``exp_25600_ms``
    (25,600 calls of ``exp``, what the bracket table saves at most) and, for the
    segment kernel (random three-way branch, O(segment) deltas, used at S > 16),
    ``segment_kernel_ms`` with the three kinds mixed and ``segment_swap_only_ms``
    / ``segment_reversal_only_ms`` / ``segment_insertion_only_ms`` with one kind
    (the branch on the kind is then predictable).  ``scipy_ms`` is the yardstick
    (``linear_sum_assignment`` on the same matrices).
    """
    from dpafsa.allocation.annealing_kernels import anneal_kernel, anneal_small, move_table

    n = 8
    costs = _problems(n, count, seed, noise_m)
    sa = make_allocator("sa")
    rng = np.random.default_rng([seed, n])
    start = np.arange(n, dtype=np.int64)
    table = move_table(n, n)
    thr1, thr2 = sa._thresholds
    moves = 256 * sa.inner_iterations

    def small(t_initial, t_min, thr1=thr1, thr2=thr2):
        # 500 -> 1e-3 and every (t_initial, t_min) with the same ratio give 256 stages.
        return lambda c: anneal_small(
            c,
            start,
            True,
            t_initial,
            sa.cooling,
            sa.inner_iterations,
            t_min,
            thr1,
            thr2,
            np.uint64(7),
            table,
            False,  # every move: this times the anneal itself
        )

    def segment(c_swap, c_reversal):
        return lambda c: anneal_kernel(
            c,
            start.copy(),
            n,
            sa.t_initial,
            sa.cooling,
            sa.inner_iterations,
            sa.t_min,
            c_swap,
            c_reversal,
            np.uint64(7),
        )

    parts = {
        "allocate": lambda c: sa.allocate(c, None, rng=rng),
        "kernel": small(sa.t_initial, sa.t_min),
        "all_rejected": small(sa.t_initial * 1e-12, sa.t_min * 1e-12),
        "all_accepted": small(sa.t_initial * 1e12, sa.t_min * 1e12),
        "kernel_swap_only": small(sa.t_initial, sa.t_min, np.uint64(2**32), np.uint64(2**32)),
        "rng": lambda c: _draw_loop(2 * moves, 7),
        "exp_25600": lambda c: _exp_loop(moves, 0.5),
        "segment_kernel": segment(1 / 3, 2 / 3),
        "segment_swap_only": segment(1.0, 1.0),
        "segment_reversal_only": segment(0.0, 1.0),
        "segment_insertion_only": segment(0.0, 0.0),
        "scipy": linear_sum_assignment,
    }
    for fn in parts.values():  # JIT / cache load outside the timing
        fn(costs[0])
    out = {f"{name}_ms": _median_ms(fn, costs) for name, fn in parts.items()}
    out.update({"n_vehicles": n, "moves": moves, "problems": count})
    return out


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
    parser.add_argument(
        "--sa-breakdown",
        action="store_true",
        help="instead: SA at N = 8 beside scipy, and what its time is made of",
    )
    args = parser.parse_args(argv)
    if args.sa_breakdown:
        result = {"host": host_info(), "sa": bench_sa(seed=args.seed)}
        result["breakdown"] = sa_time_breakdown(seed=args.seed)
        for key in ("sa", "breakdown"):
            print(key)
            for name, value in result[key].items():
                print(
                    f"  {name:<28} {value:.4g}"
                    if isinstance(value, float)
                    else f"  {name:<28} {value}"
                )
        if args.json:
            with open(args.json, "w", encoding="utf-8") as fh:
                json.dump(result, fh, indent=2)
                fh.write("\n")
        return 0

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
