"""Paired Monte Carlo comparisons and parameter sweeps: ``compare``, ``sweep``.

Both are the ``dpafsa compare`` / ``dpafsa sweep`` commands (which call
them): the same results folder (resumable, fingerprinted), the same seeds and
the same executors; the tables come back as plain records and, where pandas
is installed, as DataFrames.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dpafsa.api._scenario import override_strings, yaml_text
from dpafsa.experiments.executors import Executor
from dpafsa.experiments.montecarlo import Experiment, run_compare
from dpafsa.experiments.results_folder import ExperimentError
from dpafsa.experiments.stats import DESCRIBE_KEYS
from dpafsa.experiments.sweep import SWEEP_STATS, parse_grid, run_sweep
from dpafsa.metrics import SUMMARY_KEYS

Progress = Callable[[int, int], None]
Record = dict[str, Any]
#: Columns of a per-trial record (those of ``trials.csv``).
TRIAL_COLUMNS = ("method", "trial", "status", "sim_status", *SUMMARY_KEYS, "wall_time_s")


class _Tables:
    """``frame(table)``: a ``<table>_records`` attribute as a pandas DataFrame."""

    def frame(self, table: str = "trial") -> Any:
        """One of the tables as a pandas DataFrame (pandas is optional).

        Parameters
        ----------
        table : str
            ``"trial"`` (``trial_records``), ``"summary"`` (``summary_records``)
            or, for a comparison, ``"paired"`` (``paired_records``).

        Returns
        -------
        pandas.DataFrame
            One row per record.

        Raises
        ------
        ImportError
            If pandas is not installed (the records are there all the same).
        """
        records = getattr(self, f"{table}_records", None)
        if not isinstance(records, list):
            names = [k[: -len("_records")] for k in vars(self) if k.endswith("_records")]
            raise ValueError(f"table: unknown {table!r}; allowed: {', '.join(names)}")
        try:
            import pandas as pd
        except ImportError:
            raise ImportError(
                "frame() needs pandas (pip install pandas); the same tables are plain records "
                f"in .{table}_records"
            ) from None
        return pd.DataFrame.from_records(records)


@dataclass(frozen=True, eq=False)
class Comparison(_Tables):
    """A finished paired comparison (``dpafsa compare``).

    Attributes
    ----------
    out : pathlib.Path or None
        The results folder, or None when [`compare`][dpafsa.api.compare] ran in a temporary one.
    summary : dict
        The content of ``summary.json``: per-method statistics, paired tests,
        mean E(t) curves.
    trial_records : list of dict
        One record per method and trial, the columns of ``trials.csv``
        (``method, trial, status, sim_status``, the summary metrics,
        ``wall_time_s``), with None for undefined values.
    summary_records : list of dict
        One record per method and metric: ``method, metric`` and the
        statistics of ``summary.csv`` (n, mean, std, 95 % CI, ...).
    paired_records : list of dict
        One record per metric and method pair: ``metric, method_a,
        method_b`` and the paired statistics of ``paired.csv``.
    ran, reused : int or None
        Trials computed now and trials found finished in the folder (None for
        the points of a [`Sweep`][dpafsa.api.Sweep], which counts them for all points).
    """

    out: Path | None
    summary: dict[str, Any]
    trial_records: list[Record]
    summary_records: list[Record]
    paired_records: list[Record]
    ran: int | None
    reused: int | None

    @property
    def methods(self) -> list[str]:
        """The compared methods, in the order given (the first is ``method_a`` of every pair)."""
        return list(self.summary["methods"])

    @property
    def trials(self) -> int:
        """Trials per method."""
        return int(self.summary["trials"])

    def values(self, method: str, metric: str) -> np.ndarray:
        """Per-trial values of one metric for one method.

        Parameters
        ----------
        method : str
            One of [`methods`][dpafsa.api.Comparison.methods].
        metric : str
            A summary metric key (``f_rmse_m``, ``d_min_m``, ``t_conv_s``, ...).

        Returns
        -------
        numpy.ndarray
            (trials,) float64 in trial order; NaN where undefined (e.g. T_Conv
            of a trial that never converged).
        """
        if method not in self.methods:
            raise ValueError(f"method: {method!r} was not compared; allowed: {self.methods}")
        if metric not in SUMMARY_KEYS:
            raise ValueError(f"metric: unknown {metric!r}; allowed: {', '.join(SUMMARY_KEYS)}")
        rows = sorted((r for r in self.trial_records if r["method"] == method), key=_by_trial)
        return np.array([np.nan if r[metric] is None else r[metric] for r in rows], dtype=float)

    def error_curves(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Mean formation error E(t) over the trials, per method.

        Returns
        -------
        dict of str to (numpy.ndarray, numpy.ndarray)
            method -> ``(t (K,) [s], mean E (K,) [m])`` sampled every 0.5 s.
        """
        return {
            m: (np.asarray(c["t_s"], dtype=float), np.asarray(c["mean_E_m"], dtype=float))
            for m, c in self.summary["error_curves"].items()
        }


