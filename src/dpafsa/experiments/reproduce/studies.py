"""The studies ``dpafsa reproduce`` runs beside the paper's experiments, as a list of objects.

A study (:class:`Study`) is built from the options of :func:`reproduce` (it
checks its own), then:

1. ``prepare()`` opens (creates or checks) its experiments' folders and returns
   the experiments it needs; they run in the same pool as the paper's Monte
   Carlo (``run_singles`` runs its single runs, if any, beside the paper's);
2. ``finish(main)`` reads its finished experiments (and the paper's runs in
   ``main``) and returns its report section and its part of reproduce.json.

:data:`STUDIES` is the list the driver loops over, in report order (after the
obstacle-rich section).  Adding a study: a class here (or in its own module)
and one entry in :data:`STUDIES`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dpafsa.experiments.reproduce import centre as cen
from dpafsa.experiments.reproduce import safety as saf
from dpafsa.experiments.reproduce.plan import Log, ReproduceError

__all__ = ["STUDIES", "MainRuns", "ReproduceOptions", "Study", "StudyReport", "reopened"]


@dataclass(frozen=True)
class ReproduceOptions:
    """The options of one :func:`~dpafsa.experiments.reproduce.driver.reproduce` (checked)."""

    out: Path
    trials: int
    seed: int
    quick: bool
    #: scenario name -> overrides of every run on it (QUICK_OVERRIDES with ``quick``)
    overrides: Mapping[str, tuple[str, ...]]
    allocation_study: bool = False
    allocation_trials: int | Mapping[str, int] | None = None
    safety_study: bool = False
    safety_scenes: int | None = None
    readings_study: bool = False
    readings: str | Sequence[str] | None = None
    readings_evals: int | None = None
    readings_trials: int | None = None


@dataclass(frozen=True)
class MainRuns:
    """The paper's finished runs, which a study's ``finish`` may read."""

    paper: dict
    #: the paired Monte Carlo compare on paper-obstacles (a montecarlo Experiment, finalized)
    experiment: Any
    #: (scenario, method) -> SingleRun of the paper's single runs
    singles: Mapping[tuple[str, str], Any]
    log: Log


@dataclass(frozen=True)
class StudyReport:
    """What a finished study adds: its report section (or None) and its reproduce.json keys."""

    section: Any
    json: dict[str, Any]


@contextmanager
def reopened(folder: Path, what: str):
    """Name the folder to delete when an experiment's folder does not match (ExperimentError)."""
    from dpafsa.experiments.results_folder import ExperimentError

    try:
        yield
    except ExperimentError as exc:
        raise ExperimentError(f"{exc}; or delete {folder} to redo {what}") from None


class Study:
    """One study of ``dpafsa reproduce`` (the defaults: nothing asked, nothing run)."""

    #: reproduce.json keys written (as None) when the study is not asked for
    json_keys: tuple[str, ...] = ()
    #: its part of the Monte Carlo step's name in the wall-time table, if any (or, for a
    #: ``sequential`` study, its own line there)
    timing_label: str | None = None
    #: runs :meth:`run_sequential` after the Monte Carlo (a search, not a pool of runs)
    sequential: bool = False

    def __init__(self, options: ReproduceOptions) -> None:
        self.options = options
        self.experiments: list = []

    @property
    def asked(self) -> bool:
        """Whether the options ask for this study."""
        return True

    @property
    def command_options(self) -> str:
        """Its options on the report's command line (``" --flag"`` or "")."""
        return ""

    def prepare(self) -> list:
        """Open its experiments (create or check the folders; run nothing) and return them."""
        return []

    def run_singles(self, executor: Any, log: Log) -> None:
        """Run (or reuse) its single runs, beside the paper's; most studies have none."""

    def plan_line(self) -> str | None:
        """A progress line saying what its experiments are, before they run."""
        return None

    def run_sequential(self, executor: Any, log: Log) -> None:
        """Its sequential work (``sequential`` studies), after the Monte Carlo, same executor."""

    def finish(self, main: MainRuns) -> StudyReport:
        """Its report section and its part of reproduce.json, from the finished experiments."""
        return StudyReport(None, dict.fromkeys(self.json_keys))


def _count(flag: str, option: str, asked: bool, value, *, default, check: Callable):
    """An optional study's size: ``value`` (or ``default``) checked, None when not ``asked``."""
    if value is not None and not asked:
        raise ReproduceError(f"{option} needs {flag}")
    if not asked:
        return None
    try:
        return check(default if value is None else value)
    except ValueError as exc:
        raise ReproduceError(str(exc)) from None


