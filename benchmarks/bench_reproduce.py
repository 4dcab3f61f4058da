"""Wall time of ``dpafsa reproduce --trials 30`` into a temporary folder (a benchmark, not a test).

Target: under 10 minutes on a 2-core machine.  Run from the
repository root::

    .venv/bin/python benchmarks/bench_reproduce.py [--trials 30] [--workers N] [--keep DIR]

It calls the installed ``dpafsa`` console script when it exists (what a user
runs, including start-up), otherwise ``python -m dpafsa.cli``, and prints the
wall time, the machine and the per-step times the report records.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGET_S = 600.0


def _command() -> list[str]:
    exe = Path(sys.executable).with_name("dpafsa")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("dpafsa")
    return [found] if found else [sys.executable, "-m", "dpafsa.cli"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--keep", type=Path, default=None, help="write here instead of a temp dir")
    args = ap.parse_args()

    tmp = None
    if args.keep is None:
        tmp = tempfile.mkdtemp(prefix="dpafsa-bench-reproduce-")
        out = Path(tmp) / "reproduce"
    else:
        out = args.keep
    cmd = [*_command(), "reproduce", "--trials", str(args.trials), "--out", str(out)]
    if args.workers is not None:
        cmd += ["--workers", str(args.workers)]
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"$ {' '.join(cmd)}", flush=True)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, check=False)
    wall = time.perf_counter() - t0
    try:
        if proc.returncode != 0:
            print(f"dpafsa reproduce failed with exit status {proc.returncode}", file=sys.stderr)
            return proc.returncode
        steps = json.loads((out / "reproduce.json").read_text())["timings_s"]
        print(f"\nmachine: {platform.machine()}, {cpus} CPUs, Python {platform.python_version()}")
        for name, secs in steps.items():
            print(f"  {name:<34} {secs:8.1f} s")
        rest = wall - steps.get("total before report", wall)
        print(f"  {'report, start-up and exit':<34} {rest:8.1f} s")
        verdict = "meets" if wall < TARGET_S else "MISSES"
        print(
            f"dpafsa reproduce --trials {args.trials}: {wall:.1f} s wall "
            f"({verdict} the < {TARGET_S:.0f} s target)"
        )
        return 0
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
