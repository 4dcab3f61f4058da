"""``dpafsa reproduce`` (thin: parse options, call :mod:`dpafsa.experiments.reproduce`, print).

Registered in :mod:`dpafsa.cli` with ``app.command("reproduce")(reproduce)``.
Expected failures print one line ``error: ...`` and exit with status 2; an
interrupted run (Ctrl-C) keeps its finished runs and trials, writes no
report, and says how to resume (status 130).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from dpafsa import console


def reproduce(
    trials: Annotated[
        int | None,
        typer.Option(
            min=1, help="Monte Carlo trials per method (default 30, the paper's; 3 with --quick)"
        ),
    ] = None,
    out: Annotated[
        Path, typer.Option("--out", help="output folder (resumed if it holds an earlier reproduce)")
    ] = Path("reproduce"),
    seed: Annotated[int, typer.Option(min=0, help="root seed of every run and trial")] = 0,
    workers: Annotated[
        int | None, typer.Option(min=1, help="local worker processes (default: all cores)")
    ] = None,
    scheduler: Annotated[
        str | None, typer.Option(help="Dask scheduler tcp://HOST:PORT instead of local workers")
    ] = None,
    quick: Annotated[
        bool, typer.Option("--quick", help="short runs and few trials (checks the pipeline only)")
    ] = False,
    allocation_study: Annotated[
        bool,
        typer.Option(
            "--allocation-study",
            help="also run 'Where allocation matters': sensing noise x latency "
            "(0, 100 ms, 100 ms + extrapolate) x allocator on three scenes (long: 3 x 15 "
            "cells x 4 methods x trials)",
        ),
    ] = False,
    allocation_trials: Annotated[
        int | None,
        typer.Option(
            "--allocation-trials",
            help="paired trials per cell of the allocation study (default 30; --quick: --trials)",
        ),
    ] = None,
    safety_study: Annotated[
        bool,
        typer.Option(
            "--safety-study",
            help="also run 'Guaranteed separation': safety-forest, 3 methods x "
            "safety filter off/on (long: 6 x --safety-scenes flights of 120 s)",
        ),
    ] = False,
    safety_scenes: Annotated[
        int | None,
        typer.Option(
            "--safety-scenes",
            help="random dense scenes per method and filter of the safety study "
            "(default 1000; --quick: --trials)",
        ),
    ] = None,
    readings_study: Annotated[
        bool,
        typer.Option(
            "--readings-study",
            help="also run 'Which reading reproduces the paper': per reading of the paper's "
            "open choices, calibrate to DPAF-SA's and to Hungarian-DP's published numbers "
            "(one two-objective search) and check the claims (long: readings x "
            "--readings-evals x --readings-trials x 2 methods x 2 scenarios)",
        ),
    ] = False,
    readings: Annotated[
        str | None,
        typer.Option(
            "--readings",
            help="comma-separated readings of the study (default all; see docs/MODEL.md sec. 18)",
        ),
    ] = None,
    readings_evals: Annotated[
        int | None,
        typer.Option(
            "--readings-evals",
            help="configurations per fit of the readings study (default 500; --quick: 2)",
        ),
    ] = None,
    readings_trials: Annotated[
        int | None,
        typer.Option(
            "--readings-trials",
            help="paired trials per configuration of the readings study (default 30; "
            "--quick: --trials)",
        ),
    ] = None,
) -> None:
    """Run the paper's experiments (Fig. 6, 7, 8, Table 5); write report.html and report.md."""
    from dpafsa.experiments.executors import ExecutorError, TaskError
    from dpafsa.experiments.reproduce import ReproduceError
    from dpafsa.experiments.reproduce import reproduce as run_reproduce
    from dpafsa.experiments.results_folder import ExperimentError
    from dpafsa.experiments.run_folder import RunFolderError, check_out_path
    from dpafsa.scenario import ScenarioError

    try:
        check_out_path(out)
    except RunFolderError as exc:
        console.fail(str(exc))

    def log(msg: str) -> None:
        console.err.print(f"reproduce: {msg}", highlight=False, markup=False, soft_wrap=True)

    try:
        res = run_reproduce(
            out,
            trials=trials,
            seed=seed,
            workers=workers,
            scheduler=scheduler,
            progress=log,
            quick=quick,
            allocation_study=allocation_study,
            allocation_trials=allocation_trials,
            safety_study=safety_study,
            safety_scenes=safety_scenes,
            readings_study=readings_study,
            readings=readings,
            readings_evals=readings_evals,
            readings_trials=readings_trials,
        )
    except KeyboardInterrupt:
        console.fail(
            f"interrupted; finished runs and trials are kept in {out} (no report written); "
            "run the command again to resume",
            code=130,
        )
    except TaskError as exc:
        console.fail(
            f"{exc}; finished runs and trials are kept in {out}; fix the cause and run again"
        )
    except (
        ReproduceError,
        ExperimentError,
        ExecutorError,
        ScenarioError,
        RunFolderError,
        ValueError,
    ) as exc:
        console.fail(" ".join(str(exc).split()) or type(exc).__name__)

    t = Table(title="paper claims vs ours (DPAF-SA vs Hungarian-DP)")
    for col in ("claim", "paper", "ours", "95% CI", "p", "verdict"):
        t.add_column(col)
    for c in res.claims:
        t.add_row(
            c.id,
            f"{c.paper_pct:+.1f} %",
            "-" if c.ours_pct is None else f"{c.ours_pct:+.1f} %",
            "-" if c.ci_pct is None else f"[{c.ci_pct[0]:+.1f}, {c.ci_pct[1]:+.1f}] %",
            "-" if c.p_value is None else f"{c.p_value:.2g}",
            c.verdict,
        )
    console.out.print(t)
    console.out.print(
        f"report: {res.html_path} and {res.md_path} ({res.timings_s['total']:.1f} s; "
        f"{res.trials_ran} trials run, {res.trials_reused} reused, "
        f"{res.singles_reused} single runs reused)",
        highlight=False,
    )