class CentreReadings(Study):
    """The claims under both readings of the allocation reference (:mod:`.centre`)."""

    json_keys = ("allocation_reference",)

    def prepare(self) -> list:
        o = self.options
        with reopened(o.out / cen.FOLDER, "the allocation-reference runs"):
            self.plan = cen.prepare_centre_study(
                o.out / cen.FOLDER, trials=o.trials, seed=o.seed, overrides=o.overrides
            )
        self.experiments = list(self.plan.experiments.values())
        return self.experiments

    def run_singles(self, executor: Any, log: Log) -> None:
        self.singles = cen.run_centre_singles(
            self.plan, seed=self.options.seed, executor=executor, log=log
        )

    def finish(self, main: MainRuns) -> StudyReport:
        for e in self.experiments:
            e.finalize(figures=False)
        study = cen.finish_centre_study(
            self.plan,
            main_exp=main.experiment,
            main_singles=main.singles,
            extra_singles=self.singles,
            paper=main.paper,
        )
        main.log(
            "allocation reference: "
            + ("identical under both readings" if study.identical else "the readings differ")
            + (
                f"; verdicts differ: {', '.join(study.verdicts_differ)}"
                if study.verdicts_differ
                else ""
            )  # fmt: skip
        )
        return StudyReport(cen.centre_section(study), {"allocation_reference": study.to_dict()})


class Traps(Study):
    """Paired compares in the potential-field traps (:mod:`.traps`, not in the paper)."""

    json_keys = ("traps",)
    timing_label = "trap scenarios"

    def prepare(self) -> list:
        from dpafsa.experiments.montecarlo import prepare_compare
        from dpafsa.experiments.reproduce.plan import TRAP_METHODS, TRAP_SCENARIOS

        o = self.options
        self.names = TRAP_SCENARIOS
        for name in self.names:
            folder = o.out / "traps" / name
            with reopened(folder, f"the {name} compare with the current scenario and code"):
                self.experiments.append(
                    prepare_compare(
                        name,
                        out=folder,
                        methods=list(TRAP_METHODS),
                        trials=o.trials,
                        seed=o.seed,
                        overrides=list(o.overrides.get(name, ())),
                    )
                )
        return self.experiments

    def plan_line(self) -> str:
        from dpafsa.experiments.reproduce.plan import TRAP_METHODS

        return (
            f"monte carlo: {', '.join(self.names)}, {', '.join(TRAP_METHODS)}, "
            f"{self.options.trials} trials"
        )

    def finish(self, main: MainRuns) -> StudyReport:
        from dpafsa.experiments.reproduce.traps import trap_section, trap_summary

        traps = {
            name: (e.out, e.finalize(figures=True))
            for name, e in zip(self.names, self.experiments, strict=True)
        }
        o = self.options
        return StudyReport(
            trap_section(traps, trials=o.trials, seed=o.seed, out=o.out),
            {"traps": {name: trap_summary(summary) for name, (_, summary) in traps.items()}},
        )


class AllocationMatters(Study):
    """``--allocation-study``: "Where allocation matters" (:mod:`.allocation`, ``allocation/``)."""

    json_keys = ("allocation_study",)
    timing_label = "allocation study"

    def __init__(self, options: ReproduceOptions) -> None:
        from dpafsa.experiments.reproduce import allocation as alloc

        super().__init__(options)
        o = options
        self.trials = _count(
            "--allocation-study", "--allocation-trials", o.allocation_study, o.allocation_trials,
            default=o.trials if o.quick else alloc.STUDY_TRIALS, check=alloc.check_study_trials,
        )  # fmt: skip

    @property
    def asked(self) -> bool:
        return self.options.allocation_study

    @property
    def command_options(self) -> str:
        return " --allocation-study"

    def prepare(self) -> list:
        from dpafsa.experiments.reproduce import allocation as alloc

        o = self.options
        with reopened(o.out / "allocation", "the allocation study"):
            self.plans = alloc.prepare_allocation_study(
                o.out / "allocation",
                trials=self.trials,
                seed=o.seed,
                overrides=o.overrides,
                sigmas=alloc.QUICK_SIGMAS_M if o.quick else alloc.SIGMAS_M,
            )
        self.experiments = [e for _, plan in self.plans for e in plan.experiments]
        return self.experiments

    def plan_line(self) -> str:
        from dpafsa.experiments.reproduce import allocation as alloc

        n_scenes = len({scene.label for scene, _ in self.plans})
        conditions = dict.fromkeys(
            alloc.condition_label(
                float(pt[alloc.LATENCY_KEY]), pt.get(alloc.COMPENSATION_KEY, "none")
            )
            for _, plan in self.plans
            for pt in plan.points
        )
        return (
            f"allocation study: {n_scenes} scenes x {len(self.experiments) // n_scenes} cells "
            f"(latency {', '.join(conditions)}), trials {dict(self.trials)}"
        )

    def finish(self, main: MainRuns) -> StudyReport:
        from dpafsa.experiments.reproduce import allocation as alloc

        out = self.options.out
        study = alloc.finish_allocation_study(self.plans, out / "allocation", figures=True)
        for g in (study.goal, study.goal_compensated):
            if g is not None:
                main.log(f"allocation study goal at {g.condition}: {'met' if g.met else 'not met'}")
        return StudyReport(
            alloc.allocation_section(study, out), {"allocation_study": study.to_dict()}
        )


