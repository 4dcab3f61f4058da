"""Cost of run.mcap (``dpafsa run --mcap`` beside the same run without it) and of one
live-view ``publish_frame`` at N = 8 with a Foxglove client connected (beside the 50 Hz budget).

Usage:  python benchmarks/bench_logs.py [--repeats N] [--json PATH]
(the code lives in ``dpafsa.bench.logs``).
"""

import sys

from dpafsa.bench.logs import main

if __name__ == "__main__":
    sys.exit(main())
