"""The ``dpafsa reproduce`` driver: options, run order, resumption, reproduce.json, report."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from dpafsa import __version__
from dpafsa.experiments.reproduce.claims import ClaimResult, evaluate_claims, load_paper_results
from dpafsa.experiments.reproduce.formatting import _pct
from dpafsa.experiments.reproduce.plan import (
    DEFAULT_TRIALS,
    MC_METHODS,
    OBSTACLE_METHODS,
    OBSTACLE_SCENARIO,
    OPEN_METHODS,
    OPEN_SCENARIO,
    PAPER_NAMES,
    QUICK_OVERRIDES,
    QUICK_TRIALS,
    TRAP_METHODS,
    TRAP_SCENARIOS,
    Log,
    ReproduceError,
)
from dpafsa.experiments.reproduce.runs import run_singles
from dpafsa.experiments.reproduce.sections import _Context, build_report_data


@dataclass(frozen=True)
class ReproduceResult:
    """A finished reproduce: its folder, report paths, claim verdicts and step wall times [s]."""

    out: Path
    html_path: Path
    md_path: Path
    claims: tuple[ClaimResult, ...]
    timings_s: dict[str, float]
    singles_reused: int
    trials_ran: int
    trials_reused: int


def _logger(progress: bool | Log) -> Log:
    if callable(progress):
        return progress
    if progress:
        return lambda msg: print(f"[reproduce] {msg}", file=sys.stderr, flush=True)
    return lambda msg: None


def _mc_progress(log: Log) -> Callable[[int, int], None]:
    last = {"pct": -1}

    def cb(done: int, total: int) -> None:
        pct = int(100 * done / total) if total else 100
        if pct // 10 != last["pct"] // 10 or done == total:
            last["pct"] = pct
            log(f"monte carlo: {done}/{total} trials")

    return cb


def _study_count(flag: str, option: str, asked: bool, value, *, default, check: Callable):
    """An optional study's size: ``value`` (or ``default``) checked, None when not ``asked``."""
    if value is not None and not asked:
        raise ReproduceError(f"{option} needs {flag}")
    if not asked:
        return None
    try:
        return check(default if value is None else value)
    except ValueError as exc:
        raise ReproduceError(str(exc)) from None


