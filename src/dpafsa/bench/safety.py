"""Cost of the safety filter per control step, beside Clarabel solving the same QPs.

Run ``python benchmarks/bench_safety.py [--sizes 8 1000] [--repeats N] [--json PATH]``.
Each size gets one seeded state: vehicles scattered through a random dense scene
(:func:`dpafsa.scenario.scenes.random_dense_scene`), speeds up to v_max and nominal
inputs of full magnitude towards a common goal, so that a good share of vehicles
has an active barrier.  Timed, as medians over ``repeats`` calls after untimed
warm-up calls (JIT compilation, cache loading):

- ``kernel_ms``: :func:`~dpafsa.safety.filter_decentralized` alone (the call the
  compiled control step makes), with the candidate pairs given;
- ``pairs_ms``: the KD-tree query for the candidate pairs (0 in all-pairs mode);
- ``filter_ms``: :meth:`SafetyFilter.filter` (pairs, kernel, result object);
- ``clarabel_ms`` (yardstick): the per-vehicle QPs of the vehicles the kernel had
  to solve (``n_qp``), each solved by Clarabel (interior point, SOC for |u| <= a_max),
  excluding the constraint build -- generous to Clarabel; ``max_diff_mps2`` is the
  largest |u_kernel - u_clarabel| over them;
- ``centralized_ms``: the centralized form (one joint Clarabel QP).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence

import numpy as np

from dpafsa.bench.record import host_info
from dpafsa.dynamics import DoubleIntegrator
from dpafsa.safety import N_STATS, SafetyFilter, SafetyParams, candidate_pairs
from dpafsa.safety import barrier as _b
from dpafsa.safety.filter import constraint_rows
from dpafsa.scenario.scenes import random_dense_scene

__all__ = ["bench_safety", "main"]

_WARMUP = 3


def _state(n: int, rng: np.random.Generator):
    """Positions, velocities, nominal inputs and obstacles for a swarm of n."""
    side = max(120.0, 20.0 * np.sqrt(n))  # ~6 neighbours within the default range at N = 1000
    scene = random_dense_scene(
        rng,
        density_per_ha=40.0,
        n_vehicles=1,
        region_min_m=(0.0, 0.0),
        region_max_m=(side, side),
        start_centre_m=(-50.0, -50.0, 10.0),
    )
    obs = scene.obstacles
    p = np.empty((0, 3))
    while p.shape[0] < n:  # rejection: starts outside every obstacle margin
        q = rng.uniform([0.0, 0.0, 2.0], [side, side, 38.0], size=(2 * n, 3))
        if len(obs):
            q = q[obs.distance(q).min(axis=1) > 2.0]
        p = np.vstack([p, q])[:n]
    v = rng.normal(size=(n, 3))
    v *= rng.uniform(0.0, 8.0, size=(n, 1)) / np.linalg.norm(v, axis=1, keepdims=True)
    goal = np.array([side / 2, side / 2, 20.0])
    err = goal - p
    u = 5.0 * err / np.linalg.norm(err, axis=1, keepdims=True)
    return p, v, u, obs


def _median_ms(fn, repeats: int) -> float:
    for _ in range(_WARMUP):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def _vehicle_rows(p, v, alive, flt, pairs, all_pairs):
    """Per-vehicle (rows, rhs) of the decentralized QPs, from the joint constraint rows."""
    prm = flt.params.barrier_params(all_pairs=all_pairs)
    vi, vj, c, b, _h, _e = constraint_rows(p, v, alive, flt.geom, flt.ms, flt.mc, prm, pairs)
    share = np.where(vj >= 0, 0.5, 1.0)
    rows = {i: ([], []) for i in range(len(p))}
    for r in range(len(vi)):
        rows[vi[r]][0].append(c[r])
        rows[vi[r]][1].append(share[r] * b[r])
        if vj[r] >= 0:
            rows[vj[r]][0].append(-c[r])
            rows[vj[r]][1].append(share[r] * b[r])
    return rows


def _clarabel_qps(qps, a_max):
    """Solve each (y, rows, rhs) with Clarabel; returns the solutions."""
    import clarabel
    import scipy.sparse as sp

    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.max_threads = 1
    soc = sp.csc_matrix(np.vstack([np.zeros(3), -np.eye(3)]))
    eye = sp.identity(3, format="csc")
    out = []
    for y, rows, rhs in qps:
        a = sp.vstack([sp.csc_matrix(rows), soc], format="csc")
        cones = [clarabel.NonnegativeConeT(len(rhs)), clarabel.SecondOrderConeT(4)]
        b = np.concatenate([rhs, [a_max, 0.0, 0.0, 0.0]])
        out.append(np.asarray(clarabel.DefaultSolver(eye, -y, a, b, cones, settings).solve().x))
    return out


def _preroll(flt: SafetyFilter, p, v, u_nom, steps: int):
    """Fly ``steps`` filtered steps from low speeds, so the benchmark state has h >= 0
    (as in a run with the filter on); returns the new (p, v)."""
    dyn = DoubleIntegrator(flt.params.v_max_mps, flt.params.a_max_mps2)
    for _ in range(steps):
        p, v, _ = dyn.step(p, v, flt.filter(p, v, u_nom).u, flt.params.dt_s)
    return p, v


def _bench_one(n: int, repeats: int, seed: int) -> dict:
    rng = np.random.default_rng([seed, n])
    p, v, u_nom, obs = _state(n, rng)
    params = SafetyParams(a_max_mps2=5.0, v_max_mps=8.0, ds_uav_m=1.25, ds_obs_m=1.25, dt_s=0.02)
    flt = SafetyFilter(params, obs)
    p, v = _preroll(flt, p, 0.25 * v, u_nom, 50)
    alive = np.ones(n, dtype=bool)
    all_pairs = flt.uses_all_pairs(n)
    geom, ms, mc, prm = flt.kernel_args(n)
    pairs = (
        np.zeros((0, 2), dtype=np.int64)
        if all_pairs
        else candidate_pairs(p, alive, params.range_uav_m)
    )
    u_out = np.empty((n, 3))
    flags = np.empty(n, dtype=np.int64)
    stats = np.zeros(N_STATS)

    def kernel():
        _b.filter_decentralized(p, v, u_nom, alive, geom, ms, mc, prm, pairs, u_out, flags, stats)

    kernel_ms = _median_ms(kernel, repeats)
    stats[:] = 0.0
    kernel()
    pairs_ms = (
        0.0
        if all_pairs
        else _median_ms(lambda: candidate_pairs(p, alive, params.range_uav_m), repeats)
    )
    filter_ms = _median_ms(lambda: flt.filter(p, v, u_nom, alive), repeats)
    solved = np.flatnonzero(flags == _b.FLAG_MODIFIED)
    vrows = _vehicle_rows(p, v, alive, flt, pairs, all_pairs)
    qps = [(u_nom[i], np.array(vrows[i][0]), np.array(vrows[i][1])) for i in solved]
    clar_ms = 0.0
    diff = 0.0
    if qps:
        clar_reps = max(1, min(repeats, 2000 // len(qps)))
        clar_ms = _median_ms(lambda: _clarabel_qps(qps, params.a_max_mps2), clar_reps)
        sols = _clarabel_qps(qps, params.a_max_mps2)
        diff = max(float(np.abs(s - u_out[i]).max()) for s, i in zip(sols, solved, strict=True))
    cen = SafetyFilter(params, obs, mode="centralized")
    cen_res = cen.filter(p, v, u_nom, alive)
    cen_ms = _median_ms(lambda: cen.filter(p, v, u_nom, alive), max(1, min(repeats, 5)))
    n_qp = int(solved.size)
    return {
        "n_vehicles": n,
        "n_obstacles": len(obs),
        "n_pairs": n * (n - 1) // 2 if all_pairs else int(pairs.shape[0]),
        "n_rows": int(stats[_b.STAT_ROWS]),
        "n_qp": n_qp,
        "n_fallback": int(stats[_b.STAT_FALLBACK]),
        "kernel_ms": kernel_ms,
        "pairs_ms": pairs_ms,
        "filter_ms": filter_ms,
        "clarabel_ms": clar_ms,
        "clarabel_per_qp_us": 1e3 * clar_ms / n_qp if n_qp else None,
        "kernel_per_qp_us": 1e3 * kernel_ms / n_qp if n_qp else None,
        "speedup": clar_ms / kernel_ms if kernel_ms > 0 else None,
        "max_diff_mps2": diff,
        "centralized_ms": cen_ms,
        "centralized_status": cen_res.status,
        "centralized_n_modified": cen_res.n_modified,
    }


def bench_safety(
    sizes: Sequence[int] = (8, 1000), repeats: int = 20, *, seed: int = 0
) -> list[dict]:
    """Time the decentralized kernel, the wrapper, Clarabel per vehicle and the centralized QP.

    The state of each size is seeded from ``(seed, N)`` and pre-rolled for 50 filtered
    steps (1 s) from a quarter of its random speeds, so that it lies in the safe set as
    in a run with the filter on.

    Returns
    -------
    list of dict
        One row per size: ``n_vehicles``, ``n_obstacles``, ``n_pairs``, ``n_rows`` (barrier
        constraints built), ``n_qp`` (vehicles whose QP was solved), ``n_fallback``,
        ``kernel_ms``, ``pairs_ms``, ``filter_ms``, ``clarabel_ms``,
        ``clarabel_per_qp_us``, ``kernel_per_qp_us`` (kernel time / n_qp),
        ``speedup`` (clarabel_ms / kernel_ms), ``max_diff_mps2``, ``centralized_ms``,
        ``centralized_status``, ``centralized_n_modified``.
    """
    if repeats < 1:
        raise ValueError(f"repeats: must be >= 1, got {repeats!r}")
    return [_bench_one(int(n), repeats, seed) for n in sizes]


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[8, 1000])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="write rows and host info to this file")
    args = ap.parse_args(argv)
    rows = bench_safety(args.sizes, args.repeats, seed=args.seed)
    cols = [
        "n_vehicles",
        "n_rows",
        "n_qp",
        "n_fallback",
        "kernel_ms",
        "pairs_ms",
        "filter_ms",
        "clarabel_ms",
        "speedup",
        "max_diff_mps2",
        "centralized_ms",
        "centralized_status",
    ]
    print("  ".join(cols))
    for r in rows:
        print("  ".join(f"{r[c]:.4g}" if isinstance(r[c], float) else str(r[c]) for c in cols))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"host": host_info(), "rows": rows}, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
