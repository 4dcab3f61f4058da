"""The headline benchmarks of ``dpafsa bench``, as a script.

Usage:  python benchmarks/bench_full_run.py [--json PATH] [--repeats 3] [--quick]

Every figure is printed beside a yardstick measured in the same run (the naive
NumPy loop of benchmarks/naive_reference.py, scipy's linear_sum_assignment) and
the ratio.  Targets (2-core machine): paper-obstacles 120 s static/hungarian-dp
<= 0.1 s, dpaf-sa <= 0.4 s; SA reallocation (N = 8) <= 0.25 ms; step (N = 8)
<= 15 us; 30 x 3 compare on 2 workers <= 10 s; reproduce --trials 30 <= 60 s;
HIL companion cycle p99 <= 2 ms.
"""

from __future__ import annotations

import argparse
import json

from dpafsa.bench.suite import run_benchmarks


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", help="write the results as JSON")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="skip compare, reproduce and HIL")
    args = ap.parse_args()
    results = run_benchmarks(repeats=args.repeats, experiments=not args.quick)
    for r in results:
        print(
            f"{r['name']:44s} median {r['median']:.4g} {r['unit']}  (p99/max {r['p99']:.4g}; "
            f"target {r['target']})  yardstick {r['yardstick_value']:.4g} {r['unit']} "
            f"[{r['yardstick']}]  ratio {r['ratio']:.3g}x"
        )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)


if __name__ == "__main__":
    main()