@dataclass(frozen=True, eq=False)
class Sweep(_Tables):
    """A finished parameter sweep (``dpafsa sweep``): a comparison at every grid point.

    Attributes
    ----------
    out : pathlib.Path or None
        The results folder, or None when [`sweep`][dpafsa.api.sweep] ran in a temporary one.
    grid : dict of str to list of str
        Scenario key -> the values swept (as YAML text), in grid order; the
        last key varies fastest.
    points : list of Comparison
        The comparison at each grid point, in grid order.
    trial_records : list of dict
        Every trial of every point: ``point``, one column per grid key (the
        value as YAML text), then the columns of
        [`Comparison.trial_records`][dpafsa.api.Comparison.trial_records].
    summary_records : list of dict
        The rows of ``sweep.csv``: ``point``, ``folder``, one column per grid
        key, ``method, metric, n, n_missing, mean, std, ci95_low, ci95_high,
        median``.
    ran, reused : int
        Trials computed now and trials found finished in the folder.
    """

    out: Path | None
    grid: dict[str, list[str]]
    points: list[Comparison]
    trial_records: list[Record]
    summary_records: list[Record]
    ran: int
    reused: int

    def table(self, metric: str, method: str, *, stat: str = "mean") -> np.ndarray:
        """One statistic of one metric over the grid, as an array for a heat map.

        Parameters
        ----------
        metric : str
            A summary metric key (``f_rmse_m``, ``d_min_m``, ``t_conv_s``, ...).
        method : str
            One of the swept methods.
        stat : str
            ``n``, ``n_missing``, ``mean``, ``std``, ``ci95_low``,
            ``ci95_high`` or ``median``.

        Returns
        -------
        numpy.ndarray
            float64 of shape ``(len(values of key 1), len(values of key 2), ...)``
            in the order of [`grid`][dpafsa.api.Sweep.grid]; NaN where undefined.
        """
        if stat not in SWEEP_STATS:
            raise ValueError(f"stat: unknown {stat!r}; allowed: {', '.join(SWEEP_STATS)}")
        if metric not in SUMMARY_KEYS:
            raise ValueError(f"metric: unknown {metric!r}; allowed: {', '.join(SUMMARY_KEYS)}")
        rows = {
            r["point"]: r[stat]
            for r in self.summary_records
            if r["method"] == method and r["metric"] == metric
        }
        if not rows:
            methods = sorted({r["method"] for r in self.summary_records})
            raise ValueError(f"method: {method!r} was not swept; allowed: {methods}")
        flat = [np.nan if rows[i] is None else rows[i] for i in range(len(self.points))]
        return np.array(flat, dtype=float).reshape([len(v) for v in self.grid.values()])


def _by_trial(r: Record) -> int:
    return int(r["trial"])


@contextlib.contextmanager
def _place(
    out: str | os.PathLike | None,
    kind: str,
    executor: Executor | None,
    workers: int | None,
    scheduler: str | None,
) -> Iterator[tuple[Path, Executor]]:
    """The results folder (checked, or a temporary one) and the executor (closed if made here)."""
    from dpafsa.experiments.executors import make_executor
    from dpafsa.experiments.run_folder import check_out_path

    if executor is not None and (workers is not None or scheduler is not None):
        raise ExperimentError("executor: give an executor or workers/scheduler, not both")
    with contextlib.ExitStack() as stack:
        if out is not None:
            folder = check_out_path(out)
        else:
            tmp = stack.enter_context(tempfile.TemporaryDirectory(prefix=f"dpafsa-{kind}-"))
            folder = Path(tmp) / kind
        if executor is None:
            # started: local workers load dpafsa while the scenario is checked
            executor = make_executor(workers=workers, scheduler=scheduler, start=True)
            stack.callback(executor.close)
        yield folder, executor