def reproduce(
    out_dir: str | Path,
    *,
    trials: int | None = None,
    seed: int = 0,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool | Log = True,
    quick: bool = False,
    allocation_study: bool = False,
    allocation_trials: int | Mapping[str, int] | None = None,
    safety_study: bool = False,
    safety_scenes: int | None = None,
) -> ReproduceResult:
    """Run the paper's experiments and write ``report.html`` / ``report.md`` into ``out_dir``.

    Parameters
    ----------
    out_dir : output folder (created; an earlier reproduce folder is resumed).
    trials : Monte Carlo trials per method (default 30, the paper's; 3 with ``quick``), >= 1.
    seed : root seed of every run and trial, >= 0.
    workers, scheduler : where runs go (:func:`dpafsa.experiments.executors.make_executor`:
        all CPUs by default, 1 = in this process, or a Dask scheduler address).
    progress : print progress lines to stderr (or a callable taking one line).
    quick : short runs (``QUICK_OVERRIDES``) and few trials, for tests.
    allocation_study : also run "Where allocation matters" (issue 7,
        :mod:`dpafsa.experiments.reproduce.allocation`) into ``allocation/``.
    allocation_trials : its paired trials per cell (default 30; with ``quick``
        ``trials``), one integer or ``{scene label: K}``; only with ``allocation_study``.
    safety_study : also run "Guaranteed separation" (issue 9,
        :mod:`dpafsa.experiments.reproduce.safety`) into ``safety/``.
    safety_scenes : its random dense scenes per method and filter (default 1,000, the
        issue's; with ``quick`` ``trials``); only with ``safety_study``.

    Raises
    ------
    ReproduceError, ExperimentError, ScenarioError, ExecutorError : bad options or folder.
    """
    from dpafsa.experiments.executors import make_executor
    from dpafsa.experiments.montecarlo import (
        CompareResult,
        ExperimentError,
        prepare_compare,
        run_experiments,
    )
    from dpafsa.experiments.reproduce import allocation as alloc
    from dpafsa.experiments.reproduce import centre as cen
    from dpafsa.experiments.reproduce import safety as saf
    from dpafsa.metrics import formation_error
    from dpafsa.viz.figures import plot_error_overlay
    from dpafsa.viz.report import write_report

    if trials is None:
        trials = QUICK_TRIALS if quick else DEFAULT_TRIALS
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ReproduceError(f"--trials must be an integer >= 1, got {trials!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ReproduceError(f"--seed must be an integer >= 0, got {seed!r}")
    allocation_trials = _study_count(
        "--allocation-study", "--allocation-trials", allocation_study, allocation_trials,
        default=trials if quick else alloc.STUDY_TRIALS, check=alloc.check_study_trials,
    )  # fmt: skip
    safety_scenes = _study_count(
        "--safety-study", "--safety-scenes", safety_study, safety_scenes,
        default=trials if quick else saf.DEFAULT_SCENES, check=saf.check_safety_scenes,
    )  # fmt: skip
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ReproduceError(f"--out: {out} is a file, not a folder")
    if (
        out.is_dir()
        and any(out.iterdir())
        and not (
            (out / "reproduce.json").exists()
            or (out / "runs").is_dir()
            or (out / "montecarlo").is_dir()
        )
    ):
        raise ReproduceError(
            f"--out: {out} is not empty and not a dpafsa reproduce folder; use another folder"
        )
    log = _logger(progress)
    overrides = {k: tuple(v) for k, v in QUICK_OVERRIDES.items()} if quick else {}
    paper = load_paper_results()
    timings: dict[str, float] = {}
    t_all = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)

    # Open (or check, for a resume) the Monte Carlo folder first: a folder of another
    # experiment fails here, before any run.
    def open_compare(name: str, folder: Path, methods: Sequence[str], what: str):
        try:
            return prepare_compare(
                name,
                out=folder,
                methods=list(methods),
                trials=trials,
                seed=seed,
                overrides=list(overrides.get(name, ())),
            )
        except ExperimentError as exc:
            raise ExperimentError(
                f"{exc}; or delete {folder} to redo {what} with the current scenario and code"
            ) from None

    exp = open_compare(OBSTACLE_SCENARIO, out / "montecarlo", MC_METHODS, "the Monte Carlo")
    trap_exps = [
        open_compare(name, out / "traps" / name, TRAP_METHODS, f"the {name} compare")
        for name in TRAP_SCENARIOS
    ]
    try:  # the other reading of the allocation reference (centre.py); small
        centre_plan = cen.prepare_centre_study(
            out / cen.FOLDER, trials=trials, seed=seed, overrides=overrides
        )
    except ExperimentError as exc:
        raise ExperimentError(
            f"{exc}; or delete {out / cen.FOLDER} to redo the allocation-reference runs"
        ) from None
    centre_exps = list(centre_plan.experiments.values())
    alloc_plans = []
    if allocation_study:
        try:
            alloc_plans = alloc.prepare_allocation_study(
                out / "allocation",
                trials=allocation_trials,
                seed=seed,
                overrides=overrides,
                sigmas=alloc.QUICK_SIGMAS_M if quick else alloc.SIGMAS_M,
            )
        except ExperimentError as exc:
            raise ExperimentError(
                f"{exc}; or delete {out / 'allocation'} to redo the allocation study"
            ) from None
    alloc_exps = [e for _, plan in alloc_plans for e in plan.experiments]
    safety_plan = None
    if safety_study:
        try:
            safety_plan = saf.prepare_safety_study(
                out / "safety",
                scenes=safety_scenes,
                seed=seed,
                overrides=overrides.get(saf.SCENARIO, ()),
            )
        except ExperimentError as exc:
            raise ExperimentError(
                f"{exc}; or delete {out / 'safety'} to redo the safety study"
            ) from None
    safety_exps = list(safety_plan.experiments) if safety_plan is not None else []
    executor = make_executor(workers, scheduler)
    # The options are valid: from here on a report of an earlier invocation must
    # not look like this one's, so it goes before anything runs.
    for name in ("report.html", "report.md", "reproduce.json"):
        (out / name).unlink(missing_ok=True)
    try:
        t0 = time.perf_counter()
        specs = [(OPEN_SCENARIO, m) for m in OPEN_METHODS] + [
            (OBSTACLE_SCENARIO, m) for m in OBSTACLE_METHODS
        ]
        log(f"single runs: {len(specs)} on {executor.description}")
        singles = run_singles(
            specs, out=out, seed=seed, overrides=overrides, executor=executor, log=log
        )
        centre_singles = cen.run_centre_singles(centre_plan, seed=seed, executor=executor, log=log)
        timings["single runs (Fig. 6, Fig. 7)"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        log(
            f"monte carlo: {OBSTACLE_SCENARIO}, {', '.join(MC_METHODS)}, {trials} trials; "
            f"{', '.join(TRAP_SCENARIOS)}, {', '.join(TRAP_METHODS)}, {trials} trials"
        )
        if alloc_exps:
            n_scenes = len({scene.label for scene, _ in alloc_plans})
            conditions = dict.fromkeys(
                alloc.condition_label(
                    float(pt[alloc.LATENCY_KEY]), pt.get(alloc.COMPENSATION_KEY, "none")
                )
                for _, plan in alloc_plans
                for pt in plan.points
            )
            log(
                f"allocation study: {n_scenes} scenes x {len(alloc_exps) // n_scenes} cells "
                f"(latency {', '.join(conditions)}), trials {dict(allocation_trials)}"
            )
        if safety_exps:
            log(
                f"safety study: {saf.SCENARIO}, {', '.join(saf.SAFETY_METHODS)} x filter "
                f"{' / '.join(saf.FILTERS)}, {safety_scenes} scenes"
            )
        extra_exps = [*trap_exps, *centre_exps, *alloc_exps, *safety_exps]
        reused = exp.n_done + sum(e.n_done for e in extra_exps)
        ran = run_experiments([exp, *extra_exps], executor, progress=_mc_progress(log))
        mc = CompareResult(exp.out, exp.finalize(figures=True), ran, reused)
        traps = {
            name: (e.out, e.finalize(figures=True))
            for name, e in zip(TRAP_SCENARIOS, trap_exps, strict=True)
        }
        timings[
            "Monte Carlo (Fig. 8, Table 5; trap scenarios"
            + ("; allocation study" if alloc_exps else "")
            + ("; safety study" if safety_exps else "")
            + ")"
        ] = time.perf_counter() - t0
        executor_desc = executor.description
    finally:
        executor.close()

    t0 = time.perf_counter()
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    extra = {}
    for scen, methods in ((OPEN_SCENARIO, OPEN_METHODS), (OBSTACLE_SCENARIO, OBSTACLE_METHODS)):
        curves = {}
        eps = 1.0
        for m in methods:
            r = singles[(scen, m)]
            curves[PAPER_NAMES[m]] = (np.asarray(r.trajectory.t), formation_error(r.trajectory)[1])
            eps = r.eps_m
        extra[scen] = plot_error_overlay(
            curves,
            fig_dir / f"{scen}-error_overlay.png",
            eps_m=eps,
            title=f"{scen}: formation error E(t)",
        )

    paired = {
        p["metric"]: p
        for p in mc.summary["paired"]
        if p["method_a"] == MC_METHODS[0] and p["method_b"] == MC_METHODS[1]
    }
    t_end_open = float(singles[(OPEN_SCENARIO, "dpaf-sa")].trajectory.t[-1])
    claims = evaluate_claims(
        paper,
        mc_paired=paired,
        open_t_conv={m: singles[(OPEN_SCENARIO, m)].metrics.get("t_conv_s") for m in OPEN_METHODS},
        open_t_end_s=t_end_open,
    )
    for c in claims:
        log(f"claim {c.id}: paper {_pct(c.paper_pct)}, ours {_pct(c.ours_pct)} -> {c.verdict}")
    for e in centre_exps:
        e.finalize(figures=False)
    centre_study = cen.finish_centre_study(
        centre_plan, main_exp=exp, main_singles=singles, extra_singles=centre_singles, paper=paper
    )
    log(
        "allocation reference: "
        + ("identical under both readings" if centre_study.identical else "the readings differ")
        + (
            f"; verdicts differ: {', '.join(centre_study.verdicts_differ)}"
            if centre_study.verdicts_differ
            else ""
        )  # fmt: skip
    )
    study = None
    if alloc_plans:
        study = alloc.finish_allocation_study(alloc_plans, out / "allocation", figures=True)
        for g in (study.goal, study.goal_compensated):
            if g is not None:
                log(f"allocation study goal at {g.condition}: {'met' if g.met else 'not met'}")
    safety = None
    if safety_plan is not None:
        safety = saf.finish_safety_study(safety_plan, out / "safety", figures=True)
        log(f"safety study goal: {'met' if safety.goal_met else 'not met'}")
    timings["total before report"] = time.perf_counter() - t_all
    ctx = _Context(
        out=out,
        paper=paper,
        trials=trials,
        seed=seed,
        quick=quick,
        singles=singles,
        mc_summary=mc.summary,
        mc_folder=mc.out,
        claims=claims,
        overrides=overrides,
        timings=timings,
        executor_desc=executor_desc,
        extra_figures=extra,
        traps=traps,
        allocation=study,
        safety=safety,
    )
    data = build_report_data(ctx)
    # the allocation-reference section after the obstacle-rich one (sections.py stays as is)
    at = next(i for i, sec in enumerate(data.sections) if sec.anchor == "obstacles") + 1
    data = replace(
        data,
        sections=(*data.sections[:at], cen.centre_section(centre_study), *data.sections[at:]),
    )
    from dpafsa.experiments.run_folder import write_json

    write_json(
        out / "reproduce.json",
        {
            "schema": "dpafsa.reproduce/1",
            "version": __version__,
            "trials": trials,
            "seed": seed,
            "quick": quick,
            "claims": [c.to_dict() for c in claims],
            "single_runs": {
                f"{s}-{m}": {
                    "folder": str(r.folder.relative_to(out)),
                    "metrics": {
                        k: r.metrics.get(k)
                        for k in (
                            "t_conv_s",
                            "t_settle_s",
                            "f_rmse_m",
                            "d_min_m",
                            "switches",
                            "collisions",
                        )
                    },
                    "axis_settle_s": list(r.axis_settle_s),
                    "status": r.doc["status"],
                }
                for (s, m), r in singles.items()
            },
            "traps": {
                name: {
                    m: {
                        k: summary["per_method"][m]["stats"][k]
                        for k in ("t_conv_s", "f_rmse_m", "d_min_m", "collisions")
                    }
                    for m in TRAP_METHODS
                }
                for name, (_, summary) in traps.items()
            },
            "allocation_reference": centre_study.to_dict(),
            "allocation_study": None if study is None else study.to_dict(),
            "safety_study": None if safety is None else safety.to_dict(),
            "timings_s": timings,
        },
    )
    html_path, md_path = write_report(out, data)
    timings["report"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_all
    log(f"report: {html_path} ({timings['total']:.1f} s in all)")
    return ReproduceResult(
        out=out,
        html_path=html_path,
        md_path=md_path,
        claims=tuple(claims),
        timings_s=dict(timings),
        singles_reused=sum(1 for r in singles.values() if r.reused),
        trials_ran=mc.ran,
        trials_reused=mc.reused,
    )
