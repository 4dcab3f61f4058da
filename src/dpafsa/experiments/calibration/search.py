"""The search of a calibration: scenario groups, the Optuna study, resume (:func:`run_calibration`).

Sampler, seeding, storage and resume rules: the package docstring
(:mod:`dpafsa.experiments.calibration`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dpafsa import __version__
from dpafsa.experiments.calibration.fit import (
    TARGET_METRICS,
    CalibrationResult,
    Evaluation,
    better,
    distance,
    distributions,
    evaluation_from_folder,
    method_fits,
    read_evaluations,
    search_overrides,
    value_text,
)
from dpafsa.experiments.calibration.outputs import sensitivity, write_outputs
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
    atomic_write_text,
    open_results_folder,
)
from dpafsa.experiments.run_folder import write_json
from dpafsa.experiments.trials import code_fingerprint, sha256_text
from dpafsa.scenario.calibration import (
    CalibrationSpace,
    CalibrationTargets,
    Target,
    load_space,
    load_targets,
)
from dpafsa.scenario.errors import ScenarioError

__all__ = ["CALIBRATE_KEYS", "SAMPLER", "STUDY_NAME", "ScenarioGroup", "run_calibration"]

EvalCallback = Callable[[Evaluation, Evaluation], None]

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
                    overrides=[*overrides, f"{p.path}={value_text(p, v)}"],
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
        return evaluation_from_folder(number, params, folder, tlist, layout)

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
    for ev in read_evaluations(out, tlist, layout, finished(), evals):
        state["best"] = better(state["best"], ev)

    def record(number: int, params: dict) -> None:
        ev = evaluate(number, params)
        if objectives:
            study.tell(number, [distance(method_fits(ev.fits, m)) for m in objectives])
        else:
            study.tell(number, ev.distance)
        state["ran"] += 1
        state["best"] = better(state["best"], ev)
        if on_evaluation is not None:
            on_evaluation(ev, state["best"])

    # an evaluation left running by an interrupted process: finish it with its parameters
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        record(t.number, dict(t.params))
    dists = distributions(space)
    while len(finished()) < evals:
        n = len(study.get_trials(deepcopy=False))
        study.sampler = optuna.samplers.TPESampler(
            seed=_sampler_seed(seed, n), n_startup_trials=startup
        )
        trial = study.ask(dists)
        record(trial.number, dict(trial.params))

    evaluations = read_evaluations(out, tlist, layout, finished(), evals)
    best = min(evaluations, key=lambda e: (e.distance, e.number))
    sens = sensitivity(evaluations, space, tlist)
    write_outputs(out, manifest, groups, space, tlist, evaluations, best, sens, figures)
    return CalibrationResult(out, best.status, best, evaluations, sens, state["ran"], reused)
