"""One Monte Carlo trial: its task, its run, its record, and the code fingerprint.

:func:`run_trial` is what every executor (local processes, Dask) runs; a
record's :func:`deterministic_view` is what bit-identity is judged on;
:func:`code_fingerprint` names the numerical code a worker runs, so results
from different code are never mixed.  Split from
:mod:`dpafsa.experiments.montecarlo` (which re-exports these names).
"""

from __future__ import annotations

import functools
import hashlib
import json
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dpafsa import __version__

TRIAL_SCHEMA = "dpafsa.trial/1"
#: Spacing of the stored E(t) curve [s].
CURVE_DT_S = 0.5
#: Keys of a trial document that depend on the wall clock (left out when comparing runs).
NONDETERMINISTIC_METRICS = ("alloc_ms_median", "alloc_ms_p99")


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class TrialTask:
    """Everything one trial needs (picklable; no files, so remote workers can run it).

    scenario_yaml : the resolved scenario text (``scenario.yaml``).
    method : method preset name; seed : root seed; trial : trial index k.
    curve_dt_s : spacing of the stored E(t) curve [s].
    """

    scenario_yaml: str
    method: str
    seed: int
    trial: int
    curve_dt_s: float = CURVE_DT_S


def trial_config(scenario_yaml: str, *, method: str, seed: int, trial: int):
    """The :class:`ScenarioConfig` of one trial: ``scenario_yaml`` with run.method/seed/trial.

    The text is validated once per (text, method) and process (:func:`_method_config`);
    a trial's config is that one with its run.seed and run.trial set (no validator reads
    either; both are checked >= 0 here, and anything else goes through the full
    validation, which gives the one-line error).
    """
    seed, trial = int(seed), int(trial)
    if seed < 0 or trial < 0:
        from dpafsa.scenario import validate_scenario

        overrides = [f"run.method={method}", f"run.seed={seed}", f"run.trial={trial}"]
        return validate_scenario(
            _scenario_data(scenario_yaml), source="scenario.yaml", overrides=overrides
        )
    base = _method_config(scenario_yaml, method)
    run = base.run.model_copy(update={"seed": seed, "trial": trial})
    return base.model_copy(update={"run": run})


@functools.lru_cache(maxsize=16)
def _method_config(scenario_yaml: str, method: str):
    """``scenario_yaml`` validated with run.method = ``method`` (frozen, so shared)."""
    from dpafsa.scenario import validate_scenario

    return validate_scenario(
        _scenario_data(scenario_yaml), source="scenario.yaml", overrides=[f"run.method={method}"]
    )


@functools.lru_cache(maxsize=8)
def _scenario_data(scenario_yaml: str) -> Any:
    """The parsed (not validated) mapping of a resolved scenario text, parsed once per process.

    Every trial of an experiment runs from the same text, and parsing it with
    the pure-Python YAML loader cost more than half of a millisecond-scale
    trial.  The cached mapping is shared: it is never mutated
    (:func:`~dpafsa.scenario.validate_scenario` validates a deep copy).  A
    sweep's workers alternate between a few points' texts, so a few entries
    suffice; the size bounds the memory a long-lived Dask worker keeps.
    """
    from dpafsa.scenario.io import parse_yaml

    return parse_yaml(scenario_yaml, source="scenario.yaml")


def run_trial(task: TrialTask) -> dict[str, Any]:
    """Run one trial; return its JSON-ready record (the content of its trial file).

    Pure: the result depends only on ``task`` (apart from ``timing`` and the
    wall-clock allocation times), whatever process or machine runs it.
    """
    from dpafsa.experiments.runner import run_config

    cfg = trial_config(task.scenario_yaml, method=task.method, seed=task.seed, trial=task.trial)
    outcome = run_config(cfg)
    doc = outcome.metrics_document()
    traj = outcome.result.trajectory
    big_e = outcome.error_m  # E(t), computed once with the metrics
    t = np.asarray(traj.t, dtype=float)
    idx = _curve_indices(t, task.curve_dt_s)
    return {
        "schema": TRIAL_SCHEMA,
        **doc,
        "seed_sequence": {"entropy": int(task.seed), "spawn_key": [int(task.trial)]},
        "code": code_fingerprint(),
        "initial_positions_m": np.asarray(traj.p[0], dtype=float).tolist(),
        "error_curve": {
            "t_s": t[idx].tolist(),
            "E_m": [None if not np.isfinite(x) else float(x) for x in big_e[idx]],
        },
    }


