"""A calibration's configurations: each target's fit, the distance, an evaluation.

The distance and its undefined-value rules are the package docstring's
(:mod:`dpafsa.experiments.calibration`); an :class:`Evaluation` is derived from its
finished compare folders only, so a resumed calibration reads the same numbers back.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from dpafsa.experiments.results_folder import ExperimentError
from dpafsa.experiments.trials import NONDETERMINISTIC_METRICS
from dpafsa.metrics import SUMMARY_KEYS
from dpafsa.scenario.calibration import CalibrationSpace, Parameter, Target
from dpafsa.scenario.errors import ScenarioError

__all__ = [
    "CENSORED_METRICS",
    "TARGET_METRICS",
    "UNDEFINED_PENALTY",
    "CalibrationResult",
    "Evaluation",
    "TargetFit",
    "better",
    "distance",
    "distributions",
    "evaluation_from_folder",
    "method_fits",
    "ranked_by_method",
    "read_evaluations",
    "search_overrides",
    "target_fit",
    "value_text",
]

#: z of a trial whose metric is undefined (e.g. never converged): ten tolerances off.
UNDEFINED_PENALTY = 10.0


#: Metrics whose undefined value means "not converged by sim.t_end_s": censored at t_end.
CENSORED_METRICS = ("t_conv_s", "t_settle_s")


#: Metrics a target may name: the deterministic summary metrics of a trial.
TARGET_METRICS = tuple(k for k in SUMMARY_KEYS if k not in NONDETERMINISTIC_METRICS)


@dataclass(frozen=True)
class TargetFit:
    """One target at one configuration: the measured statistic, its z and missing trials.

    ``censored_at_s`` is the run length that replaced the undefined values of a
    time metric (:data:`CENSORED_METRICS`), None when nothing was replaced.
    """

    target: Target
    measured: float | None
    n_missing: int
    n_trials: int
    censored_at_s: float | None = None

    @property
    def z(self) -> float | None:
        """``(measured - value) / tolerance``; None when the statistic is undefined."""
        if self.measured is None:
            return None
        return (self.measured - self.target.value) / self.target.tolerance

    @property
    def z2(self) -> float:
        """The squared miss with the undefined-trial penalty (module docstring)."""
        f = self.n_missing / self.n_trials if self.n_trials else 1.0
        if self.z is None:
            return UNDEFINED_PENALTY**2
        if self.censored_at_s is not None:
            return self.z**2
        return (1.0 - f) * self.z**2 + f * UNDEFINED_PENALTY**2

    @property
    def within(self) -> bool:
        """``|z| <= 1`` with every trial defined (none censored or missing)."""
        return self.z is not None and self.n_missing == 0 and abs(self.z) <= 1.0


def distance(fits: Sequence[TargetFit]) -> float:
    """``sqrt(sum w_i z2_i / sum w_i)`` (module docstring); needs a positive total weight."""
    wsum = sum(f.target.weight for f in fits)
    if wsum <= 0:
        raise ValueError("targets: the total weight must be > 0")
    return math.sqrt(sum(f.target.weight * f.z2 for f in fits) / wsum)


@dataclass(frozen=True)
class Evaluation:
    """One evaluated configuration: its parameters, target fits, distance and compare folder."""

    number: int
    params: dict[str, float | int]
    fits: tuple[TargetFit, ...]
    distance: float
    folder: Path

    @property
    def status(self) -> str:
        """``within_tolerance`` (every target |z| <= 1, none undefined) or ``outside_tolerance``."""
        return "within_tolerance" if all(f.within for f in self.fits) else "outside_tolerance"


@dataclass(frozen=True)
class CalibrationResult:
    """A finished calibration: folder, status of the best, all evaluations, sensitivity."""

    out: Path
    status: str
    best: Evaluation
    evaluations: list[Evaluation]
    sensitivity: list[dict]
    ran: int
    reused: int


def method_fits(fits: Sequence[TargetFit], method: str) -> tuple[TargetFit, ...]:
    """``method``'s target fits, each weighted by its weight (1 where the weight is 0)."""
    out = []
    for f in fits:
        if f.target.method == method:
            w = f.target.weight if f.target.weight > 0 else 1.0
            out.append(replace(f, target=f.target.model_copy(update={"weight": w})))
    return tuple(out)