def _options(overrides, values, methods, trials, seed, field, progress) -> dict[str, Any]:
    """The keyword arguments ``compare`` and ``sweep`` pass on unchanged."""
    return {
        "methods": methods,
        "trials": trials,
        "seed": seed,
        "field": field,
        "overrides": override_strings(overrides, values=values),
        "progress": progress,
    }


def _read_comparison(
    folder: Path, summary: dict, *, keep: bool, ran: int | None, reused: int | None
) -> Comparison:
    """The tables of a finished compare folder (trial files read through `Experiment`)."""
    exp = Experiment(
        out=folder,
        scenario=summary["scenario"],
        yaml_text=(folder / "scenario.yaml").read_text(encoding="utf-8"),
        methods=list(summary["methods"]),
        field=summary["field"],
        trials=int(summary["trials"]),
        seed=int(summary["seed"]),
    )
    trial_records = []
    for m in exp.methods:
        for rec in exp.records(m):
            row = {
                "method": m,
                "trial": rec["trial"],
                "status": str(rec.get("status")),
                "sim_status": rec.get("sim_status"),
            }
            row.update({k: rec["metrics"].get(k) for k in SUMMARY_KEYS})
            row["wall_time_s"] = (rec.get("timing") or {}).get("wall_time_s")
            trial_records.append(row)
    summary_records = [
        {
            "method": m,
            "metric": key,
            **{c: summary["per_method"][m]["stats"][key][c] for c in DESCRIBE_KEYS},
        }
        for m in exp.methods
        for key in SUMMARY_KEYS
    ]
    paired_records = [dict(p) for p in summary["paired"]]
    return Comparison(
        out=folder if keep else None,
        summary=summary,
        trial_records=trial_records,
        summary_records=summary_records,
        paired_records=paired_records,
        ran=ran,
        reused=reused,
    )


def compare(
    scenario: str | os.PathLike,
    *overrides: str | Mapping[str, Any],
    methods: str | Sequence[str] = ("dpaf-sa", "hungarian-dp", "static", "milp"),
    trials: int = 30,
    seed: int | None = None,
    field: str | None = None,
    out: str | os.PathLike | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    executor: Executor | None = None,
    progress: Progress | None = None,
    figures: bool = True,
    **values: Any,
) -> Comparison:
    """Paired Monte Carlo comparison of methods (``dpafsa compare``).

    Trial k of every method starts from the same randomised scenario, drawn
    from ``SeedSequence(seed, spawn_key=(k,))``, so
    ``run(scenario, method=m, seed=seed, trial=k)`` reruns any trial alone.

    Parameters
    ----------
    scenario : str or os.PathLike
        Built-in scenario name or path of a scenario YAML file.
    *overrides : str or Mapping
        Scenario overrides, as for [`load_scenario`][dpafsa.api.load_scenario].
    methods : str or sequence of str
        Methods to compare, comma-separated or a list; the first is compared
        with each of the others in the paired tests.
    trials : int
        Trials per method, >= 1.
    seed : int, optional
        Root seed (default: the scenario's ``run.seed``).
    field : str, optional
        Repulsive field for every method (``cotangent`` or ``classic``).
    out : str or os.PathLike, optional
        Results folder, created or resumed (finished trials are never redone;
        a folder of another experiment or other code is refused). Default: a
        temporary folder, removed once the tables are read (no figures).
    workers : int, optional
        Local worker processes (default: all cores; 1 runs in this process).
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a Dask scheduler instead of local workers.
    executor : Executor, optional
        An executor of `dpafsa.experiments.executors` to use (not closed
        here) instead of ``workers`` / ``scheduler``.
    progress : callable, optional
        ``progress(done, total)`` after every finished trial.
    figures : bool
        Render ``figures/boxplots.png`` and ``figures/error_overlay.png``.
    **values
        Section overrides, as for [`load_scenario`][dpafsa.api.load_scenario].

    Returns
    -------
    Comparison
        The per-trial table, the summary and the paired tests.

    Raises
    ------
    ScenarioError
        A bad scenario override or value (field path in ``err.path``).
    ExperimentError
        A bad option (methods, trials) or an unusable results folder.

    Notes
    -----
    Local worker processes are forked from a fresh forkserver process
    (``spawn`` where there is none), never from this one: a method registered
    in this process only (not through a plug-in) is unknown to them when the
    registering code is not importable there; use ``workers=1`` for those.
    """
    options = _options(overrides, values, methods, trials, seed, field, progress)
    keep = out is not None
    with _place(out, "compare", executor, workers, scheduler) as (folder, ex):
        res = run_compare(scenario, out=folder, executor=ex, figures=figures and keep, **options)
        return _read_comparison(folder, res.summary, keep=keep, ran=res.ran, reused=res.reused)


