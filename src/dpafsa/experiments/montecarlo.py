"""Monte Carlo comparison of methods (``dpafsa compare``): trials, results folder, resume.

Design
------
A *task* (:class:`TrialTask`) is the fully resolved scenario YAML text, a
method, the root seed and a trial index; :func:`run_trial` turns it into a
JSON-ready record, deterministic except its ``timing`` block and the
wall-clock allocation times ``metrics.alloc_ms_median/p99``.  Trial ``k`` of
every method uses ``SeedSequence(entropy=seed, spawn_key=(k,))`` (a paired
design: the same randomised starts and obstacle jitter for every method), so
``dpafsa run <scenario.yaml> --method M --seed S --trial K`` reproduces it.
Tasks go to an executor (:mod:`dpafsa.experiments.executors`) and each
finished trial is written atomically to its own file as it arrives.

Results folder (``--out DIR``)
------------------------------
::

    manifest.json            {"schema": "dpafsa.compare/1", "kind": "compare", "scenario",
                              "scenario_sha256" (of scenario.yaml), "methods", "field",
                              "trials", "seed", "version", "code": code_fingerprint()}
    scenario.yaml            the resolved scenario (run.seed = seed, run.trial = null)
    trials/<method>/trial-<k:04d>.json
                             one finished trial: the metrics document of
                             RunOutcome.metrics_document() (keys scenario, method, field,
                             seed, trial, version, status, sim_status, sim_message, metrics,
                             allocator_status_counts, escape, timing) plus "schema":
                             "dpafsa.trial/1", "seed_sequence": {"entropy", "spawn_key"},
                             "code" (code_fingerprint() of the process that ran it),
                             "initial_positions_m" (N x 3) and "error_curve":
                             {"t_s": [...], "E_m": [...]} (E(t) every ~0.5 s; null where
                             no vehicle is alive)
    trials.csv               one row per method x trial: method, trial, status, sim_status,
                             the summary-row metrics, wall_time_s
    summary.csv              one row per method x metric: describe() statistics
    paired.csv               one row per metric x (method_a, method_b): paired_comparison()
    summary.json             "per_method": {method: {"n_trials", "status_counts",
                             "stats": {metric: describe()}}}, "paired": [{"metric",
                             "method_a", "method_b", ...paired_comparison()}],
                             "error_curves": {method: {"t_s", "mean_E_m", "n"}}
    figures/boxplots.png, figures/error_overlay.png

Everything after ``trials/`` is derived: regenerated from the trial files
when all trials are done, so it is consistent after a resume.  Statistics of
the methods are over trials 0..n-1; differences are ``method_a - method_b``
for every pair in ``--methods`` order (the first method is ``a`` against
all later ones).

Resume: an existing folder must hold a manifest of this schema and kind with
the same scenario, methods, seed, field and code fingerprint (the trial
count may grow); its
trial files must all be readable and consistent; then only the missing
trials run.  Stale temporary files of a killed run are removed.

Code fingerprint: bit-identical results need identical numerical code, so
every trial records :func:`code_fingerprint` (a hash of the dpafsa sources
that compute numbers, plus the Python, numpy, scipy and numba versions).  A
trial computed by a worker whose fingerprint differs from this process's
stops the run (a Dask worker with another install), and a folder written by
other code is not resumed.

This module imports neither dask nor matplotlib at import time.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from dataclasses import field as dc_field
from pathlib import Path
from typing import Any

import numpy as np

from dpafsa import __version__
from dpafsa.experiments.executors import Executor, ProcessExecutor, SerialExecutor, TaskError
from dpafsa.experiments.results_folder import (
    SCHEMA,
    ExperimentError,
    atomic_figure,
    atomic_write_text,
    csv_cell,
    open_results_folder,
    read_json,
    remove_temp_files,
    trial_index,
    write_csv,
)
from dpafsa.experiments.run_folder import write_json
from dpafsa.experiments.stats import (
    DESCRIBE_KEYS,
    PAIRED_KEYS,
    describe,
    import_scipy_stats_in_background,
    paired_comparison,
)
from dpafsa.experiments.trials import (
    TRIAL_SCHEMA,
    TrialTask,
    code_fingerprint,
    code_mismatch,
    run_trial,
    sha256_text,
)
from dpafsa.metrics import SUMMARY_KEYS

__all__ = [
    "COMPARE_KEYS",
    "CompareResult",
    "Experiment",
    "chunk_size",
    "parse_methods",
    "prepare_compare",
    "resolve_scenario",
    "run_compare",
    "run_experiments",
    "run_trials",
]

SUMMARY_SCHEMA = "dpafsa.summary/1"

Progress = Callable[[int, int], None]


# ----------------------------------------------------------------------------- resolving
def parse_methods(methods: str | Sequence[str]) -> list[str]:
    """``"dpaf-sa,static"`` or a list -> validated list of method names (order kept)."""
    from dpafsa.methods import METHODS, plugin_failures

    names = (
        [m.strip() for m in methods.split(",")]
        if isinstance(methods, str)
        else [str(m).strip() for m in methods]
    )
    names = [m for m in names if m]
    if not names:
        raise ExperimentError(f"--methods: give at least one method; allowed: {', '.join(METHODS)}")
    for m in names:
        if m.startswith("policy:"):  # a learnt policy file (dpafsa.policies)
            from dpafsa.policies import base_method

            try:
                base_method(m)
            except ValueError as exc:
                raise ExperimentError(f"--methods: {exc}") from None
            continue
        if m not in METHODS:
            raise ExperimentError(
                f"--methods: unknown method {m!r}; allowed: {', '.join(METHODS)}"
                + plugin_failures()
            )
    dup = sorted({m for m in names if names.count(m) > 1})
    if dup:
        raise ExperimentError(f"--methods: {', '.join(dup)} given more than once")
    return names


def method_folder(method: str) -> str:
    """The folder name of a method's trials: the name, with a policy file's path flattened
    (``policy:runs/p.npz`` -> ``policy_runs_p.npz``)."""
    return method.replace(":", "_").replace("/", "_").replace("\\", "_")


def resolve_scenario(
    scenario: str | os.PathLike,
    *,
    overrides: Sequence[str] = (),
    seed: int | None = None,
    field: str | None = None,
):
    """Load the scenario with ``overrides``; pin run.seed (and run.field), clear run.trial.

    Returns ``(cfg, yaml_text)`` where ``yaml_text`` is the resolved scenario
    every trial runs from.
    """
    from dpafsa.scenario import dump_scenario, load_scenario

    extra = ["run.trial=null"]
    if seed is not None:
        extra.append(f"run.seed={int(seed)}")
    if field is not None:
        extra.append(f"run.field={field}")
    cfg = load_scenario(scenario, overrides=[*overrides, *extra])
    return cfg, dump_scenario(cfg)


def check_builds(cfg, methods: Sequence[str]) -> None:
    """Build trial 0 of every method once here, so a bad scenario fails before any worker starts."""
    from dpafsa.policies import base_method
    from dpafsa.scenario import prepare_run

    for m in methods:
        prepare_run(cfg, method=base_method(m), trial=0)


COMPARE_KEYS = ("scenario", "scenario_sha256", "methods", "field", "seed", "code")


@dataclass
class Experiment:
    """One compare experiment in one results folder (a ``dpafsa compare`` or a sweep point)."""

    out: Path
    scenario: str
    yaml_text: str
    methods: list[str]
    field: str | None
    trials: int
    seed: int
    extra: dict = dc_field(default_factory=dict)
    done: dict[str, set[int]] = dc_field(default_factory=dict)

    @property
    def manifest(self) -> dict:
        return {
            "schema": SCHEMA,
            "kind": "compare",
            "scenario": self.scenario,
            "scenario_sha256": sha256_text(self.yaml_text),
            "methods": list(self.methods),
            "field": self.field,
            "trials": self.trials,
            "seed": self.seed,
            "version": __version__,
            "code": code_fingerprint(),
            **self.extra,
        }

    @property
    def total(self) -> int:
        return len(self.methods) * self.trials

    def trial_path(self, method: str, k: int) -> Path:
        return self.out / "trials" / method_folder(method) / f"trial-{k:04d}.json"

    def open(self) -> None:
        """Create the folder or check it for a resume; record which trials are done."""
        manifest = self.manifest
        old = open_results_folder(self.out, manifest, compare_keys=COMPARE_KEYS)
        self.out.mkdir(parents=True, exist_ok=True)
        spath = self.out / "scenario.yaml"
        if (
            old is not None
            and spath.exists()
            and sha256_text(spath.read_text(encoding="utf-8")) != manifest["scenario_sha256"]
        ):
            raise ExperimentError(
                f"--out: {spath} does not match {self.out / 'manifest.json'} (edited?); "
                "use another folder"
            )
        if old is None or not spath.exists():
            atomic_write_text(spath, self.yaml_text)
        if old != manifest:
            write_json(self.out / "manifest.json", manifest)
        remove_temp_files(self.out)
        self.done = {}
        for m in self.methods:
            folder = self.out / "trials" / method_folder(m)
            folder.mkdir(parents=True, exist_ok=True)
            remove_temp_files(folder)
            self.done[m] = set()
            for p in sorted(folder.glob("trial-*.json")):
                k = trial_index(p)
                if k is None:
                    continue
                self._check_trial_file(p, m, k)
                self.done[m].add(k)

    def _check_trial_file(self, path: Path, method: str, k: int) -> dict:
        rec = read_json(path)
        ok = (
            isinstance(rec, dict)
            and rec.get("schema") == TRIAL_SCHEMA
            and rec.get("method") == method
            and rec.get("trial") == k
            and rec.get("seed") == self.seed
            and isinstance(rec.get("metrics"), dict)
            and isinstance(rec.get("error_curve"), dict)
        )
        if not ok:
            raise ExperimentError(f"corrupt trial file {path}; delete it to re-run that trial")
        return rec

    def missing(self) -> Iterator[tuple[str, int]]:
        """(method, k) of the trials still to run, trial-major (pairs complete early)."""
        for k in range(self.trials):
            for m in self.methods:
                if k not in self.done.get(m, ()):
                    yield m, k

    @property
    def n_done(self) -> int:
        return sum(1 for m in self.methods for k in self.done.get(m, ()) if k < self.trials)

    def task(self, method: str, k: int) -> TrialTask:
        return TrialTask(self.yaml_text, method, self.seed, k)

    def store(self, method: str, k: int, record: dict) -> None:
        """Write a finished trial atomically."""
        write_json(self.trial_path(method, k), record, compact=True)
        self.done.setdefault(method, set()).add(k)

    def records(self, method: str) -> Iterator[dict]:
        """The trial records 0..n-1 of ``method``, read one at a time."""
        for k in range(self.trials):
            yield self._check_trial_file(self.trial_path(method, k), method, k)

    def finalize(self, *, figures: bool = True) -> dict:
        """Write trials.csv, summary.csv, paired.csv, summary.json, figures; return the summary."""
        summary, jobs = self.finalize_data()
        if figures:
            draw_figures(jobs)
        return summary

    def finalize_data(self) -> tuple[dict, list[FigureJob]]:
        """Write trials.csv, summary.csv, paired.csv, summary.json; the summary and figure jobs.

        The figures are left to the caller (:func:`draw_figures`), so a sweep can
        draw all its points' figures in its worker processes at once.
        """
        missing = [(m, k) for m, k in self.missing()]
        if missing:
            raise ExperimentError(
                f"{self.out}: {len(missing)} trials not finished; re-run to resume"
            )
        values: dict[str, dict[str, list]] = {
            m: {key: [] for key in SUMMARY_KEYS} for m in self.methods
        }
        status_counts: dict[str, dict[str, int]] = {m: {} for m in self.methods}
        curves: dict[str, dict] = {}
        eps_m = None
        trial_cols = ["method", "trial", "status", "sim_status", *SUMMARY_KEYS, "wall_time_s"]
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(trial_cols)
        for m in self.methods:
            acc = _CurveMean()
            for rec in self.records(m):
                row = {key: rec["metrics"].get(key) for key in SUMMARY_KEYS}
                for key in SUMMARY_KEYS:
                    values[m][key].append(row[key])
                st = str(rec.get("status"))
                status_counts[m][st] = status_counts[m].get(st, 0) + 1
                eps_m = rec["metrics"].get("eps_m", eps_m)
                acc.add(rec["error_curve"])
                wall = (rec.get("timing") or {}).get("wall_time_s")
                w.writerow(
                    [
                        m,
                        rec["trial"],
                        st,
                        rec.get("sim_status"),
                        *(csv_cell(row[k]) for k in SUMMARY_KEYS),
                        csv_cell(wall),
                    ]
                )
            curves[m] = acc.result()
        atomic_write_text(self.out / "trials.csv", buf.getvalue())

        per_method = {
            m: {
                "n_trials": self.trials,
                "status_counts": dict(sorted(status_counts[m].items())),
                "stats": {key: describe(values[m][key]) for key in SUMMARY_KEYS},
            }
            for m in self.methods
        }
        paired = []
        for key in SUMMARY_KEYS:
            for i, a in enumerate(self.methods):
                for b in self.methods[i + 1 :]:
                    paired.append(
                        {
                            "metric": key,
                            "method_a": a,
                            "method_b": b,
                            **paired_comparison(values[a][key], values[b][key]),
                        }
                    )
        summary = {
            "schema": SUMMARY_SCHEMA,
            **{k: v for k, v in self.manifest.items() if k != "schema"},
            "metrics": list(SUMMARY_KEYS),
            "eps_m": eps_m,
            "per_method": per_method,
            "paired": paired,
            "error_curves": curves,
        }
        write_csv(
            self.out / "summary.csv",
            ["method", "metric", *DESCRIBE_KEYS],
            (
                [m, key, *(per_method[m]["stats"][key][c] for c in DESCRIBE_KEYS)]
                for m in self.methods
                for key in SUMMARY_KEYS
            ),
        )
        write_csv(
            self.out / "paired.csv",
            ["metric", "method_a", "method_b", *PAIRED_KEYS, "notes"],
            (
                [
                    p["metric"],
                    p["method_a"],
                    p["method_b"],
                    *(p[c] for c in PAIRED_KEYS),
                    "; ".join(p["notes"]),
                ]
                for p in paired
            ),
        )
        write_json(self.out / "summary.json", summary)
        fig_dir = self.out / "figures"
        title = f"{self.scenario}: {self.trials} trials, seed {self.seed}"
        jobs = [
            FigureJob(fig_dir / "boxplots.png", "boxplots", values, title, eps_m),
            FigureJob(fig_dir / "error_overlay.png", "error_overlay", curves, title, eps_m),
        ]
        return summary, jobs


@dataclass(frozen=True)
class FigureJob:
    """One figure of a compare folder (picklable, so a local worker process can draw it).

    kind : ``"boxplots"`` (``data`` = the per-method metric values) or
    ``"error_overlay"`` (``data`` = the mean E(t) curves of the summary).
    """

    path: Path
    kind: str
    data: dict
    title: str
    eps_m: float | None


def draw_figure(job: FigureJob) -> None:
    """Draw one figure atomically (skipped when the optional viz dependencies are missing)."""
    try:
        from dpafsa.viz.figures import plot_boxplots, plot_error_overlay
    except ImportError:  # viz is optional for headless workers; the data files are complete
        return
    if job.kind == "boxplots":
        atomic_figure(job.path, lambda p: plot_boxplots(job.data, p, title=job.title))
        return
    overlay = {
        m: (np.asarray(c["t_s"]), np.asarray(c["mean_E_m"], dtype=float))
        for m, c in job.data.items()
    }
    atomic_figure(
        job.path,
        lambda p: plot_error_overlay(overlay, p, eps_m=job.eps_m, title=f"{job.title}: mean E(t)"),
    )


def draw_figures(jobs: Sequence[FigureJob], executor: Executor | None = None) -> None:
    """Draw ``jobs``: in ``executor``'s processes when they are local, else in this one.

    Local worker processes share this machine's files, so a sweep's point
    figures (a few tenths of a second each) are drawn in parallel; a Dask
    cluster's workers do not, so with any executor other than
    :class:`ProcessExecutor` the figures are drawn here, one after another.
    """
    for folder in sorted({job.path.parent for job in jobs}):
        folder.mkdir(parents=True, exist_ok=True)
        remove_temp_files(folder)
    if isinstance(executor, ProcessExecutor) and len(jobs) > 1:
        for _ in executor.map_unordered(draw_figure, enumerate(jobs)):
            pass
        return
    for job in jobs:
        draw_figure(job)


class _CurveMean:
    """Running mean of E(t) curves over trials, per sample (None values left out)."""

    def __init__(self) -> None:
        self.t: list | None = None
        self.sum: np.ndarray | None = None
        self.count: np.ndarray | None = None
        self.n = 0

    def add(self, curve: dict) -> None:
        e = np.array([np.nan if x is None else x for x in curve["E_m"]], dtype=float)
        if self.sum is None:
            self.t = list(curve["t_s"])
            self.sum = np.zeros(e.size)
            self.count = np.zeros(e.size, dtype=np.int64)
        n = min(e.size, self.sum.size)  # equal lengths within one scenario; be tolerant
        self.t, self.sum, self.count = self.t[:n], self.sum[:n], self.count[:n]
        ok = np.isfinite(e[:n])
        self.sum[ok] += e[:n][ok]
        self.count[ok] += 1
        self.n += 1

    def result(self) -> dict:
        if self.sum is None:
            return {"t_s": [], "mean_E_m": [], "n": 0}
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = self.sum / self.count
        return {
            "t_s": list(self.t),
            "mean_E_m": [float(x) if np.isfinite(x) else None for x in mean],
            "n": self.n,
        }


# ----------------------------------------------------------------------------- running
@dataclass(frozen=True)
class CompareResult:
    """A finished compare: its folder, summary and how many trials ran now vs were reused."""

    out: Path
    summary: dict
    ran: int
    reused: int


def run_trials(tasks: list[TrialTask]) -> list[dict[str, Any]]:
    """Run a chunk of trials in order in one process; their records (see :func:`run_trial`).

    A worker gets trials in chunks so that the per-task overhead (pickling the
    scenario text, a round trip to the pool or the Dask scheduler) is paid once
    per chunk, not once per millisecond-scale trial.
    """
    return [run_trial(t) for t in tasks]


def chunk_size(n_tasks: int, workers: int) -> int:
    """Trials per chunk: about 4 chunks per worker (load balance), at most 16, at least 1.

    One worker (this process) runs trial by trial, so progress stays per trial.
    """
    if workers <= 1:
        return 1
    return max(1, min(16, n_tasks // (4 * workers)))


def run_experiments(
    experiments: Sequence[Experiment],
    executor: Executor,
    *,
    progress: Progress | None = None,
) -> int:
    """Run the missing trials of all ``experiments`` in one executor stream; return how many ran.

    Trials go to the executor in chunks (:func:`chunk_size`, :func:`run_trials`);
    each finished trial is still written atomically to its own file as soon
    as its chunk returns, so an interrupted run resumes at the last finished
    chunk.  Results do not depend on the chunking: every trial carries its own
    seed.
    """
    total = sum(e.total for e in experiments)
    done = sum(e.n_done for e in experiments)
    if progress is not None:
        progress(done, total)
    todo = [((i, m, k), e.task(m, k)) for i, e in enumerate(experiments) for m, k in e.missing()]
    workers = int(getattr(executor, "workers", 1))
    size = chunk_size(len(todo), workers)
    chunks = [
        (tuple(tid for tid, _ in todo[a : a + size]), [t for _, t in todo[a : a + size]])
        for a in range(0, len(todo), size)
    ]
    ours = code_fingerprint()
    if workers > 1 and chunks:  # other processes run the trials: import the statistics meanwhile
        import_scipy_stats_in_background()
    ran = 0
    for ids, records in executor.map_unordered(run_trials, chunks):
        for (i, m, k), record in zip(ids, records, strict=True):
            mismatch = code_mismatch(record.get("code"), ours)
            if mismatch:  # e.g. a Dask worker with another install: not bit-identical, not stored
                raise TaskError(
                    (i, m, k),
                    f"the worker runs other numerical code than this machine ({mismatch}); "
                    "install the same dpafsa and library versions everywhere",
                )
            experiments[i].store(m, k, record)
            ran += 1
        if progress is not None:
            progress(done + ran, total)
    return ran


def run_compare(
    scenario: str | os.PathLike,
    *,
    out: str | os.PathLike,
    methods: str | Sequence[str] = ("dpaf-sa", "hungarian-dp", "static", "milp"),
    trials: int = 30,
    seed: int | None = None,
    field: str | None = None,
    overrides: Sequence[str] = (),
    executor: Executor | None = None,
    progress: Progress | None = None,
    figures: bool = True,
) -> CompareResult:
    """Run (or resume) a paired Monte Carlo comparison of ``methods`` into ``out``.

    Parameters
    ----------
    scenario : built-in name or YAML path; ``overrides`` as for ``--set``.
    out : results folder (created, or resumed if it holds this experiment).
    methods : method names (``dpafsa.methods.METHODS``), comma-separated or a list.
    trials : trials per method, >= 1; seed : root seed (default: the file's run.seed).
    field : repulsive field for every method (default: the scenario's run.field).
    executor : where trials run (default :class:`SerialExecutor`); not closed here.
    progress : ``progress(done, total)`` after every finished trial.
    figures : render the PNGs.

    Raises
    ------
    ExperimentError, ScenarioError : bad options or folder (one line).
    TaskError : a trial raised (finished trials stay on disk; re-run resumes).
    """
    exp = prepare_compare(
        scenario,
        out=out,
        methods=methods,
        trials=trials,
        seed=seed,
        field=field,
        overrides=overrides,
    )
    reused = exp.n_done
    ran = run_experiments([exp], executor or SerialExecutor(), progress=progress)
    summary, jobs = exp.finalize_data()
    if figures:
        draw_figures(jobs, executor)
    return CompareResult(exp.out, summary, ran, reused)


def prepare_compare(
    scenario: str | os.PathLike,
    *,
    out: str | os.PathLike,
    methods: str | Sequence[str],
    trials: int,
    seed: int | None = None,
    field: str | None = None,
    overrides: Sequence[str] = (),
    extra: dict | None = None,
) -> Experiment:
    """Resolve the scenario and open (create or check) the results folder; run nothing."""
    names = parse_methods(methods)
    trials = check_trials(trials)
    cfg, yaml_text = resolve_scenario(scenario, overrides=overrides, seed=seed, field=field)
    check_builds(cfg, names)
    exp = Experiment(
        out=Path(out),
        scenario=cfg.name,
        yaml_text=yaml_text,
        methods=names,
        field=cfg.run.field,
        trials=trials,
        seed=int(cfg.run.seed),
        extra=dict(extra or {}),
    )
    exp.open()
    return exp


def check_trials(trials: int) -> int:
    """``trials`` if it is an integer >= 1 (else ExperimentError naming ``--trials``)."""
    if isinstance(trials, bool) or not isinstance(trials, int | np.integer) or trials < 1:
        raise ExperimentError(f"--trials must be an integer >= 1, got {trials!r}")
    return int(trials)
