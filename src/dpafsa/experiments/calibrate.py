"""Calibration (``dpafsa calibrate``): fit a scenario's open continuous parameters to targets.

A *search space* (:class:`dpafsa.scenario.calibration.CalibrationSpace`:
scenario paths with a range and a scale) and *targets*
(:class:`dpafsa.scenario.calibration.CalibrationTargets`: a statistic of a
Monte Carlo metric of a method, a value, a tolerance and a weight) go in.
Every *evaluation* is one configuration of the parameters, run as a paired
Monte Carlo comparison (:func:`dpafsa.experiments.montecarlo.prepare_compare`)
of the methods the targets name, in its own resumable compare folder, through
the executor given (this process, local workers or Dask; bit-identical).

Distance
--------
For target i with statistic m_i (over the trials of its method), value v_i,
tolerance tol_i and weight w_i, ``z_i = (m_i - v_i) / tol_i`` and::

    distance = sqrt( sum_i w_i z2_i / sum_i w_i ),
    z2_i     = (1 - f_i) z_i^2 + f_i P^2

Undefined values are never silently 0:

- T_Conv and T_Settle of a trial that never converged are *censored* at the
  run length ``sim.t_end_s`` of that evaluation (the true time is longer):
  the statistic is taken over all trials with t_end for those, and
  ``z2_i = z_i^2``.  This keeps the metric monotone (not converging is
  always worse than converging late), which the search needs.
- Any other metric undefined in a fraction f_i of the trials (F_RMSE of a
  run that never converged, D_Min to obstacles without obstacles): the
  statistic is over the defined trials and
  ``z2_i = (1 - f_i) z_i^2 + f_i P^2`` with ``P = UNDEFINED_PENALTY = 10``
  (an undefined trial counts as ten tolerances off; undefined in every
  trial gives ``z2_i = P^2``).

``distance <= 1`` means the weighted RMS miss is within one tolerance;
status ``within_tolerance`` of a configuration means *every* target has
``|z_i| <= 1`` and no undefined (or censored) trial, otherwise
``outside_tolerance``.

Search
------
Optuna's TPE sampler (``TPESampler``: ``startup`` random start-up
evaluations, default 10 as in Optuna, then the Parzen-estimator search; its
other options at Optuna's defaults), one evaluation at a time.  With
``objectives`` (method names, API only) the study is multi-objective: one
distance per named method, over that method's targets (each weighted by its
weight, or 1 where the weight is 0), and TPE searches towards all of them at
once (Optuna's multi-objective TPE); ``distance`` and the best evaluation stay
those of the weighted targets, and :func:`ranked_by_method` re-ranks the same
evaluations for any one method.
Before evaluation n the sampler is rebuilt with the seed
``SeedSequence([seed, n]).generate_state(1)[0]``; TPE ignores running
trials, so the configuration of evaluation n is a function of the seed and
the finished evaluations 0..n-1 only: the same seed and number of
evaluations give the same configurations and distances, whether the run was
interrupted and resumed or not, and whatever executor ran the trials.  The
Monte Carlo root seed of every evaluation is the same ``seed`` (common
random numbers: all configurations fly the same randomised starts, so
differences between them are not sampling noise).

Study storage and resume
------------------------
The study is an Optuna ``JournalStorage`` file (``study.journal``, study
name ``"calibrate"``) in the output folder, opened with
``load_if_exists=True``.  Rerunning the same command resumes: finished
evaluations are read back (not re-run), an evaluation left running by an
interrupted process is finished with its stored parameters (its Monte Carlo
folder resumes at the last finished trial), and ``--evals`` may grow.  A
configuration that is valid at both ends of every range but not in
combination (two searched values constrained together) stops the run with
one line and is marked failed in the study, so that a rerun goes on with the
next configuration.  A
folder whose manifest differs in scenario, space, targets, trials, seed,
field or code is refused with one line.  Concurrent ``dpafsa calibrate``
processes on one folder are not supported: each would treat the other's
running evaluation as interrupted and TPE's suggestions would depend on the
order evaluations finish, so determinism would be lost.  To use many
machines, share the *trials* of each evaluation with ``--scheduler`` (Dask)
instead; that keeps the study sequential and bit-identical.

Results folder
--------------
::

    manifest.json        {"schema": "dpafsa.compare/1", "kind": "calibrate", "scenario",
                          "scenario_sha256", "methods", "field", "trials", "seed", "version",
                          "code", "space": [...], "targets": [...], "sampler"}
    scenario.yaml        the resolved base scenario (parameters at their file values)
    study.journal        the Optuna study (its own format; optuna can open it)
    evals/<n:04d>/       the compare folder of evaluation n
    evaluations.csv      one row per evaluation: eval, status, distance, each parameter,
                         then per target its metric value, z and n_missing
    best.json            {"status", "eval", "distance", "params", "targets": [{label, metric,
                          method, statistic, value, tolerance, weight, measured, z,
                          n_missing}], "folder", "n_evals", "seed", "trials"}
    best_scenario.yaml   the resolved scenario at the best configuration (`dpafsa run` it)
    sensitivity.csv      one row per quantity (distance, each target) x parameter:
                         spearman_rho, spearman_p, n, ped_anova_importance
    sensitivity.json     the same, plus the method notes
    figures/landscape.png  distance vs each parameter (viz.calibration)

Sensitivity: Spearman's rank correlation (:func:`scipy.stats.spearmanr`) of
each target's measured statistic and of the distance with each parameter
over the evaluations where both are defined (None when fewer than 3 or a
constant column), and Optuna's PED-ANOVA importance
(``PedAnovaImportanceEvaluator``: which parameters matter for reaching the
lowest 10 % of the distance, or of a target's ``|z|``; offline, no random
numbers).  fANOVA is not used: Optuna's implementation needs scikit-learn.

Nothing here prints; results are :class:`CalibrationResult` objects.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from dpafsa import __version__
from dpafsa.experiments.executors import Executor, SerialExecutor
from dpafsa.experiments.montecarlo import (
    Progress,
    check_trials,
    parse_methods,
    prepare_compare,
    resolve_scenario,
    run_experiments,
)
from dpafsa.experiments.results_folder import (
    SCHEMA,
    ExperimentError,
    atomic_figure,
    atomic_write_text,
    open_results_folder,
    write_csv,
)
from dpafsa.experiments.run_folder import write_json
from dpafsa.experiments.trials import NONDETERMINISTIC_METRICS, code_fingerprint, sha256_text
from dpafsa.metrics import SUMMARY_KEYS
from dpafsa.scenario.calibration import (
    CalibrationSpace,
    CalibrationTargets,
    Parameter,
    Target,
    load_space,
    load_targets,
)
from dpafsa.scenario.errors import ScenarioError

__all__ = [
    "CALIBRATE_KEYS",
    "TARGET_METRICS",
    "CENSORED_METRICS",
    "UNDEFINED_PENALTY",
    "CalibrationResult",
    "Evaluation",
    "TargetFit",
    "distance",
    "method_fits",
    "ranked_by_method",
    "run_calibration",
    "search_overrides",
]

#: z of a trial whose metric is undefined (e.g. never converged): ten tolerances off.
UNDEFINED_PENALTY = 10.0
#: Metrics whose undefined value means "not converged by sim.t_end_s": censored at t_end.
CENSORED_METRICS = ("t_conv_s", "t_settle_s")
#: Metrics a target may name: the deterministic summary metrics of a trial.
TARGET_METRICS = tuple(k for k in SUMMARY_KEYS if k not in NONDETERMINISTIC_METRICS)
#: Manifest keys that must match for a calibration folder to be resumed.
CALIBRATE_KEYS = (
    "scenario",
    "scenario_sha256",
    "methods",
    "scenarios",
    "field",
    "trials",
    "seed",
    "code",
    "space",
    "targets",
    "sampler",
    "objectives",
)
SAMPLER = "optuna.samplers.TPESampler(seed=SeedSequence([seed, n]), n_startup_trials={startup})"
STUDY_NAME = "calibrate"

EvalCallback = Callable[["Evaluation", "Evaluation"], None]


# ----------------------------------------------------------------------------- distance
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


# ----------------------------------------------------------------------------- helpers
def _value_text(p: Parameter, value: float | int) -> str:
    """The --set text of a value; ``repr`` of a float round-trips exactly through YAML."""
    return str(int(value)) if p.int_ else repr(float(value))


def search_overrides(space: CalibrationSpace, params: dict) -> list[str]:
    """The ``--set`` overrides of one configuration of ``space`` (values round-trip exactly)."""
    return [f"{p.path}={_value_text(p, params[p.path])}" for p in space.parameters]


def _distributions(space: CalibrationSpace) -> dict:
    from optuna.distributions import FloatDistribution, IntDistribution

    out = {}
    for p in space.parameters:
        log = p.scale == "log"
        if p.int_:
            out[p.path] = IntDistribution(int(p.low), int(p.high), log=log)
        else:
            out[p.path] = FloatDistribution(p.low, p.high, log=log)
    return out


def _sampler_description(startup: int) -> str:
    """The sampler and the optuna version (its suggestions may change between versions)."""
    import optuna

    return f"{SAMPLER.format(startup=startup)}, optuna {optuna.__version__}"


def _sampler_seed(seed: int, n: int) -> int:
    return int(np.random.SeedSequence([seed, n]).generate_state(1)[0])


def _check_space_in_scenario(
    scenario, space: CalibrationSpace, source: str, overrides, seed, field
) -> None:
    """Each parameter at its low and its high end must give a valid scenario (one line if not)."""
    for i, p in enumerate(space.parameters):
        for end in ("low", "high"):
            v = getattr(p, end)
            try:
                resolve_scenario(
                    scenario,
                    overrides=[*overrides, f"{p.path}={_value_text(p, v)}"],
                    seed=seed,
                    field=field,
                )
            except ScenarioError as exc:
                raise ScenarioError(
                    source,
                    f"parameters[{i}].{end}",
                    f"{p.path} = {v!r} is not valid in the scenario ({exc.path}: {exc.message})",
                ) from None


@dataclass(frozen=True)
class ScenarioGroup:
    """One scenario an evaluation runs: its targets' methods, resolved file and folders.

    The first group is the scenario ``calibrate`` is given (its compare folder is
    ``evals/NNNN`` itself when it is the only one); a target with ``scenario:`` adds a
    group whose compare folder is ``evals/NNNN/<name>``.
    """

    key: str | None
    spec: str | os.PathLike
    name: str
    yaml: str
    seed: int
    field: str | None
    methods: list[str]
    subfolder: str
    base_file: str


def _scenario_groups(scenario, tlist, overrides, seed, field) -> list[ScenarioGroup]:
    """The scenarios of the targets, the given one first; their names must differ."""
    keys: list[str | None] = [None]
    for t in tlist:
        key = _group_key(t, scenario)
        if key not in keys:
            keys.append(key)
    groups: list[ScenarioGroup] = []
    names: dict[str, int] = {}
    for i, key in enumerate(keys):
        spec = scenario if key is None else key
        cfg, text = resolve_scenario(spec, overrides=overrides, seed=seed, field=field)
        if i == 0:
            seed = int(cfg.run.seed)
        methods = [t.method for t in tlist if _group_key(t, scenario) == key]
        if not methods:  # the given scenario without targets of its own: run what others run
            methods = [t.method for t in tlist]
        methods = parse_methods(list(dict.fromkeys(methods)))
        if cfg.name in names:
            raise ExperimentError(
                f"targets: scenario {spec!s} has the name {cfg.name!r} of another target "
                "scenario; allowed: scenarios with different names"
            )
        names[cfg.name] = i
        multi = len(keys) > 1
        groups.append(
            ScenarioGroup(
                key, spec, cfg.name, text, seed, cfg.run.field, methods,
                subfolder=cfg.name if multi else "",
                base_file="scenario.yaml" if i == 0 else f"scenario.{cfg.name}.yaml",
            )
        )  # fmt: skip
    return groups


def _group_key(target: Target, scenario) -> str | None:
    """The scenario group of a target: None for the scenario calibrate is given."""
    return None if target.scenario in (None, str(scenario)) else target.scenario


def _layout(groups: list[ScenarioGroup], tlist) -> tuple[str, ...]:
    """The compare subfolder (relative to ``evals/NNNN``) of each target."""
    by_key = {g.key: g for g in groups}
    return tuple(by_key[_group_key(t, groups[0].spec)].subfolder for t in tlist)


def _open_study(out: Path, n_objectives: int = 1):
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = JournalStorage(JournalFileBackend(str(out / "study.journal")))
    return optuna.create_study(
        storage=storage, study_name=STUDY_NAME, directions=["minimize"] * n_objectives,
        load_if_exists=True,
    )  # fmt: skip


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


# ----------------------------------------------------------------------------- running
def run_calibration(
    scenario: str | os.PathLike,
    *,
    space: str | os.PathLike | CalibrationSpace,
    targets: str | os.PathLike | CalibrationTargets,
    out: str | os.PathLike,
    evals: int = 50,
    trials: int = 30,
    seed: int | None = None,
    startup: int = 10,
    field: str | None = None,
    overrides: Sequence[str] = (),
    executor: Executor | None = None,
    progress: Progress | None = None,
    on_evaluation: EvalCallback | None = None,
    figures: bool = True,
    objectives: Sequence[str] | None = None,
) -> CalibrationResult:
    """Run (or resume) a calibration of ``space`` to ``targets`` into ``out``.

    Parameters
    ----------
    scenario : built-in name or YAML path; ``overrides`` as for ``--set`` (fixed values).
    space, targets : file paths (see :mod:`dpafsa.scenario.calibration`) or loaded specs.
    out : results folder (created, or resumed if it holds this calibration).
    evals : configurations to evaluate (>= 1); trials : paired trials per method and
        evaluation (>= 1); seed : sampler and Monte Carlo root seed (default: run.seed).
    startup : random evaluations before TPE models the results (>= 1; Optuna's 10).
    field : repulsive field for every method (default: the scenario's run.field).
    executor : where trials run (default :class:`SerialExecutor`); not closed here.
    progress : ``progress(done, total)`` in trials over the whole calibration.
    on_evaluation : ``on_evaluation(evaluation, best_so_far)`` after each new evaluation.
    figures : render ``figures/landscape.png``.
    objectives : methods to search towards at once (a multi-objective study, module
        docstring); each must be named by a target.  None: one objective, the distance.

    Raises
    ------
    ScenarioError : a bad scenario, space or targets file (one line, nothing written).
    ExperimentError : bad options or a folder of another experiment (one line).
    TaskError : a trial raised (finished evaluations and trials stay; re-run resumes).
    """
    from dpafsa.methods import METHODS

    if isinstance(evals, bool) or not isinstance(evals, int) or evals < 1:
        raise ExperimentError(f"--evals must be an integer >= 1, got {evals!r}")
    trials = check_trials(trials)
    if isinstance(startup, bool) or not isinstance(startup, int) or startup < 1:
        raise ExperimentError(f"--startup must be an integer >= 1, got {startup!r}")
    space_source = str(space) if not isinstance(space, CalibrationSpace) else "<space>"
    if not isinstance(space, CalibrationSpace):
        space = load_space(space)
    if not isinstance(targets, CalibrationTargets):
        targets = load_targets(targets, metrics=TARGET_METRICS, methods=list(METHODS))
    tlist = targets.targets
    objectives = tuple(objectives) if objectives else ()
    named = {t.method for t in tlist}
    for m in objectives:
        if m not in named:
            raise ExperimentError(
                f"objectives: {m!r} is not a method of any target; "
                f"allowed: {', '.join(sorted(named))}"
            )
    groups = _scenario_groups(scenario, tlist, overrides, seed, field)
    main = groups[0]
    seed = main.seed
    for g in groups:
        _check_space_in_scenario(g.spec, space, space_source, overrides, seed, field)

    out = Path(out)
    manifest = {
        "schema": SCHEMA,
        "kind": "calibrate",
        "scenario": main.name,
        "scenario_sha256": sha256_text(main.yaml),
        "methods": main.methods,
        "scenarios": [
            {"scenario": g.name, "scenario_sha256": sha256_text(g.yaml), "methods": g.methods}
            for g in groups[1:]
        ],
        "field": main.field,
        "trials": trials,
        "seed": seed,
        "version": __version__,
        "code": code_fingerprint(),
        "space": space.model_dump(mode="json", by_alias=True)["parameters"],
        "targets": targets.model_dump(mode="json", exclude_none=True)["targets"],
        "sampler": _sampler_description(startup),
        **({"objectives": list(objectives)} if objectives else {}),
    }
    old = open_results_folder(out, manifest, compare_keys=CALIBRATE_KEYS)
    out.mkdir(parents=True, exist_ok=True)
    for g in groups:
        spath = out / g.base_file
        if old is None or not spath.exists():
            atomic_write_text(spath, g.yaml)
    if old != manifest:
        write_json(out / "manifest.json", manifest)

    import optuna

    study = _open_study(out, max(1, len(objectives)))
    ex = executor or SerialExecutor()
    per_eval = sum(len(g.methods) for g in groups) * trials
    total = evals * per_eval
    layout = _layout(groups, tlist)

    def evaluate(number: int, params: dict) -> Evaluation:
        folder = out / "evals" / f"{number:04d}"
        exps = []
        for g in groups:
            try:
                exps.append(
                    prepare_compare(
                        g.spec,
                        out=folder / g.subfolder if g.subfolder else folder,
                        methods=g.methods,
                        trials=trials,
                        seed=seed,
                        field=field,
                        overrides=[*overrides, *search_overrides(space, params)],
                        extra={"calibration": {"eval": number, "params": params}},
                    )
                )
            except ScenarioError as exc:
                # valid at each end of every range, invalid in combination: marked FAIL so
                # that a rerun goes on with the next configuration instead of retrying it
                study.tell(number, state=optuna.trial.TrialState.FAIL)
                raise ExperimentError(
                    f"evaluation {number}: {', '.join(search_overrides(space, params))} is not a "
                    f"valid scenario ({exc}); narrow the ranges in the space file, or run "
                    "again to go on with the next configuration"
                ) from None
        base = n_finished() * per_eval

        def inner(done: int, _total: int) -> None:
            if progress is not None:
                progress(min(base + done, total), total)

        run_experiments(exps, ex, progress=inner)
        for exp in exps:
            exp.finalize(figures=False)
        return _evaluation(number, params, folder, tlist, layout)

    def finished() -> dict[int, object]:
        return {
            t.number: t
            for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
        }

    def n_finished() -> int:
        return min(len(finished()), evals)

    reused = n_finished()
    if progress is not None:
        progress(min(reused * per_eval, total), total)
    state: dict = {"ran": 0, "best": None}
    for ev in _read_evaluations(out, tlist, layout, finished(), evals):
        state["best"] = _better(state["best"], ev)

    def record(number: int, params: dict) -> None:
        ev = evaluate(number, params)
        if objectives:
            study.tell(number, [distance(method_fits(ev.fits, m)) for m in objectives])
        else:
            study.tell(number, ev.distance)
        state["ran"] += 1
        state["best"] = _better(state["best"], ev)
        if on_evaluation is not None:
            on_evaluation(ev, state["best"])

    # an evaluation left running by an interrupted process: finish it with its parameters
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        record(t.number, dict(t.params))
    dists = _distributions(space)
    while len(finished()) < evals:
        n = len(study.get_trials(deepcopy=False))
        study.sampler = optuna.samplers.TPESampler(
            seed=_sampler_seed(seed, n), n_startup_trials=startup
        )
        trial = study.ask(dists)
        record(trial.number, dict(trial.params))

    evaluations = _read_evaluations(out, tlist, layout, finished(), evals)
    best = min(evaluations, key=lambda e: (e.distance, e.number))
    sensitivity = _sensitivity(evaluations, space, tlist)
    _write_outputs(out, manifest, groups, space, tlist, evaluations, best, sensitivity, figures)
    return CalibrationResult(out, best.status, best, evaluations, sensitivity, state["ran"], reused)


def _better(best: Evaluation | None, ev: Evaluation) -> Evaluation:
    return ev if best is None or (ev.distance, ev.number) < (best.distance, best.number) else best


def _fit(target: Target, rows: list[dict], t_end_s: float) -> TargetFit:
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


def _evaluation(number: int, params: dict, folder: Path, tlist, layout) -> Evaluation:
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
    fits = tuple(_fit(t, *read[sub]) for t, sub in zip(tlist, layout, strict=True))
    return Evaluation(number, dict(params), fits, distance(fits), folder)


def _read_evaluations(out, tlist, layout, done: dict, evals: int) -> list[Evaluation]:
    """The first ``evals`` finished evaluations (by number), re-derived from their folders.

    Numbers are Optuna's trial numbers; a failed configuration keeps its number,
    so they may have gaps.
    """
    return [
        _evaluation(n, dict(done[n].params), out / "evals" / f"{n:04d}", tlist, layout)
        for n in sorted(done)[:evals]
    ]


# ----------------------------------------------------------------------------- sensitivity
def _quantities(evaluations: list[Evaluation], tlist: Sequence[Target]) -> dict[str, list]:
    q: dict[str, list] = {"distance": [e.distance for e in evaluations]}
    for i, t in enumerate(tlist):
        q[t.label] = [e.fits[i].measured for e in evaluations]
    return q


def _spearman(x: list, y: list) -> tuple[float | None, float | None, int]:
    from scipy import stats as sps

    pairs = [(a, b) for a, b in zip(x, y, strict=True) if b is not None]
    n = len(pairs)
    if n < 3:
        return None, None, n
    xa, ya = np.array(pairs, dtype=float).T
    if np.ptp(xa) == 0 or np.ptp(ya) == 0:
        return None, None, n
    r = sps.spearmanr(xa, ya)
    rho, p = float(r.statistic), float(r.pvalue)
    return (rho if math.isfinite(rho) else None), (p if math.isfinite(p) else None), n


def _ped_anova(evaluations, space, tlist) -> dict[str, dict[str, float] | None]:
    """PED-ANOVA importances of each parameter for low distance and for each target's low |z|."""
    import optuna
    from optuna.importance import PedAnovaImportanceEvaluator, get_param_importances

    dists = _distributions(space)
    study = optuna.create_study(direction="minimize")
    for e in evaluations:
        study.add_trial(
            optuna.trial.create_trial(
                params=e.params,
                distributions=dists,
                value=e.distance,
                user_attrs={"absz": [math.sqrt(f.z2) for f in e.fits]},
            )
        )
    out: dict[str, dict[str, float] | None] = {}
    targets: dict[str, Callable | None] = {"distance": None}
    for i, t in enumerate(tlist):
        targets[t.label] = lambda tr, i=i: tr.user_attrs["absz"][i]
    for name, fn in targets.items():
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                imp = get_param_importances(
                    study, evaluator=PedAnovaImportanceEvaluator(), target=fn, normalize=True
                )
            out[name] = {k: float(v) for k, v in imp.items()}
        except (ValueError, RuntimeError, ZeroDivisionError):
            out[name] = None
    return out


def _sensitivity(evaluations, space, tlist) -> list[dict]:
    quantities = _quantities(evaluations, tlist)
    ped = _ped_anova(evaluations, space, tlist) if len(evaluations) >= 2 else {}
    rows = []
    for name, values in quantities.items():
        for p in space.parameters:
            x = [e.params[p.path] for e in evaluations]
            rho, pval, n = _spearman(x, values)
            imp = (ped.get(name) or {}).get(p.path)
            rows.append(
                {
                    "quantity": name,
                    "parameter": p.path,
                    "spearman_rho": rho,
                    "spearman_p": pval,
                    "n": n,
                    "ped_anova_importance": imp,
                }
            )
    return rows


# ----------------------------------------------------------------------------- outputs
def _target_doc(f: TargetFit) -> dict:
    t = f.target
    return {
        "label": t.label,
        "metric": t.metric,
        "method": t.method,
        "statistic": t.statistic,
        "value": t.value,
        "tolerance": t.tolerance,
        "weight": t.weight,
        "measured": f.measured,
        "z": f.z,
        "n_missing": f.n_missing,
        "censored_at_s": f.censored_at_s,
        "within_tolerance": f.within,
    }


def _write_outputs(
    out, manifest, groups, space, tlist, evaluations, best, sensitivity, figures
) -> None:
    paths = [p.path for p in space.parameters]
    header = ["eval", "status", "distance", *paths]
    for t in tlist:
        header += [t.label, f"{t.label}:z", f"{t.label}:n_missing"]
    rows = []
    for e in evaluations:
        row = [e.number, e.status, e.distance, *(e.params[p] for p in paths)]
        for f in e.fits:
            row += [f.measured, f.z, f.n_missing]
        rows.append(row)
    write_csv(out / "evaluations.csv", header, rows)
    cols = ["quantity", "parameter", "spearman_rho", "spearman_p", "n", "ped_anova_importance"]
    write_csv(out / "sensitivity.csv", cols, ([r[c] for c in cols] for r in sensitivity))
    write_json(
        out / "sensitivity.json",
        {
            "method": {
                "spearman": "scipy.stats.spearmanr of the parameter against the quantity over "
                "the evaluations where the quantity is defined (None if n < 3 or constant)",
                "ped_anova_importance": "optuna PedAnovaImportanceEvaluator (normalized): "
                "importance for reaching the lowest 10 % of the distance or of the target's "
                "|z| (penalised for undefined trials)",
            },
            "n_evals": len(evaluations),
            "rows": sensitivity,
        },
    )
    best_overrides = search_overrides(space, best.params)
    for g in groups:
        _, best_yaml = resolve_scenario(
            out / g.base_file, overrides=best_overrides, seed=manifest["seed"]
        )
        atomic_write_text(out / f"best_{g.base_file}", best_yaml)
    write_json(
        out / "best.json",
        {
            "schema": "dpafsa.calibration/1",
            "status": best.status,
            "eval": best.number,
            "distance": best.distance,
            "params": best.params,
            "overrides": best_overrides,
            "targets": [_target_doc(f) for f in best.fits],
            "folder": best.folder.relative_to(out).as_posix(),
            "n_evals": len(evaluations),
            "trials": manifest["trials"],
            "seed": manifest["seed"],
            "methods": manifest["methods"],
            "undefined_penalty": UNDEFINED_PENALTY,
        },
    )
    if figures:
        _landscape(out, space, evaluations, best)


def _landscape(out: Path, space, evaluations, best) -> None:
    try:
        from dpafsa.viz.calibration import plot_fit_landscape
    except ImportError:  # viz is optional on headless installs; the data files are complete
        return
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    params = [(p.path, p.scale) for p in space.parameters]
    values = {p: [e.params[p] for e in evaluations] for p, _ in params}
    dist = [e.distance for e in evaluations]
    atomic_figure(
        fig_dir / "landscape.png",
        lambda path: plot_fit_landscape(
            params,
            values,
            dist,
            path,
            best_index=evaluations.index(best),
            title=f"calibration: {len(evaluations)} evaluations",
        ),
    )
