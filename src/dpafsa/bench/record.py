"""What every benchmark row carries: its numbers beside a yardstick, and the machine it ran on.

A row (:func:`row`): ``name``, ``median``, ``p99`` (max over repeats where few),
``unit``, ``target``, ``yardstick`` (name), ``yardstick_value`` (same unit),
``ratio`` (yardstick / ours unless given).  :func:`host_info` records the
machine and library versions, so results compare across machines.
"""

from __future__ import annotations

import os
import platform
import time

import numba
import numpy as np

__all__ = ["host_info", "row"]


def row(name, times, unit, target, yardstick, yard_value, *, ratio=None, **extra) -> dict:
    """One result row from repeated ``times`` (``ratio`` defaults to yardstick / median)."""
    med = float(np.median(times))
    return {
        "name": name,
        "median": med,
        "p99": float(np.percentile(times, 99)) if len(times) > 20 else float(np.max(times)),
        "unit": unit,
        "target": target,
        "yardstick": yardstick,
        "yardstick_value": float(yard_value),
        "ratio": float(ratio if ratio is not None else yard_value / med),
        **extra,
    }


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def host_info() -> dict:
    """The machine and library versions a benchmark ran on (to compare results fairly)."""
    import scipy

    from dpafsa import __version__
    from dpafsa.experiments.executors import available_cpus

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return {
        "dpafsa": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "numba": numba.__version__,
        "machine": platform.machine(),
        "cpu": _cpu_model(),
        "cpus": available_cpus(),
        "load_1min": load,
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
