"""``dpafsa calibrate`` (thin: parse options, call experiments.calibrate, print).

Registered in :mod:`dpafsa.cli` with ``app.command("calibrate")(calibrate)``.
Expected failures (bad scenario, space or targets file, option, folder)
print one line ``error: ...`` and exit with status 2 before anything is
written; an interrupted run keeps its finished evaluations and trials
(status 130) and the same command resumes it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from dpafsa.cli_experiments import (
    FieldOpt,
    ScenarioArg,
    SchedulerOpt,
    SetOpt,
    WorkersOpt,
    run_guarded,
)
from dpafsa.console import err, out


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.4g}"


def calibrate(
    scenario: ScenarioArg,
    space: Annotated[
        Path, typer.Option("--space", help="search-space YAML (parameters: path, low, high, scale)")
    ],
    targets: Annotated[
        Path,
        typer.Option("--targets", help="targets YAML (metric, method, value, tolerance, weight)"),
    ],
    out_dir: Annotated[
        Path, typer.Option("--out", help="results folder (resumed if it holds this calibration)")
    ],
    evals: Annotated[int, typer.Option(min=1, help="configurations to evaluate")] = 50,
    trials: Annotated[
        int, typer.Option(min=1, help="paired Monte Carlo trials per method and configuration")
    ] = 30,
    seed: Annotated[
        int | None,
        typer.Option(min=0, help="sampler and Monte Carlo seed (default: the file's run.seed)"),
    ] = None,
    startup: Annotated[
        int, typer.Option(min=1, help="random evaluations before TPE models the results")
    ] = 10,
    field: FieldOpt = None,
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
    set_: SetOpt = None,
    figures: Annotated[bool, typer.Option(help="render figures/landscape.png")] = True,
) -> None:
    """Fit scenario parameters to target metrics (Optuna TPE over paired Monte Carlo runs)."""
    from dpafsa.experiments.calibration.search import run_calibration

    def on_evaluation(ev, best) -> None:
        params = ", ".join(f"{k.rsplit('.', 1)[-1]}={v:.4g}" for k, v in ev.params.items())
        err.print(
            f"eval {ev.number}: {params}: distance {ev.distance:.4g} "
            f"(best {best.distance:.4g}, eval {best.number})",
            highlight=False,
            markup=False,
            soft_wrap=True,
        )

    def call(executor, progress):
        return run_calibration(
            scenario,
            space=space,
            targets=targets,
            out=out_dir,
            evals=evals,
            trials=trials,
            seed=seed,
            startup=startup,
            field=field,
            overrides=list(set_ or ()),
            executor=executor,
            progress=progress,
            on_evaluation=on_evaluation,
            figures=figures,
        )

    res, wall_s = run_guarded(f"calibrate {scenario}", out_dir, workers, scheduler, call)
    print_best(res)
    out.print(
        f"{len(res.evaluations)} evaluations ({res.ran} run now, {res.reused} reused), "
        f"{wall_s:.1f} s; results: {res.out} (best: {res.out / 'best.json'}, "
        f"scenario: {res.out / 'best_scenario.yaml'})",
        highlight=False,
    )


def print_best(res) -> None:
    """The best configuration and its fit to every target."""
    best = res.best
    t = Table(
        title=f"best of {len(res.evaluations)}: eval {best.number}, distance "
        f"{best.distance:.4g} ({res.status})"
    )
    t.add_column("parameter")
    t.add_column("value", justify="right")
    for k, v in best.params.items():
        t.add_row(k, f"{v:.6g}")
    out.print(t)
    ft = Table(title="targets at the best configuration")
    for col in ("method", "metric", "target", "measured", "z", "missing"):
        ft.add_column(col, justify="left" if col in ("method", "metric") else "right")
    for f in best.fits:
        tg = f.target
        ft.add_row(
            tg.method,
            f"{tg.statistic} {tg.metric}",
            f"{tg.value:.4g} +- {tg.tolerance:.3g}",
            _fmt(f.measured),
            _fmt(f.z),
            str(f.n_missing),
        )
    out.print(ft)
