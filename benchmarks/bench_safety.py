"""Safety filter cost per control step at N = 8 and N = 1,000, beside Clarabel.

Usage:  python benchmarks/bench_safety.py [--sizes 8 1000] [--repeats N] [--json PATH]
(the code lives in ``dpafsa.bench.safety``).
"""

import sys

from dpafsa.bench.safety import main

if __name__ == "__main__":
    sys.exit(main())
