"""Headline benchmarks of issue 2: a full paper-obstacles run with dpaf-sa, one SA reallocation.

Usage:  python benchmarks/bench_full_run.py [--json PATH] [--repeats 3]
Same numbers as ``dpafsa bench``; targets: full run < 2 s, reallocation < 0.5 ms.
"""

from __future__ import annotations

import argparse
import json

from dpafsa.experiments.bench import run_benchmarks


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--json", help="write the results as JSON")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    results = run_benchmarks(repeats=args.repeats)
    for r in results:
        print(
            f"{r['name']:40s} median {r['median']:.4g} {r['unit']}  "
            f"(p99/max {r['p99']:.4g}; target {r['target']})"
        )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)


if __name__ == "__main__":
    main()
