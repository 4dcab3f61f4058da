"""``dpafsa compare`` and ``dpafsa sweep`` (thin: parse options, call experiments, print).

Registered in :mod:`dpafsa.cli` with ``app.command("compare")(compare)`` and
``app.command("sweep")(sweep)``.  Expected failures print one line
``error: ...`` and exit with status 2; an interrupted run (Ctrl-C) keeps its
finished trials and says how to resume (status 130).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from dpafsa.console import TrialProgress, fail, out

_DEFAULT_METHODS = "dpaf-sa,hungarian-dp,static,milp"
ScenarioArg = Annotated[
    str, typer.Argument(help="built-in scenario name or path to a scenario YAML")
]
SeedOpt = Annotated[
    int | None, typer.Option(min=0, help="root seed (default: the file's run.seed)")
]
FieldOpt = Annotated[
    str | None, typer.Option(help="cotangent | classic for every method (default: the scenario's)")
]
WorkersOpt = Annotated[
    int | None, typer.Option(min=1, help="local worker processes (default: all cores)")
]
SchedulerOpt = Annotated[
    str | None, typer.Option(help="Dask scheduler tcp://HOST:PORT instead of local workers")
]
SetOpt = Annotated[
    list[str] | None,
    typer.Option("--set", help="override a scenario value, e.g. --set sim.t_end_s=30"),
]
_HEADLINE = (("f_rmse_m", "F_RMSE [m]"), ("d_min_m", "D_Min [m]"), ("t_conv_s", "T_Conv [s]"))
#: temporal consistency (dpafsa.metrics.consistency); absent from summaries of older folders
_CONSISTENCY = (
    ("switches", "switches"),
    ("switch_rate_per_uav_min", "switches/UAV/min"),
    ("chatter", "chatter (undone < 2 s)"),
    ("time_reassigned_s", "time re-assigned [s]"),
    ("alloc_regret_mean_m", "cost regret [m]"),
)


def _executor(workers: int | None, scheduler: str | None):
    from dpafsa.experiments.executors import make_executor

    return make_executor(workers=workers, scheduler=scheduler, start=True)


def _expected_errors() -> tuple[type[Exception], ...]:
    """The errors that end a run with one ``error:`` line (status 2)."""
    from dpafsa.experiments.executors import ExecutorError
    from dpafsa.experiments.results_folder import ExperimentError
    from dpafsa.experiments.run_folder import RunFolderError
    from dpafsa.scenario import ScenarioError

    return (ExecutorError, ExperimentError, ScenarioError, RunFolderError, ValueError)


def run_guarded(label: str, out_dir: Path, workers: int | None, scheduler: str | None, call):
    """Create and start the executor, run ``call(executor, progress)``, map errors to one line.

    The executor is started before anything else is imported
    (:meth:`~dpafsa.experiments.executors.ProcessExecutor.start`), so the local
    workers load dpafsa and its kernels while this process imports the rest and
    checks the scenario; ``call`` imports what it needs itself.
    """
    from dpafsa.experiments.executors import ExecutorError, TaskError

    bar = TrialProgress(label)
    executor = None
    expected: tuple[type[Exception], ...] = (ExecutorError,)
    t0 = time.perf_counter()
    try:
        executor = _executor(workers, scheduler)
        expected = _expected_errors()
        bar.executor = executor.description
        return call(executor, bar), time.perf_counter() - t0
    except KeyboardInterrupt:
        bar.close()
        fail(
            f"interrupted; finished trials are kept in {out_dir}; run the command again to resume",
            code=130,
        )
    except TaskError as exc:
        bar.close()
        fail(f"{exc}; finished trials are kept in {out_dir}; fix the cause and run again to resume")
    except expected as exc:
        bar.close()
        fail(" ".join(str(exc).split()) or type(exc).__name__)
    finally:
        bar.close()
        if executor is not None:
            executor.close()


def compare(
    scenario: ScenarioArg,
    out_dir: Annotated[
        Path, typer.Option("--out", help="results folder (resumed if it holds this experiment)")
    ],
    methods: Annotated[str, typer.Option(help="comma-separated methods to compare")] = (
        _DEFAULT_METHODS
    ),
    trials: Annotated[
        int, typer.Option(min=1, help="trials per method (trial k: the same seed for every method)")
    ] = 30,
    seed: SeedOpt = None,
    field: FieldOpt = None,
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
    set_: SetOpt = None,
    figures: Annotated[bool, typer.Option(help="render box plots and the E(t) overlay")] = True,
) -> None:
    """Paired Monte Carlo comparison of methods: trial rows, statistics, paired tests, figures."""

    def call(executor, progress):
        from dpafsa import api

        return api.compare(
            scenario,
            *(set_ or ()),
            out=out_dir,
            methods=methods,
            trials=trials,
            seed=seed,
            field=field,
            executor=executor,
            progress=progress,
            figures=figures,
        )

    res, wall_s = run_guarded(f"compare {scenario}", out_dir, workers, scheduler, call)
    print_summary(res.summary)
    out.print(
        f"{res.ran} trials run, {res.reused} reused, {wall_s:.1f} s; results: {res.out}",
        highlight=False,
    )


def sweep(
    scenario: ScenarioArg,
    grid: Annotated[
        list[str],
        typer.Option("--grid", help="scenario key and values, e.g. sim.dt_s=0.05,0.1 (repeatable)"),
    ],
    out_dir: Annotated[
        Path, typer.Option("--out", help="results folder (resumed if it holds this sweep)")
    ],
    methods: Annotated[
        str, typer.Option(help="comma-separated methods to compare at every point")
    ] = "dpaf-sa,hungarian-dp",
    trials: Annotated[
        int, typer.Option(min=1, help="Monte Carlo trials per method and grid point")
    ] = 10,
    seed: SeedOpt = None,
    field: FieldOpt = None,
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
    set_: SetOpt = None,
    figures: Annotated[bool, typer.Option(help="render the figures of every point")] = True,
) -> None:
    """A compare experiment at every point of a parameter grid (cartesian product of --grid)."""

    def call(executor, progress):
        from dpafsa import api

        return api.sweep(
            scenario,
            *(set_ or ()),
            out=out_dir,
            grid=list(grid),
            methods=methods,
            trials=trials,
            seed=seed,
            field=field,
            executor=executor,
            progress=progress,
            figures=figures,
        )

    res, wall_s = run_guarded(f"sweep {scenario}", out_dir, workers, scheduler, call)
    out.print(
        f"{len(res.points)} grid points, {res.ran} trials run, {res.reused} reused, "
        f"{wall_s:.1f} s; "
        f"results: {res.out} (summary: {res.out / 'sweep.csv'})",
        highlight=False,
    )


def _ci(stats: dict) -> str:
    if stats["mean"] is None:
        return "-"
    text = f"{stats['mean']:.3f}"
    if stats["ci95_low"] is not None:
        text += f" [{stats['ci95_low']:.3f}, {stats['ci95_high']:.3f}]"
    if stats["n_missing"]:
        text += f" (n={stats['n']})"
    return text


def _mean(stats: dict) -> str:
    return "-" if stats.get("mean") is None else f"{stats['mean']:.3g}"


def _p(v) -> str:
    return "-" if v is None else f"{v:.3g}"


def print_summary(summary: dict) -> None:
    """Mean [95 % CI] of the headline metrics per method; paired tests vs the first method."""
    methods = summary["methods"]
    t = Table(
        title=f"{summary['scenario']}: {summary['trials']} paired trials, seed {summary['seed']}"
    )
    t.add_column("method")
    for _, label in _HEADLINE:
        t.add_column(f"{label} mean [95% CI]", justify="right")
    t.add_column("collisions", justify="right")
    t.add_column("status", justify="left")
    for m in methods:
        pm = summary["per_method"][m]
        st = pm["stats"]
        status = ", ".join(f"{k} {v}" for k, v in pm["status_counts"].items())
        t.add_row(m, *(_ci(st[key]) for key, _ in _HEADLINE), _ci(st["collisions"]), status)
    out.print(t)
    consistency = [
        (k, lbl) for k, lbl in _CONSISTENCY if k in summary["per_method"][methods[0]]["stats"]
    ]
    if consistency:
        ct = Table(title="temporal consistency of the allocation (means over the trials)")
        ct.add_column("method")
        for _, label in consistency:
            ct.add_column(label, justify="right")
        for m in methods:
            st = summary["per_method"][m]["stats"]
            ct.add_row(m, *(_mean(st[key]) for key, _ in consistency))
        out.print(ct)
    if len(methods) < 2:
        return
    first = methods[0]
    pt = Table(title=f"paired differences {first} - other (same trial seeds)")
    for col in (
        "metric",
        "vs",
        "mean diff [95% CI]",
        "rel. %",
        "p (t)",
        "p (Wilcoxon)",
        "d_z",
        "n",
    ):
        pt.add_column(col, justify="right" if col not in ("metric", "vs") else "left")
    labels = dict(_HEADLINE)
    for p in summary["paired"]:
        if p["method_a"] != first or p["metric"] not in labels:
            continue
        diff = "-" if p["mean_diff"] is None else f"{p['mean_diff']:.3f}"
        if p["ci95_low"] is not None:
            diff += f" [{p['ci95_low']:.3f}, {p['ci95_high']:.3f}]"
        rel = "-" if p["rel_diff_pct"] is None else f"{p['rel_diff_pct']:+.1f}"
        dz = "-" if p["cohen_dz"] is None else f"{p['cohen_dz']:.2f}"
        pt.add_row(
            labels[p["metric"]],
            p["method_b"],
            diff,
            rel,
            _p(p["t_pvalue"]),
            _p(p["wilcoxon_pvalue"]),
            dz,
            str(p["n"]),
        )
    out.print(pt)