def ranked_by_method(result: CalibrationResult, method: str) -> CalibrationResult:
    """The same evaluations scored on ``method``'s targets alone (:func:`method_fits`).

    No trial is run: the compares of every evaluation already hold ``method``'s
    trials.  ``sensitivity`` is left empty; ``ran`` is 0.
    """
    evs = []
    for ev in result.evaluations:
        fits = method_fits(ev.fits, method)
        if not fits:
            raise ValueError(f"method {method!r}: no target of the calibration names it")
        evs.append(Evaluation(ev.number, ev.params, fits, distance(fits), ev.folder))
    best = min(evs, key=lambda e: (e.distance, e.number))
    return CalibrationResult(result.out, best.status, best, evs, [], 0, len(evs))


def value_text(p: Parameter, value: float | int) -> str:
    """The --set text of a value; ``repr`` of a float round-trips exactly through YAML."""
    return str(int(value)) if p.int_ else repr(float(value))


def search_overrides(space: CalibrationSpace, params: dict) -> list[str]:
    """The ``--set`` overrides of one configuration of ``space`` (values round-trip exactly)."""
    return [f"{p.path}={value_text(p, params[p.path])}" for p in space.parameters]


def better(best: Evaluation | None, ev: Evaluation) -> Evaluation:
    return ev if best is None or (ev.distance, ev.number) < (best.distance, best.number) else best


def target_fit(target: Target, rows: list[dict], t_end_s: float) -> TargetFit:
    """The target's statistic over the trials of its method (``rows`` of trials.csv)."""
    from dpafsa.experiments.stats import describe

    raw = [r[target.metric] for r in rows if r["method"] == target.method]
    values = [float(v) if v != "" else None for v in raw]
    n_missing = sum(v is None for v in values)
    censored = None
    if target.metric in CENSORED_METRICS and n_missing:
        values = [t_end_s if v is None else v for v in values]
        censored = t_end_s
    value = describe(values)[target.statistic]
    measured = None if value is None else float(value)
    return TargetFit(target, measured, n_missing, len(values), censored)


def evaluation_from_folder(number: int, params: dict, folder: Path, tlist, layout) -> Evaluation:
    """An evaluation derived from its finished compare folders (trials.csv, scenario.yaml)."""
    import csv

    from dpafsa.scenario import load_scenario

    read: dict[str, tuple[list[dict], float]] = {}
    for sub in dict.fromkeys(layout):
        where = folder / sub if sub else folder
        path = where / "trials.csv"
        try:
            with open(path, encoding="utf-8", newline="") as fh:
                rows = list(csv.DictReader(fh))
            t_end_s = float(load_scenario(where / "scenario.yaml").sim.t_end_s)
        except (OSError, ScenarioError) as exc:
            raise ExperimentError(
                f"{where}: {path.name} or scenario.yaml is unreadable ({exc}); delete that "
                "folder and the study.journal beside it to recompute"
            ) from None
        read[sub] = (rows, t_end_s)
    fits = tuple(target_fit(t, *read[sub]) for t, sub in zip(tlist, layout, strict=True))
    return Evaluation(number, dict(params), fits, distance(fits), folder)


def read_evaluations(out, tlist, layout, done: dict, evals: int) -> list[Evaluation]:
    """The first ``evals`` finished evaluations (by number), re-derived from their folders.

    Numbers are Optuna's trial numbers; a failed configuration keeps its number,
    so they may have gaps.
    """
    return [
        evaluation_from_folder(n, dict(done[n].params), out / "evals" / f"{n:04d}", tlist, layout)
        for n in sorted(done)[:evals]
    ]


def distributions(space: CalibrationSpace) -> dict:
    from optuna.distributions import FloatDistribution, IntDistribution

    out = {}
    for p in space.parameters:
        log = p.scale == "log"
        if p.int_:
            out[p.path] = IntDistribution(int(p.low), int(p.high), log=log)
        else:
            out[p.path] = FloatDistribution(p.low, p.high, log=log)
    return out
