"""Allocation at scale: exact-sparse warm/cold versus scipy; optionally the paper's SA gap.

Usage:  python benchmarks/bench_scale.py [--sizes 1000 4096 10000] [--repeats N] [--sa]
        [--json PATH]
(the code lives in ``dpafsa.bench.scale`` so ``dpafsa bench --scale`` can share it).
"""

import sys

from dpafsa.bench.scale import main

if __name__ == "__main__":
    sys.exit(main())
