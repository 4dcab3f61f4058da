"""Parameter sweeps (``dpafsa sweep``): a compare experiment at every point of a grid.

The grid is the cartesian product of ``--grid key=v1,v2,...`` options (keys
are scenario paths as for ``--set``; values are parsed as YAML by the
scenario layer).  Every point is a complete compare experiment in its own
folder, and all trials of all points go through one executor stream, so the
workers stay busy across points.  Nothing but per-point summaries is held in
memory; trials are written as they finish.

Results folder
--------------
::

    manifest.json     {"schema": "dpafsa.compare/1", "kind": "sweep", "scenario",
                       "scenario_sha256" (of the base scenario.yaml), "methods", "field",
                       "trials", "seed", "version", "code", "grid": {key: [values]},
                       "points": [{"index", "folder", "overrides": {key: value}}]}
    scenario.yaml     the resolved base scenario (without the grid overrides)
    points/<index:04d>-<slug>/
                      a compare folder (see :mod:`dpafsa.experiments.montecarlo`) whose
                      manifest also has "point": {"index", "overrides"}
    sweep.csv         one row per point x method x metric: point, folder, one column
                      per grid key, method, metric, n, n_missing, mean, std, ci95_low,
                      ci95_high, median

Resume works as for compare: the top-level manifest must match (scenario,
methods, field, seed, code fingerprint and grid), then every point folder is checked and only
missing trials run.
"""

from __future__ import annotations

import csv
import io
import itertools
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from dpafsa import __version__
from dpafsa.experiments.executors import Executor, SerialExecutor
from dpafsa.experiments.montecarlo import (
    Experiment,
    Progress,
    check_builds,
    check_trials,
    draw_figures,
    parse_methods,
    resolve_scenario,
    run_experiments,
)
from dpafsa.experiments.results_folder import (
    SCHEMA,
    ExperimentError,
    atomic_write_text,
    csv_cell,
    open_results_folder,
)
from dpafsa.experiments.run_folder import write_json
from dpafsa.experiments.trials import code_fingerprint, sha256_text
from dpafsa.metrics import SUMMARY_KEYS

SWEEP_KEYS = ("scenario", "scenario_sha256", "methods", "field", "seed", "code", "grid")
SWEEP_STATS = ("n", "n_missing", "mean", "std", "ci95_low", "ci95_high", "median")


def parse_grid(specs: Sequence[str]) -> dict[str, list[str]]:
    """``["sim.dt_s=0.05,0.1", "vehicles.radius_m=0.06"]`` -> ``{key: [values]}`` (order kept).

    Values are split on commas and kept as text; the scenario layer parses
    and validates them.
    """
    if isinstance(specs, str):
        specs = [specs]
    grid: dict[str, list[str]] = {}
    for spec in specs:
        if "=" not in spec:
            raise ExperimentError(f"--grid: expected key=v1,v2,..., got {spec!r}")
        key, text = spec.split("=", 1)
        key = key.strip()
        values = [v.strip() for v in text.split(",")]
        if not key or not all(values):
            raise ExperimentError(
                f"--grid: expected key=v1,v2,... with non-empty values, got {spec!r}"
            )
        if key == "run" or key.startswith("run."):
            raise ExperimentError(
                f"--grid: {key} is set by the sweep itself; use --methods, --seed or --field"
            )
        if key in grid:
            raise ExperimentError(f"--grid: key {key!r} given more than once")
        if len(set(values)) != len(values):
            raise ExperimentError(f"--grid: {key} repeats a value in {spec!r}")
        grid[key] = values
    if not grid:
        raise ExperimentError("--grid: give at least one key=v1,v2,...")
    return grid


def grid_points(grid: dict[str, list[str]]) -> list[dict[str, str]]:
    """The cartesian product of the grid, the last key varying fastest."""
    keys = list(grid)
    return [
        dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(grid[k] for k in keys))
    ]


def point_folder(index: int, point: dict[str, str]) -> str:
    """``0003-dt_s-0.05_radius_m-0.06``: index plus a readable, file-system-safe slug."""
    parts = [f"{key.rsplit('.', 1)[-1]}-{value}" for key, value in point.items()]
    slug = re.sub(r"[^A-Za-z0-9._-]+", "-", "_".join(parts)).strip("-")[:80]
    return f"{index:04d}-{slug}" if slug else f"{index:04d}"


@dataclass(frozen=True)
class SweepResult:
    """A finished sweep: its folder, the per-point folders, trials run now vs reused."""

    out: Path
    points: list[Path]
    ran: int
    reused: int


@dataclass
class SweepPlan:
    """An opened sweep: its folder, grid, points and one compare experiment per point."""

    out: Path
    grid: dict[str, list[str]]
    points: list[dict[str, str]]
    methods: list[str]
    experiments: list[Experiment]

    @property
    def n_done(self) -> int:
        return sum(e.n_done for e in self.experiments)


