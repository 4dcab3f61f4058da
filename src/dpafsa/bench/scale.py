"""Allocation at scale: exact-sparse versus scipy, and the paper's SA versus the optimum.

Run ``python benchmarks/bench_scale.py [--sizes 1000 4096 10000] [--json PATH]``.

:func:`bench_scale` times one reallocation of ``exact-sparse`` through
``allocate_points`` (no dense matrix) at each N: **warm** (the previous call's
result and prices, after every vehicle moved 1 m in a random direction) and
**cold** (a fresh allocator on the same positions), beside scipy's dense
``linear_sum_assignment`` on the same problem where that can run (N <=
``scipy_max_n``; its time excludes building the matrix, which is reported
separately), with the ratio.  Slots: the ``grid`` shape, 8 m apart (as
``large-swarm``); vehicles scattered about their slots (sigma 3 m).  Then two
**shape changes** from the converged grid (to a 6 m grid and to ``rings``),
one cold call each, beside scipy and beside the k-NN cold start (the solver
without its auction seed) where those can run.

:func:`sa_at_scale` measures the paper's SA (Table 2 schedule, allocation/
annealing.py) against the exact optimum for growing N, in three situations:
**start** (the vehicles in a 6 m start grid, slots in an 8 m grid, no warm
start: ``large-swarm`` at t = 0, where vehicle i starts near slot i),
**shuffled** (the same, vehicles numbered at random: the identity warm start
is a random assignment, as after a shape change) and **steady**
(warm-started from the optimum of the previous call, after a 1 m move), and
optionally a schedule
with ``inner_iterations`` scaled by N / 8 (same moves per vehicle as the
paper's N = 8).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from dpafsa.allocation import cost_matrix, make_allocator
from dpafsa.allocation.sparse_assignment import solve_points
from dpafsa.bench.record import host_info
from dpafsa.formation.slots import make_slots

__all__ = ["bench_scale", "bench_swarm10k", "main", "sa_at_scale", "swarm10k_line"]

_SPACING_M = 8.0
_SCATTER_M = 3.0
_STEP_M = 1.0


def _unit_steps(rng: np.random.Generator, n: int, step_m: float) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    return step_m * d / np.linalg.norm(d, axis=1, keepdims=True)


def _relative(p: np.ndarray) -> np.ndarray:
    return p - p.mean(axis=0)


def bench_scale(
    sizes: Sequence[int] = (1000, 4096, 10_000),
    repeats: int = 5,
    *,
    seed: int = 0,
    scipy_max_n: int = 4096,
    scipy_repeats: int = 2,
    change_max_n: int = 10_000,
    knn_change_max_n: int = 1000,
) -> list[dict]:
    """Warm and cold reallocation time of ``exact-sparse`` beside scipy's.

    Parameters
    ----------
    sizes : sequence of int
        Swarm sizes N (S = N slots).
    repeats : int
        Timed warm calls (a 1 m move before each) and cold calls per size.
    seed : int
        Seed of the positions.
    scipy_max_n : int
        Largest N at which the dense scipy solve is timed (``None`` above).
    scipy_repeats : int
        Timed scipy solves per size.
    change_max_n : int
        Largest N at which the shape-change calls are timed.
    knn_change_max_n : int
        Largest N at which the shape changes are also solved with the k-NN
        cold start (``cold_start="knn"``, the solver before the auction seed;
        measured 17.6 s at N = 4,096 on the 6 m grid, ~8 min at 10,000).

    Returns
    -------
    list of dict
        One row per N: ``n``, ``warm_ms`` / ``cold_ms`` (median), ``warm_max_ms``,
        ``scipy_ms`` (median solve) and ``scipy_matrix_ms`` (building the Eq. 4
        matrix), ``scipy_over_warm`` / ``scipy_over_cold`` (time ratios),
        ``change_ms`` / ``scipy_change_ms`` / ``change_status`` (one cold call
        after a shape change: converged on the 8 m grid, new slots a 6 m grid),
        ``changes`` (per shape change "grid6" and "rings": ``ms``, ``status``,
        ``cold_start``, ``scipy_ms``, ``knn_ms``, ``exact``),
        ``exact`` (every checked call equal to scipy's total to 1e-9
        relative, None where scipy did not run), ``warm_augmentations``,
        ``warm_rounds``, ``certified`` (all calls).
    """
    if repeats < 1:
        raise ValueError(f"repeats: must be >= 1, got {repeats!r}")
    rows = []
    for n in sizes:
        n = int(n)
        rng = np.random.default_rng([seed, n])
        y = make_slots("grid", n, spacing_m=_SPACING_M)
        p = y + rng.normal(0.0, _SCATTER_M, size=y.shape) + np.array([250.0, -80.0, 40.0])
        warm_alloc = make_allocator("exact-sparse")
        # untimed first call: compiles (or loads) the kernels and makes the warm start
        res = warm_alloc.allocate_points(_relative(p), y, None)
        warm_t, cold_t, augs, rounds, certified = [], [], [], [], True
        scipy_t, matrix_t, exact = [], [], []
        for r in range(repeats):
            p = p + _unit_steps(rng, n, _STEP_M)
            x = _relative(p)
            t0 = time.perf_counter()
            res = warm_alloc.allocate_points(x, y, res.slot_of)
            warm_t.append(time.perf_counter() - t0)
            augs.append(res.info["augmentations"])
            rounds.append(res.info["rounds"])
            certified &= bool(res.info["certified"]) and bool(res.info["warm"])
            cold_alloc = make_allocator("exact-sparse")
            t0 = time.perf_counter()
            cold = cold_alloc.allocate_points(x, y, None)
            cold_t.append(time.perf_counter() - t0)
            certified &= bool(cold.info["certified"])
            if n <= scipy_max_n and r < scipy_repeats:
                t0 = time.perf_counter()
                cost, _ = cost_matrix(p, y)
                matrix_t.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                ri, ci = linear_sum_assignment(cost)
                scipy_t.append(time.perf_counter() - t0)
                best = float(cost[ri, ci].sum())
                tol = 1e-9 * max(1.0, best)
                exact.append(abs(res.cost - best) <= tol and abs(cold.cost - best) <= tol)
        changes = {}
        if n <= change_max_n:
            changes = _shape_changes(y, rng, scipy=n <= scipy_max_n, knn=n <= knn_change_max_n)
            for c in changes.values():
                certified &= c["status"] in ("ok", "fallback")
                if c["exact"] is not None:
                    exact.append(c["exact"])
        grid6 = changes.get("grid6", {})
        warm_ms = float(np.median(warm_t) * 1e3)
        cold_ms = float(np.median(cold_t) * 1e3)
        scipy_ms = float(np.median(scipy_t) * 1e3) if scipy_t else None
        rows.append(
            {
                "n": n,
                "warm_ms": warm_ms,
                "warm_max_ms": float(np.max(warm_t) * 1e3),
                "cold_ms": cold_ms,
                "scipy_ms": scipy_ms,
                "scipy_matrix_ms": float(np.median(matrix_t) * 1e3) if matrix_t else None,
                "scipy_over_warm": scipy_ms / warm_ms if scipy_ms else None,
                "scipy_over_cold": scipy_ms / cold_ms if scipy_ms else None,
                "change_ms": grid6.get("ms"),
                "change_status": grid6.get("status"),
                "scipy_change_ms": grid6.get("scipy_ms"),
                "changes": changes,
                "exact": bool(all(exact)) if exact else None,
                "warm_augmentations": float(np.median(augs)),
                "warm_rounds": float(np.median(rounds)),
                "certified": bool(certified),
                "calls": repeats,
            }
        )
    return rows


def _shape_changes(y: np.ndarray, rng: np.random.Generator, *, scipy: bool, knn: bool) -> dict:
    """One cold call per shape change from the converged 8 m grid ``y`` (untimed compile done).

    "grid6": new slots a 6 m grid; "rings": the ``rings`` shape at 8 m (the
    swarm-10k change).  Each beside scipy's dense solve (``scipy``) and the
    k-NN cold start (``knn``) where asked.
    """
    n = len(y)
    p_conv = y + rng.normal(0.0, 0.3, size=y.shape)
    out = {}
    for name, y_new in (
        ("grid6", make_slots("grid", n, spacing_m=6.0)),
        ("rings", make_slots("rings", n, spacing_m=_SPACING_M)),
    ):
        x = _relative(p_conv)
        t0 = time.perf_counter()
        chg = make_allocator("exact-sparse").allocate_points(x, y_new, None)
        row = {"ms": (time.perf_counter() - t0) * 1e3, "status": str(chg.status),
               "cold_start": chg.info.get("cold_start"), "scipy_ms": None, "knn_ms": None,
               "exact": None}  # fmt: skip
        if knn:
            t0 = time.perf_counter()
            slow = solve_points(x, y_new, cold_start="knn")
            row["knn_ms"] = (time.perf_counter() - t0) * 1e3
            row["exact"] = bool(abs(slow.cost - chg.cost) <= 1e-9 * chg.cost)
        if scipy:
            cost, _ = cost_matrix(p_conv, y_new)
            t0 = time.perf_counter()
            ri, ci = linear_sum_assignment(cost)
            row["scipy_ms"] = (time.perf_counter() - t0) * 1e3
            row["exact"] = bool(abs(chg.cost - float(cost[ri, ci].sum())) <= 1e-9 * chg.cost)
        out[name] = row
    return out


def sa_at_scale(
    sizes: Sequence[int] = (8, 16, 32, 64, 128, 256, 1000),
    trials: int = 3,
    *,
    seed: int = 0,
    scaled: bool = True,
    scaled_max_n: int = 1000,
) -> list[dict]:
    """Gap of the paper's SA to the exact optimum and its time, for growing N.

    Parameters
    ----------
    sizes : sequence of int
        Swarm sizes N (S = N).
    trials : int
        Problems per (N, situation).
    seed : int
        Seed of the positions and of SA's generator.
    scaled : bool
        Also run SA with ``inner_iterations = 100 * N / 8`` (moves per vehicle
        of the paper's N = 8 schedule) up to ``scaled_max_n``.

    Returns
    -------
    list of dict
        One row per (schedule, situation, N): ``schedule`` ("paper" or
        "scaled"), ``situation`` ("start", "shuffled", "steady"), ``n``, ``moves``,
        ``gap_pct_mean`` / ``gap_pct_max`` (100 (SA - opt) / opt),
        ``optimal`` (fraction of trials at the optimum), ``kept_start``
        (fraction returning the warm start unchanged), ``sa_ms`` (mean
        time per call), ``exact_ms`` (``exact-sparse`` on the same matrix).
    """
    rows = []
    for n in sizes:
        n = int(n)
        schedules = [("paper", 100)]
        if scaled and n <= scaled_max_n and n > 8:
            schedules.append(("scaled", int(round(100 * n / 8))))
        for situation in ("start", "shuffled", "steady"):
            for label, inner in schedules:
                sa = make_allocator("sa", inner_iterations=inner)
                gaps, t_sa, t_ex, moves, kept = [], [], [], 0, []
                for t in range(trials):
                    rng = np.random.default_rng([seed, n, t])
                    y = make_slots("grid", n, spacing_m=_SPACING_M)
                    if situation in ("start", "shuffled"):
                        p = make_slots("grid", n, spacing_m=6.0) + np.array([0.0, 0.0, -10.0])
                        p = p + rng.normal(0.0, 2.0, size=p.shape)
                        if situation == "shuffled":
                            p = p[rng.permutation(n)]
                        previous = None
                    else:
                        p = y + rng.normal(0.0, _SCATTER_M, size=y.shape)
                        c0, _ = cost_matrix(p, y)
                        previous = linear_sum_assignment(c0)[1].astype(np.int64)
                        p = p + _unit_steps(rng, n, _STEP_M)
                    cost, _ = cost_matrix(p, y)
                    exact = make_allocator("exact-sparse")
                    exact.allocate(cost, previous)  # compile / load outside the timing
                    t0 = time.perf_counter()
                    opt = exact.allocate(cost, previous)
                    t_ex.append(time.perf_counter() - t0)
                    sa.allocate(cost, previous, rng=np.random.default_rng(1))  # compile
                    t0 = time.perf_counter()
                    res = sa.allocate(cost, previous, rng=np.random.default_rng([seed, t]))
                    t_sa.append(time.perf_counter() - t0)
                    moves = res.n_evals
                    gaps.append(100.0 * (res.cost - opt.cost) / opt.cost)
                    start = np.arange(n) if previous is None else previous
                    kept.append(bool(np.array_equal(res.slot_of, start)))
                g = np.asarray(gaps)
                rows.append(
                    {
                        "schedule": label,
                        "situation": situation,
                        "n": n,
                        "moves": int(moves),
                        "gap_pct_mean": float(g.mean()),
                        "gap_pct_max": float(g.max()),
                        "optimal": float(np.mean(g <= 1e-7)),
                        "kept_start": float(np.mean(kept)),
                        "sa_ms": float(np.mean(t_sa) * 1e3),
                        "exact_ms": float(np.mean(t_ex) * 1e3),
                    }
                )
    return rows


def _fmt(x, spec):
    width = spec.split(".")[0]
    return format("-", f">{width}") if x is None else format(x, spec)


def bench_swarm10k(t_flight_s: float | None = None) -> dict:
    """Wall time and peak memory of ``swarm-10k`` (whole run by default: both shape changes).

    Runs ``dpafsa run swarm-10k`` in a fresh process (what a user runs, numba
    caches loaded), summary only; peak memory is that process's maximum RSS.
    ``t_flight_s`` shortens the flight (the first shape change is at 40 s).
    ``realtime_factor`` = simulated time / the simulation's wall time (>= 1:
    faster than real time); ``alloc_ms_median`` / ``alloc_ms_p99`` and
    ``alloc_s_total`` are the reallocations' share.
    """
    import resource
    import subprocess
    import tempfile
    import time
    from pathlib import Path

    exe = Path(sys.executable).with_name("dpafsa")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "dpafsa.cli"]
    with tempfile.TemporaryDirectory() as tmp:
        cmd += ["run", "swarm-10k", "--summary-only", "--out", str(Path(tmp) / "r")]
        if t_flight_s is not None:
            cmd += ["--set", f"sim.t_end_s={t_flight_s}"]
        before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        wall = time.perf_counter() - t0
        peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
        if proc.returncode != 0:
            raise RuntimeError(f"swarm-10k run failed: {(proc.stderr or proc.stdout)[-300:]}")
        doc = json.loads((Path(tmp) / "r" / "metrics.json").read_text())
        cfg_text = (Path(tmp) / "r" / "scenario.yaml").read_text()
    import yaml

    sim = yaml.safe_load(cfg_text)["sim"]
    t_end, dt = float(sim["t_end_s"]), float(sim["dt_s"])
    timing = doc["timing"]
    sim_s = timing["wall_time_s"]
    n_alloc = timing.get("n_allocations") or 0
    return {
        "t_flight_s": t_end,
        "wall_s": wall,
        "sim_s": sim_s,
        "realtime_factor": t_end / sim_s,
        "per_step_ms": sim_s / round(t_end / dt) * 1e3,
        "n_allocations": n_alloc,
        "alloc_ms_median": timing.get("alloc_ms_median"),
        "alloc_ms_p99": timing.get("alloc_ms_p99"),
        "peak_rss_mb": max(peak, before) / 1024.0,
        "status": doc.get("status"),
    }


def swarm10k_line(r: dict) -> str:
    """One line summing up :func:`bench_swarm10k`'s result (``dpafsa bench --scale``)."""
    return (
        f"swarm-10k, {r['t_flight_s']:g} s of flight with two shape changes: simulation "
        f"{r['sim_s']:.1f} s ({r['realtime_factor']:.2f}x real time; process "
        f"{r['wall_s']:.1f} s), peak memory {r['peak_rss_mb']:.0f} MB, "
        f"{r['per_step_ms']:.1f} ms per control step incl. {r['n_allocations']} "
        f"reallocations (median {r['alloc_ms_median']:.0f} ms, p99 "
        f"{r['alloc_ms_p99']:.0f} ms)"
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the process exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 4096, 10_000])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--change-max-n", type=int, default=10_000, help="largest N of the shape-change calls"
    )
    parser.add_argument(
        "--knn-change-max-n",
        type=int,
        default=1000,
        help="largest N at which the shape changes are also timed with the k-NN cold start",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--sa", action="store_true", help="also measure SA against the optimum")
    parser.add_argument("--sa-sizes", type=int, nargs="+", default=[8, 16, 32, 64, 128, 256, 1000])
    parser.add_argument("--json", type=str, default=None, help="also write the results here")
    args = parser.parse_args(argv)
    host = host_info()
    print(f"{host['cpu']}, {host['cpus']} cpus, load {host['load_1min']}")
    rows = bench_scale(
        args.sizes,
        args.repeats,
        seed=args.seed,
        change_max_n=args.change_max_n,
        knn_change_max_n=args.knn_change_max_n,
    )
    head = (
        f"{'N':>6} {'warm ms':>8} {'max':>7} {'cold ms':>8} {'scipy ms':>9} "
        f"{'(matrix)':>9} {'scipy/warm':>10} {'change ms':>10} {'scipy chg':>10} "
        f"{'exact':>6} {'augs':>6}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        print(
            f"{r['n']:>6} {r['warm_ms']:>8.1f} {r['warm_max_ms']:>7.1f} {r['cold_ms']:>8.1f} "
            f"{_fmt(r['scipy_ms'], '9.1f')} {_fmt(r['scipy_matrix_ms'], '9.1f')} "
            f"{_fmt(r['scipy_over_warm'], '10.1f')} {_fmt(r['change_ms'], '10.0f')} "
            f"{_fmt(r['scipy_change_ms'], '10.0f')} {str(r['exact']):>6} "
            f"{r['warm_augmentations']:>6.0f}"
        )
    print()
    head = (
        f"{'N':>6} {'shape change':<14} {'ms':>9} {'start':>8} {'k-NN start ms':>14} "
        f"{'scipy ms':>9} {'scipy/ours':>10} {'exact':>6}"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        for name, c in r["changes"].items():
            ratio = c["scipy_ms"] / c["ms"] if c["scipy_ms"] else None
            print(
                f"{r['n']:>6} {'8 m grid -> ' + name:<14} {c['ms']:>9.0f} "
                f"{str(c['cold_start']):>8} {_fmt(c['knn_ms'], '14.0f')} "
                f"{_fmt(c['scipy_ms'], '9.0f')} {_fmt(ratio, '10.1f')} {str(c['exact']):>6}"
            )
    out = {"host": host, "results": rows}
    if args.sa:
        sa_rows = sa_at_scale(args.sa_sizes, seed=args.seed)
        out["sa"] = sa_rows
        print()
        head = (
            f"{'schedule':<8} {'situation':<9} {'N':>5} {'moves':>9} {'gap % mean':>10} "
            f"{'max':>7} {'optimal':>8} {'kept':>5} {'SA ms':>9} {'exact ms':>9}"
        )
        print(head)
        print("-" * len(head))
        for r in sa_rows:
            print(
                f"{r['schedule']:<8} {r['situation']:<9} {r['n']:>5} {r['moves']:>9} "
                f"{r['gap_pct_mean']:>10.2f} {r['gap_pct_max']:>7.2f} {r['optimal']:>8.0%} "
                f"{r['kept_start']:>5.0%} "
                f"{r['sa_ms']:>9.1f} {r['exact_ms']:>9.1f}"
            )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=2)
            fh.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
