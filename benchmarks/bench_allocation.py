"""SA versus Hungarian reallocation time and optimality at several N.

Usage:  python benchmarks/bench_allocation.py [--sizes 8 50 200] [--repeats N] [--json PATH]
        python benchmarks/bench_allocation.py --sa-breakdown [--json PATH]
            (SA at N = 8 beside scipy on the same costs, and what the SA time is made of)
(the code lives in ``dpafsa.bench.allocation`` so ``dpafsa bench`` shares it).
"""

import sys

from dpafsa.bench.allocation import main

if __name__ == "__main__":
    sys.exit(main())
