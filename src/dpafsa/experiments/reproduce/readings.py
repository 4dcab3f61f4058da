"""``--readings-study``: the report section "Which reading reproduces the paper".

Runs :func:`dpafsa.experiments.readings.run_reading` for every asked reading into
``readings/<name>/`` (resumable: each fit is a ``dpafsa calibrate`` folder) and
writes one table (reading x fit distance, DPAF-SA and Hungarian-DP at the fit,
switches per run, the claims' verdicts), the reverse fit, the fitted parameters,
a figure of the fit landscape and a plain sentence per reading.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from dpafsa.experiments.readings import (
    MILP_TRIALS,
    OPEN,
    READINGS,
    SPACE,
    TOLERANCE,
    ReadingOutcome,
    run_reading,
    size_reproduces,
)
from dpafsa.experiments.reproduce.formatting import fmt_num
from dpafsa.experiments.reproduce.plan import Log

FOLDER = "readings"
#: The goal's budget per reading (the issue: >= 500 configurations of >= 30 paired trials).
DEFAULT_EVALS = 500
DEFAULT_TRIALS = 30
QUICK_EVALS = 2
_CLAIM_SHORT = {"f_rmse": "F_RMSE", "d_min": "D_Min", "convergence": "conv."}
_VERDICT_SHORT = {"reproduces": "yes", "does not reproduce": "no", "inconclusive": "?"}


def check_evals(n: int) -> int:
    """``--readings-evals``: an integer >= 2 (TPE needs finished evaluations to model)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 2:
        raise ValueError(f"--readings-evals must be an integer >= 2, got {n!r}")
    return n


def check_trials(n: int) -> int:
    """``--readings-trials``: an integer >= 2 (a paired test needs two trials)."""
    if isinstance(n, bool) or not isinstance(n, int) or n < 2:
        raise ValueError(f"--readings-trials must be an integer >= 2, got {n!r}")
    return n


def _reading_task(payload: tuple) -> float:
    """Run one reading in this (worker) process with a serial executor; its wall time [s]."""
    name, folder, evals, trials, seed, quick = payload
    t0 = time.perf_counter()
    _run_one(name, Path(folder), evals=evals, trials=trials, seed=seed, quick=quick,
             executor=None, log=None)  # fmt: skip
    return time.perf_counter() - t0


def _run_one(name, folder, *, evals, trials, seed, quick, executor, log) -> ReadingOutcome:
    return run_reading(
        READINGS[name], folder, evals=evals, trials=trials, seed=seed,
        startup=1 if quick else 10, milp_trials=1 if quick else MILP_TRIALS,
        executor=executor, overrides=("sim.t_end_s=4",) if quick else (), log=log,
    )  # fmt: skip


def run_readings(
    out: Path,
    names: tuple[str, ...],
    *,
    evals: int,
    trials: int,
    seed: int,
    quick: bool,
    executor: Any,
    log: Log,
) -> tuple[list[ReadingOutcome], dict[str, float], float]:
    """Every reading in ``names`` (resumed where done): outcomes, each reading's wall time
    [s] (in its worker when run side by side) and the elapsed time of the whole [s].

    With local worker processes the readings run side by side, one per worker, each
    in-process (a calibration is a sequence of evaluations; one reading per worker keeps
    every core busy without shipping each trial); otherwise (one process, a Dask cluster)
    one after another, with their trials spread over the executor.  Either way each
    reading's results depend only on its seed (its calibration is sequential and every
    trial is deterministic), and the outcomes are then read back from the folders.
    """
    from dpafsa.experiments.executors import ProcessExecutor

    wall: dict[str, float] = {}
    start = time.perf_counter()
    folder = out / FOLDER
    log(f"readings study: {', '.join(names)}; {evals} evaluations x {trials} paired trials, "
        f"both ways, on {executor.description}")  # fmt: skip
    if isinstance(executor, ProcessExecutor) and executor.workers > 1 and len(names) > 1:
        tasks = [(n, (n, str(folder / n), evals, trials, seed, quick)) for n in names]
        for name, took in executor.map_unordered(_reading_task, tasks):
            wall[name] = took
            log(f"readings study: {name} done in {took / 60.0:.1f} min")
        ex = None
    else:
        ex = executor
    outcomes = []
    for name in names:
        t0 = time.perf_counter()
        outcomes.append(_run_one(name, folder / name, evals=evals, trials=trials, seed=seed,
                                 quick=quick, executor=ex, log=log))  # fmt: skip
        wall.setdefault(name, time.perf_counter() - t0)
    return outcomes, {n: wall[n] for n in names}, time.perf_counter() - start


def _stat(summary: dict, method: str, metric: str) -> float | None:
    st = summary.get("per_method", {}).get(method)
    if st is None:
        return None
    return st["stats"].get(metric, {}).get("mean")


def _four(o: ReadingOutcome, at: dict[str, dict], method: str) -> str:
    """open T_Conv / F_RMSE / D_Min / T_Conv of ``method`` at a fitted configuration."""
    obst = at[o.reading.obstacles]
    tm = o.reading.time_metric
    vals = (
        _stat(at[OPEN], method, tm),
        _stat(obst, method, "f_rmse_m"),
        _stat(obst, method, "d_min_m"),
        _stat(obst, method, tm),
    )
    return " / ".join(fmt_num(v, digits=d) for v, d in zip(vals, (1, 2, 2, 1), strict=True))