class GuaranteedSeparation(Study):
    """``--safety-study``: "Guaranteed separation" (:mod:`.safety`, folder ``safety/``)."""

    json_keys = ("safety_study",)
    timing_label = "safety study"

    def __init__(self, options: ReproduceOptions) -> None:
        super().__init__(options)
        o = options
        self.scenes = _count(
            "--safety-study", "--safety-scenes", o.safety_study, o.safety_scenes,
            default=o.trials if o.quick else saf.DEFAULT_SCENES, check=saf.check_safety_scenes,
        )  # fmt: skip

    @property
    def asked(self) -> bool:
        return self.options.safety_study

    @property
    def command_options(self) -> str:
        return f" --safety-study --safety-scenes {self.scenes}"

    def prepare(self) -> list:
        o = self.options
        with reopened(o.out / "safety", "the safety study"):
            self.plan = saf.prepare_safety_study(
                o.out / "safety",
                scenes=self.scenes,
                seed=o.seed,
                overrides=o.overrides.get(saf.SCENARIO, ()),
            )
        self.experiments = list(self.plan.experiments)
        return self.experiments

    def plan_line(self) -> str:
        return (
            f"safety study: {saf.SCENARIO}, {', '.join(saf.SAFETY_METHODS)} x filter "
            f"{' / '.join(saf.FILTERS)}, {self.scenes} scenes"
        )

    def finish(self, main: MainRuns) -> StudyReport:
        out = self.options.out
        study = saf.finish_safety_study(self.plan, out / "safety", figures=True)
        main.log(f"safety study goal: {'met' if study.goal_met else 'not met'}")
        return StudyReport(saf.safety_section(study, out), {"safety_study": study.to_dict()})


class WhichReading(Study):
    """``--readings-study``: "Which reading reproduces the paper" (:mod:`.readings`)."""

    json_keys = ("readings_study",)
    timing_label = "readings study (calibrations)"
    sequential = True

    def __init__(self, options: ReproduceOptions) -> None:
        from dpafsa.experiments.readings import check_readings
        from dpafsa.experiments.reproduce import readings as rd

        super().__init__(options)
        o = options
        flag = "--readings-study"
        self.evals = _count(
            flag, "--readings-evals", o.readings_study, o.readings_evals,
            default=rd.QUICK_EVALS if o.quick else rd.DEFAULT_EVALS, check=rd.check_evals,
        )  # fmt: skip
        self.trials = _count(
            flag, "--readings-trials", o.readings_study, o.readings_trials,
            default=max(2, o.trials) if o.quick else rd.DEFAULT_TRIALS, check=rd.check_trials,
        )  # fmt: skip
        self.names = _count(
            flag, "--readings", o.readings_study, o.readings, default=None,
            check=check_readings,
        )  # fmt: skip

    @property
    def asked(self) -> bool:
        return self.options.readings_study

    @property
    def command_options(self) -> str:
        from dpafsa.experiments.readings import READINGS

        names = "" if self.names == tuple(READINGS) else f" --readings {','.join(self.names)}"
        return (
            f" --readings-study --readings-evals {self.evals} --readings-trials {self.trials}"
            + names
        )

    def run_sequential(self, executor: Any, log: Log) -> None:
        from dpafsa.experiments.reproduce import readings as rd

        o = self.options
        with reopened(o.out / rd.FOLDER, "the readings study"):
            self.outcomes, self.wall, self.elapsed_s = rd.run_readings(
                o.out, self.names, evals=self.evals, trials=self.trials, seed=o.seed,
                quick=o.quick, executor=executor, log=log,
            )  # fmt: skip

    def finish(self, main: MainRuns) -> StudyReport:
        from dpafsa.experiments.reproduce import readings as rd

        section = rd.readings_section(
            self.outcomes, self.wall, self.elapsed_s, self.options.out, evals=self.evals,
            trials=self.trials, paper=main.paper,
        )  # fmt: skip
        return StudyReport(
            section,
            {
                "readings_study": {
                    "evals": self.evals,
                    "trials": self.trials,
                    "wall_s": self.wall,
                    "elapsed_s": self.elapsed_s,
                    "readings": [o.to_dict() for o in self.outcomes],
                }
            },
        )


#: The studies of ``dpafsa reproduce``, in the order of their report sections.
STUDIES: list[type[Study]] = [
    CentreReadings, Traps, AllocationMatters, GuaranteedSeparation, WhichReading,
]  # fmt: skip