def _curve_indices(t: np.ndarray, dt_s: float) -> np.ndarray:
    """Sample indices about ``dt_s`` apart, always including the first and last sample."""
    if t.size < 2:
        return np.arange(t.size)
    step = float(np.median(np.diff(t)))
    stride = max(1, int(round(dt_s / step))) if step > 0 else 1
    idx = np.arange(0, t.size, stride)
    if idx[-1] != t.size - 1:
        idx = np.append(idx, t.size - 1)
    return idx


def deterministic_view(record: dict) -> dict:
    """A trial record without its wall-clock parts (``timing``, allocation times).

    Two runs of the same task, on any executor, give equal views.
    """
    out = {k: v for k, v in record.items() if k != "timing"}
    if isinstance(out.get("metrics"), dict):
        out["metrics"] = {
            k: v for k, v in out["metrics"].items() if k not in NONDETERMINISTIC_METRICS
        }
    return out


#: The parts of the package a trial's numbers depend on (paths relative to ``dpafsa/``; a
#: folder ends in ``/``): the numerical core, the scenario builder and the Monte Carlo engine.
#: Everything else (CLI, API, figures, reports, benchmarks, HIL, the reproduce studies'
#: presentation) is left out, so editing it keeps saved results resumable.  A new package
#: that changes numbers must be added here (tests/test_fingerprint.py checks that every
#: package is either here or named as presentation there).
NUMERICAL_SOURCES = (
    "__init__.py",
    "types.py",
    "methods.py",
    "policies.py",
    "dynamics/",
    "formation/",
    "allocation/",
    "fields/",
    "control/",
    "safety/",
    "sensing/",
    "numerics/",
    "sim/",
    "envs/",
    "metrics/",
    "scenario/",
    "experiments/__init__.py",
    "experiments/calibration/",
    "experiments/executors.py",
    "experiments/montecarlo.py",
    "experiments/results_folder.py",
    "experiments/run_folder.py",
    "experiments/runner.py",
    "experiments/stats.py",
    "experiments/sweep.py",
    "experiments/trials.py",
)


def code_fingerprint() -> dict[str, str]:
    """What the numbers of a trial depend on besides its task, computed once per process.

    Returns ``{"dpafsa", "source_sha256", "python", "numpy", "scipy", "numba",
    "sha256"}`` (plus ``"plugins"`` when plug-ins are installed): the package
    version, a SHA-256 over the dpafsa ``.py`` sources of
    :data:`NUMERICAL_SOURCES` (not the CLI, figures, reports, benchmarks or
    HIL), the library versions, the plug-in
    distributions and versions, and one hash over all of them.  The sources are
    read from disk once, so editing them while a run is going on can go
    unnoticed (fingerprints are meant to catch different installs, e.g. on Dask
    workers).
    """
    return dict(_code_fingerprint())


@functools.cache
def _code_fingerprint() -> dict[str, str]:
    import numba
    import scipy

    import dpafsa

    parts = {
        "dpafsa": __version__,
        "source_sha256": source_sha256(Path(dpafsa.__file__).resolve().parent),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "numba": numba.__version__,
        "highspy": _highspy_version(),
    }
    from dpafsa.methods import PLUGINS

    if PLUGINS:  # installed plug-ins (their distribution versions) change the numbers too
        parts["plugins"] = ", ".join(f"{k}={v}" for k, v in sorted(PLUGINS.items()))
    parts["sha256"] = sha256_text(json.dumps(parts, sort_keys=True))
    return parts


def source_sha256(root: Path) -> str:
    """SHA-256 over the numerical ``.py`` sources under ``root`` (the ``dpafsa`` folder).

    Each file of :data:`NUMERICAL_SOURCES` contributes its relative path and its
    bytes, in sorted order; no other file counts.
    """
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        if rel.startswith(NUMERICAL_SOURCES):
            h.update(rel.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def _highspy_version() -> str:
    """HiGHS (highspy) decides the MILP plans, so its version is part of the fingerprint."""
    try:
        from importlib.metadata import version

        return version("highspy")
    except Exception:  # noqa: BLE001 - not installed: MILP unavailable, nothing to pin
        return "none"


def code_mismatch(theirs: Any, ours: dict) -> str | None:
    """Which parts of two fingerprints differ, as text (None if equal)."""
    if not isinstance(theirs, dict):
        return "no code fingerprint"
    if theirs.get("sha256") == ours["sha256"]:
        return None
    keys = [k for k in ours if k != "sha256" and theirs.get(k) != ours[k]]
    labels = {"source_sha256": "dpafsa sources"}
    return ", ".join(f"{labels.get(k, k)} {theirs.get(k)!s:.12} vs {ours[k]!s:.12}" for k in keys)