def _claims(claims) -> str:
    return ", ".join(
        f"{_CLAIM_SHORT.get(c.id, c.id)} {_VERDICT_SHORT.get(c.verdict, c.verdict)}"
        + (" (in size)" if size_reproduces(c) else "")
        for c in claims
    )


def _n_all(o: ReadingOutcome) -> tuple[int, int]:
    """Evaluations where all claims reproduce (sign and test), and also in size."""
    sign = sum(1 for v in o.eval_claims.values() if v and all(x == "reproduces" for x in v))
    size = sum(1 for v in o.eval_sizes.values() if v and all(v))
    return sign, size


def _sentence(o: ReadingOutcome) -> str:
    fit = o.fit.best
    obst = o.at_fit[o.reading.obstacles]
    within = o.fit.status == "within_tolerance"
    n_all, n_size = _n_all(o)
    ok = [c for c in o.claims if c.verdict == "reproduces"]
    sw = _stat(obst, "dpaf-sa", "switches"), _stat(obst, "hungarian-dp", "switches")
    text = (
        f"**{o.reading.name}** ({o.reading.title}): the closest of {len(o.fit.evaluations)} "
        f"configurations is {fit.distance:.2f} tolerances from DPAF-SA's published numbers ("
        + ("every target within 10 %" if within else "not every target within 10 %")
        + f"); there {len(ok)} of {len(o.claims)} headline claims reproduce"
        + (
            f" ({', '.join(c.id + (' in size' if size_reproduces(c) else '') for c in ok)})"
            if ok
            else ""
        )
        + f", with {fmt_num(sw[0], digits=2)} switches per DPAF-SA run and "
        f"{fmt_num(sw[1], digits=2)} per Hungarian-DP run on the Monte Carlo course. "
    )
    if n_all:
        b = o.best_all_reproduce
        text += (
            f"All three claims reproduce at {n_all} of the evaluated configurations; the "
            f"closest of those is {b.distance:.2f} tolerances from the paper's numbers"
            + (
                f"; in size (the paper's percentages inside our 95 % intervals) at {n_size}."
                if n_size
                else "; in size (the paper's percentages inside our 95 % intervals) at none."
            )
        )
    else:
        text += "At no evaluated configuration do all three claims reproduce together."
    return text


