"""The naive NumPy yardstick on its own: fly paper-obstacles with a plain per-step NumPy loop.

Usage:  python benchmarks/naive_reference.py [--method hungarian-dp|static] [--t-end 120]

Prints the naive loop's wall time, dpafsa's for the same flight, their ratio and
the largest position difference between the two trajectories (the loop is in
src/dpafsa/bench/naive.py so that ``dpafsa bench`` can run it too).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dpafsa.bench.naive import naive_run
from dpafsa.scenario import build_problem, load_scenario
from dpafsa.sim import simulate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--method", default="hungarian-dp", choices=("hungarian-dp", "static"))
    ap.add_argument("--t-end", type=float, default=120.0)
    args = ap.parse_args()
    cfg = load_scenario(
        "paper-obstacles", overrides=[f"run.method={args.method}", f"sim.t_end_s={args.t_end}"]
    )
    prob = build_problem(cfg, method=args.method, field=None, rng=None)
    simulate(prob, rng=np.random.default_rng(0))  # JIT caches
    t0 = time.perf_counter()
    res = simulate(prob, rng=np.random.default_rng(0))
    ours = time.perf_counter() - t0
    alloc = "hungarian" if args.method == "hungarian-dp" else "static"
    naive = naive_run(prob, allocation=alloc)
    diff = float(np.max(np.abs(naive["p"] - res.trajectory.p)))
    print(
        f"naive NumPy loop {naive['wall_s']:.3f} s, dpafsa simulate {ours:.3f} s, "
        f"ratio {naive['wall_s'] / ours:.1f}x; max |p_naive - p_dpafsa| = {diff:.3g} m"
    )


if __name__ == "__main__":
    main()