def prepare_sweep(
    scenario: str | os.PathLike,
    *,
    out: str | os.PathLike,
    grid: dict[str, list[str]] | Sequence[str],
    methods: str | Sequence[str] = ("dpaf-sa", "hungarian-dp"),
    trials: int = 10,
    seed: int | None = None,
    field: str | None = None,
    overrides: Sequence[str] = (),
) -> SweepPlan:
    """Resolve every grid point and open (create or check) the sweep folder; run nothing.

    The trials of :attr:`SweepPlan.experiments` can go into one executor
    stream with other experiments (:func:`dpafsa.experiments.montecarlo.run_experiments`);
    :func:`finish_sweep` then writes the summaries.
    """
    grid = dict(grid) if isinstance(grid, dict) else parse_grid(grid)
    names = parse_methods(methods)
    trials = check_trials(trials)
    out = Path(out)
    base_cfg, base_yaml = resolve_scenario(scenario, overrides=overrides, seed=seed, field=field)
    seed = int(base_cfg.run.seed)
    points = grid_points(grid)
    experiments = []
    for index, point in enumerate(points):
        over = [*overrides, *(f"{k}={v}" for k, v in point.items())]
        cfg, yaml_text = resolve_scenario(scenario, overrides=over, seed=seed, field=field)
        check_builds(cfg, names)
        experiments.append(
            Experiment(
                out=out / "points" / point_folder(index, point),
                scenario=cfg.name,
                yaml_text=yaml_text,
                methods=names,
                field=cfg.run.field,
                trials=trials,
                seed=seed,
                extra={"point": {"index": index, "overrides": point}},
            )
        )
    manifest = {
        "schema": SCHEMA,
        "kind": "sweep",
        "scenario": base_cfg.name,
        "scenario_sha256": sha256_text(base_yaml),
        "methods": names,
        "field": base_cfg.run.field,
        "trials": trials,
        "seed": seed,
        "version": __version__,
        "code": code_fingerprint(),
        "grid": grid,
        "points": [
            {"index": i, "folder": e.out.relative_to(out).as_posix(), "overrides": p}
            for i, (e, p) in enumerate(zip(experiments, points, strict=True))
        ],
    }
    old = open_results_folder(out, manifest, compare_keys=SWEEP_KEYS)
    out.mkdir(parents=True, exist_ok=True)
    spath = out / "scenario.yaml"
    if old is None or not spath.exists():
        atomic_write_text(spath, base_yaml)
    elif sha256_text(spath.read_text(encoding="utf-8")) != manifest["scenario_sha256"]:
        raise ExperimentError(
            f"--out: {spath} does not match {out / 'manifest.json'} (edited?); use another folder"
        )
    if old != manifest:
        write_json(out / "manifest.json", manifest)
    for e in experiments:
        e.open()
    return SweepPlan(out, grid, points, names, experiments)


def finish_sweep(
    plan: SweepPlan, *, figures: bool = True, executor: Executor | None = None
) -> list[dict]:
    """Finalize every point (its compare files) and write ``sweep.csv``; the point summaries.

    The points' figures are drawn last, all at once, in ``executor``'s worker
    processes when they are local (:func:`~dpafsa.experiments.montecarlo.draw_figures`).
    """
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["point", "folder", *plan.grid, "method", "metric", *SWEEP_STATS])
    summaries = []
    jobs = []
    for i, (e, point) in enumerate(zip(plan.experiments, plan.points, strict=True)):
        summary, point_jobs = e.finalize_data()
        summaries.append(summary)
        jobs += point_jobs
        folder = e.out.relative_to(plan.out).as_posix()
        for m in plan.methods:
            stats = summary["per_method"][m]["stats"]
            for key in SUMMARY_KEYS:
                w.writerow(
                    [
                        i,
                        folder,
                        *point.values(),
                        m,
                        key,
                        *(csv_cell(stats[key][c]) for c in SWEEP_STATS),
                    ]
                )
    atomic_write_text(plan.out / "sweep.csv", buf.getvalue())
    if figures:
        draw_figures(jobs, executor)
    return summaries


def run_sweep(
    scenario: str | os.PathLike,
    *,
    out: str | os.PathLike,
    grid: dict[str, list[str]] | Sequence[str],
    methods: str | Sequence[str] = ("dpaf-sa", "hungarian-dp"),
    trials: int = 10,
    seed: int | None = None,
    field: str | None = None,
    overrides: Sequence[str] = (),
    executor: Executor | None = None,
    progress: Progress | None = None,
    figures: bool = True,
) -> SweepResult:
    """Run (or resume) a compare experiment at every grid point into ``out``.

    Parameters are those of :func:`dpafsa.experiments.montecarlo.run_compare`
    plus ``grid`` (``{key: [values]}`` or ``--grid`` strings).

    Raises
    ------
    ExperimentError, ScenarioError : bad options, grid values or folder (one line).
    TaskError : a trial raised (finished trials stay on disk; re-run resumes).
    """
    plan = prepare_sweep(
        scenario,
        out=out,
        grid=grid,
        methods=methods,
        trials=trials,
        seed=seed,
        field=field,
        overrides=overrides,
    )
    reused = plan.n_done
    ran = run_experiments(plan.experiments, executor or SerialExecutor(), progress=progress)
    finish_sweep(plan, figures=figures, executor=executor)
    return SweepResult(plan.out, [e.out for e in plan.experiments], ran, reused)