def readings_section(outcomes: list[ReadingOutcome], wall: dict[str, float], elapsed_s: float,
                     out: Path, *, evals: int, trials: int, paper: dict):  # fmt: skip
    """The report section "Which reading reproduces the paper"."""
    from dpafsa.viz.calibration import plot_readings_landscape
    from dpafsa.viz.report import FigureGrid, FigureRef, Section, Table

    table5 = paper["monte_carlo"]["table5"]
    open_t = paper["obstacle_free"]["t_conv_s"]

    def paper_four(m: str) -> str:
        return " / ".join(
            (
                f"{open_t[m]:g}",
                f"{table5[m]['f_rmse_m']['mean']:g}",
                f"{table5[m]['d_min_m']['mean']:g}",
                f"{table5[m]['t_conv_s']['mean']:g}",
            )
        )

    rows, classes = [], []
    for o in outcomes:
        obst = o.at_fit[o.reading.obstacles]
        n_all, n_size = _n_all(o)
        rows.append(
            (
                o.reading.name,
                f"{o.fit.best.distance:.2f}",
                _four(o, o.at_fit, "dpaf-sa"),
                _four(o, o.at_fit, "hungarian-dp"),
                fmt_num(_stat(o.at_fit[OPEN], "static", o.reading.time_metric), digits=1),
                fmt_num(_stat(o.at_fit[OPEN], "milp", o.reading.time_metric), digits=1),
                f"{fmt_num(_stat(obst, 'dpaf-sa', 'switches'), digits=2)} / "
                f"{fmt_num(_stat(obst, 'hungarian-dp', 'switches'), digits=2)}",
                _claims(o.claims),
                f"{n_all} / {n_size} of {len(o.eval_claims)}",
            )
        )
        classes.append(
            "ok" if all(c.verdict == "reproduces" for c in o.claims) and o.fit.status
            == "within_tolerance" else "bad"
        )  # fmt: skip
    main = Table(
        title="Fitted to DPAF-SA's published numbers: each reading at its best configuration",
        columns=(
            "reading",
            "fit distance",
            "DPAF-SA at fit",
            "Hungarian-DP at fit",
            "static T_Conv open",
            "MILP T_Conv open",
            "switches/run DPAF-SA / HD",
            "claims at fit",
            "configs with all claims",
        ),  # fmt: skip
        rows=tuple(rows),
        row_classes=tuple(classes),
        note="Four numbers: obstacle-free T_Conv (s, mean over the paper-open trials) / "
        "Table 5 F_RMSE (m) / D_Min (m) / T_Conv (s) on the reading's Monte Carlo course. "
        f"Paper: DPAF-SA {paper_four('dpaf-sa')}, Hungarian-DP {paper_four('hungarian-dp')}; "
        f"MILP not converged by 35 s. Fit distance: weighted RMS of (ours - paper) / "
        f"({TOLERANCE:.0%} of the paper's value) over DPAF-SA's four numbers (<= 1: all "
        "within 10 %, see docs/calibrate.md). Claims: F_RMSE -46.1 %, D_Min +39.6 %, "
        "convergence +24.5 %; yes = same sign and paired t-test p < 0.05 (the rule of the "
        "Claims section); in size: also the paper's percentage inside our 95 % interval of the "
        "relative difference. MILP: few trials (a run takes 10-40 s). '-': undefined (never "
        "converged). For `settling-time` the two T_Conv numbers are settling times (T_Settle).",
    )
    rev_rows = []
    for o in outcomes:
        rev_rows.append(
            (
                o.reading.name,
                f"{o.reverse.best.distance:.2f}",
                _four(o, o.at_reverse, "hungarian-dp"),
                _four(o, o.at_reverse, "dpaf-sa"),
                _claims(o.claims_reverse),
            )
        )
    reverse = Table(
        title="The other way round: fitted to Hungarian-DP's published numbers",
        columns=(
            "reading",
            "fit distance",
            "Hungarian-DP at fit",
            "DPAF-SA at fit",
            "claims at fit",
        ),  # fmt: skip
        rows=tuple(rev_rows),
        note="Same four numbers and rule, from the same evaluations as the DPAF-SA fit (one "
        "search with both distances as objectives): the configuration closest to "
        "Hungarian-DP's published numbers.",
    )
    names = [p.path for p in SPACE]
    extra = sorted({e[0] for o in outcomes for e in o.reading.extra})
    params = Table(
        title="The fitted configurations (DPAF-SA fit)",
        columns=("reading", *(n.split(".")[-1] for n in names + extra)),
        rows=tuple(
            (
                o.reading.name,
                *(
                    f"{o.fit.best.params[n]:.3g}" if n in o.fit.best.params else "-"
                    for n in names + extra
                ),
            )
            for o in outcomes
        ),
        note="Searched: " + ", ".join(
            f"`{p.path}` {p.low:g}..{p.high:g} ({p.scale})" for p in SPACE
        ) + "; a reading's own values beside them (docs/MODEL.md sec. 18). "
        "These are fits to the paper's numbers, not defaults: the scenario files are unchanged.",
    )  # fmt: skip
    fig_path = out / FOLDER / "landscape.png"
    plot_readings_landscape(
        [
            (
                o.reading.name,
                [e.distance for e in o.fit.evaluations],
                [
                    bool(v) and all(x == "reproduces" for x in v)
                    for v in (o.eval_claims.get(e.number, []) for e in o.fit.evaluations)
                ],
            )
            for o in outcomes
        ],
        fig_path,
        title="Fit to DPAF-SA's published numbers, per reading",
    )
    goal_met = evals >= DEFAULT_EVALS and trials >= DEFAULT_TRIALS

    def took(s: float) -> str:
        return f"{s / 60.0:.0f} min" if s >= 120 else f"{s:.0f} s"

    return Section(
        title="Which reading reproduces the paper",
        anchor="readings",
        paragraphs=(
            "**These configurations were fitted to the paper's numbers.** For each reading "
            "of the paper's open choices (docs/MODEL.md sec. 18), `dpafsa calibrate` searched "
            "the continuous values the paper does not give (table of fitted configurations) "
            "so that DPAF-SA's means come as close as possible to its published ones: the "
            "obstacle-free T_Conv of 17 s (Fig. 6 text) and Table 5's F_RMSE 0.812 m, "
            "D_Min 3.139 m and T_Conv 39.785 s, each with a tolerance of 10 %, and, the other "
            "way round, Hungarian-DP's to its own (22.5 s; 1.492 m, 2.268 m, 37.75 s). One "
            "search per reading serves both fits: Optuna's multi-objective TPE with the two "
            "distances as objectives, both methods flying every configuration on the same "
            "trials, so the claims were checked at every configuration.",
            f"Budget: {evals} configurations x {trials} paired trials per method and "
            f"scenario, per reading (both fits from one search); this invocation took "
            f"{took(elapsed_s)} "
            "(fits finished by an earlier invocation are read back, not re-run; per reading: "
            + ", ".join(f"{k} {took(v)}" for k, v in wall.items())
            + "; with local workers the readings run side by side). "
            + (
                "This is the goal's budget (>= 500 x >= 30)."
                if goal_met
                else f"**Below the goal's budget** of {DEFAULT_EVALS} x {DEFAULT_TRIALS}: "
                "the verdicts below are a first look, not the full search."
            ),
            *(_sentence(o) for o in outcomes),
            "The scenario files' defaults are not fitted and are not changed by this study.",
        ),
        tables=(main, reverse, params),
        figures=(
            FigureGrid(
                figures=(FigureRef(fig_path, "distance of every evaluation, per reading"),),
                columns=1,
            ),
        ),
    )