def sweep(
    scenario: str | os.PathLike,
    *overrides: str | Mapping[str, Any],
    grid: Mapping[str, Sequence[Any]] | Sequence[str],
    methods: str | Sequence[str] = ("dpaf-sa", "hungarian-dp"),
    trials: int = 10,
    seed: int | None = None,
    field: str | None = None,
    out: str | os.PathLike | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    executor: Executor | None = None,
    progress: Progress | None = None,
    figures: bool = True,
    **values: Any,
) -> Sweep:
    """A paired comparison at every point of a parameter grid (``dpafsa sweep``).

    Parameters
    ----------
    scenario : str or os.PathLike
        Built-in scenario name or path of a scenario YAML file.
    *overrides : str or Mapping
        Overrides applied at every point, as for [`load_scenario`][dpafsa.api.load_scenario].
    grid : Mapping or sequence of str
        ``{"control.k_u1": [0.3, 0.5], "sim.dt_s": [0.05, 0.1]}`` (Python
        values) or the CLI's ``["control.k_u1=0.3,0.5", ...]``; the cartesian
        product is swept, the last key varying fastest. ``run.*`` keys are
        not allowed (use ``methods``, ``seed``, ``field``).
    methods, trials, seed, field, out, workers, scheduler, executor, progress, figures
        As for [`compare`][dpafsa.api.compare] (``trials`` per method and point).
    **values
        Section overrides, as for [`load_scenario`][dpafsa.api.load_scenario].

    Returns
    -------
    Sweep
        Every point's comparison, the per-trial table and the summary table.

    Raises
    ------
    ScenarioError
        A bad override or grid value (field path in ``err.path``).
    ExperimentError
        A bad option (grid, methods, trials) or an unusable results folder.
    """
    grid_text = _grid_text(grid)
    options = _options(overrides, values, methods, trials, seed, field, progress)
    keep = out is not None
    with _place(out, "sweep", executor, workers, scheduler) as (folder, ex):
        res = run_sweep(
            scenario, out=folder, grid=grid_text, executor=ex, figures=figures and keep, **options
        )
        points = []
        trial_records: list[Record] = []
        summary_records: list[Record] = []
        for index, pfolder in enumerate(res.points):
            summary = json.loads((pfolder / "summary.json").read_text(encoding="utf-8"))
            comp = _read_comparison(pfolder, summary, keep=keep, ran=None, reused=None)
            point = comp.summary["point"]["overrides"]
            points.append(comp)
            rel = pfolder.relative_to(folder).as_posix()
            trial_records += [{"point": index, **point, **r} for r in comp.trial_records]
            summary_records += [
                {
                    "point": index,
                    "folder": rel,
                    **point,
                    "method": r["method"],
                    "metric": r["metric"],
                    **{c: r[c] for c in SWEEP_STATS},
                }
                for r in comp.summary_records
            ]
        return Sweep(
            out=folder if keep else None,
            grid=grid_text,
            points=points,
            trial_records=trial_records,
            summary_records=summary_records,
            ran=res.ran,
            reused=res.reused,
        )


def _grid_text(grid: Mapping[str, Sequence[Any]] | Sequence[str]) -> dict[str, list[str]]:
    """The grid as ``{key: [YAML text]}``, checked like ``--grid`` options."""
    if not isinstance(grid, Mapping):
        return parse_grid(list(grid) if not isinstance(grid, str) else [grid])
    text: dict[str, list[str]] = {}
    for key, vals in grid.items():
        if isinstance(vals, str) or not isinstance(vals, Sequence | np.ndarray):
            raise ExperimentError(f"grid: {key}: expected a list of values, got {vals!r}")
        text[str(key)] = [yaml_text(v) for v in vals]
    if any("," in v for vals in text.values() for v in vals):
        # list values: parse_grid would split them; its other checks are repeated here
        for key, vals in text.items():
            if not vals or len(set(vals)) != len(vals) or key.split(".")[0] == "run":
                raise ExperimentError(
                    f"grid: {key}: give distinct values of a non-run key, got {vals!r}"
                )
        return text
    return parse_grid([f"{k}={','.join(v)}" for k, v in text.items()])
