"""The ``dpafsa reproduce`` driver: options, run order, resumption, reproduce.json, report."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dpafsa import __version__
from dpafsa.experiments.reproduce.claims import ClaimResult, evaluate_claims, load_paper_results
from dpafsa.experiments.reproduce.context import ReportContext
from dpafsa.experiments.reproduce.formatting import fmt_pct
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
    Log,
    ReproduceError,
)
from dpafsa.experiments.reproduce.runs import run_singles
from dpafsa.experiments.reproduce.sections import build_report_data
from dpafsa.experiments.reproduce.studies import STUDIES, MainRuns, ReproduceOptions, reopened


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
    readings_study: bool = False,
    readings: str | Sequence[str] | None = None,
    readings_evals: int | None = None,
    readings_trials: int | None = None,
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
    allocation_study : also run "Where allocation matters" (paired allocators under
        sensing noise and latency, :mod:`dpafsa.experiments.reproduce.allocation`) into
        ``allocation/``.
    allocation_trials : its paired trials per cell (default 30; with ``quick``
        ``trials``), one integer or ``{scene label: K}``; only with ``allocation_study``.
    safety_study : also run "Guaranteed separation" (the safety filter on random dense
        scenes, :mod:`dpafsa.experiments.reproduce.safety`) into ``safety/``.
    safety_scenes : its random dense scenes per method and filter (default 1,000; with
        ``quick`` ``trials``); only with ``safety_study``.
    readings_study : also run "Which reading reproduces the paper" (a calibration per
        reading, :mod:`dpafsa.experiments.readings`) into ``readings/``.
    readings : the readings to run (names of ``readings.READINGS``; default all);
        readings_evals, readings_trials : configurations per fit and paired trials per
        configuration (default 500 and 30, the goal's; with ``quick`` 2 and ``trials``);
        all three only with ``readings_study``.

    Raises
    ------
    ReproduceError, ExperimentError, ScenarioError, ExecutorError : bad options or folder.
    """
    from dpafsa.experiments.executors import make_executor
    from dpafsa.experiments.montecarlo import CompareResult, prepare_compare, run_experiments
    from dpafsa.metrics import formation_error
    from dpafsa.viz.figures import plot_error_overlay
    from dpafsa.viz.report import write_report

    if trials is None:
        trials = QUICK_TRIALS if quick else DEFAULT_TRIALS
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ReproduceError(f"--trials must be an integer >= 1, got {trials!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ReproduceError(f"--seed must be an integer >= 0, got {seed!r}")
    out = Path(out_dir)
    options = ReproduceOptions(
        out=out,
        trials=trials,
        seed=seed,
        quick=quick,
        overrides={k: tuple(v) for k, v in QUICK_OVERRIDES.items()} if quick else {},
        allocation_study=allocation_study,
        allocation_trials=allocation_trials,
        safety_study=safety_study,
        safety_scenes=safety_scenes,
        readings_study=readings_study,
        readings=readings,
        readings_evals=readings_evals,
        readings_trials=readings_trials,
    )
    studies = [s for s in (make(options) for make in STUDIES) if s.asked]  # checks their options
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
    overrides = options.overrides
    paper = load_paper_results()
    timings: dict[str, float] = {}
    t_all = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)

    # Open (or check, for a resume) the Monte Carlo folders first: a folder of another
    # experiment fails here, before any run.
    with reopened(out / "montecarlo", "the Monte Carlo with the current scenario and code"):
        exp = prepare_compare(
            OBSTACLE_SCENARIO,
            out=out / "montecarlo",
            methods=list(MC_METHODS),
            trials=trials,
            seed=seed,
            overrides=list(overrides.get(OBSTACLE_SCENARIO, ())),
        )
    study_exps = [e for study in studies for e in study.prepare()]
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
        for study in studies:
            study.run_singles(executor, log)
        timings["single runs (Fig. 6, Fig. 7)"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        log(f"monte carlo: {OBSTACLE_SCENARIO}, {', '.join(MC_METHODS)}, {trials} trials")
        for study in studies:
            line = study.plan_line() if study.experiments else None
            if line:
                log(line)
        reused = exp.n_done + sum(e.n_done for e in study_exps)
        ran = run_experiments([exp, *study_exps], executor, progress=_mc_progress(log))
        mc = CompareResult(exp.out, exp.finalize(figures=True), ran, reused)
        labels = [s.timing_label for s in studies if s.timing_label and s.experiments]
        timings["Monte Carlo (Fig. 8, Table 5" + "".join(f"; {x}" for x in labels) + ")"] = (
            time.perf_counter() - t0
        )
        for study in studies:
            if study.sequential:
                t0 = time.perf_counter()
                study.run_sequential(executor, log)
                timings[study.timing_label or type(study).__name__] = time.perf_counter() - t0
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
        log(
            f"claim {c.id}: paper {fmt_pct(c.paper_pct)}, ours {fmt_pct(c.ours_pct)} -> {c.verdict}"
        )
    main = MainRuns(paper=paper, experiment=exp, singles=singles, log=log)
    reports = {type(s): s.finish(main) for s in studies}
    study_json: dict = {}
    for make in STUDIES:  # every study's keys, None for those not asked
        study_json.update(reports[make].json if make in reports else dict.fromkeys(make.json_keys))
    timings["total before report"] = time.perf_counter() - t_all
    ctx = ReportContext(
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
        study_sections=tuple(r.section for r in reports.values() if r.section is not None),
        study_options="".join(s.command_options for s in studies),
    )
    data = build_report_data(ctx)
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
            **study_json,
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
