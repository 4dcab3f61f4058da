"""``dpafsa reproduce --safety-study``: guaranteed separation (not in the paper).

The sweep preset of docs/safety.md ("Guaranteed separation: the safety filter") as a
reproduce section: the built-in scene ``safety-forest`` (a new random dense forest
per trial, the same forest for every method and filter setting of a trial) swept
over ``safety.filter`` = none, decentralized for the methods :data:`SAFETY_METHODS`,
K scenes (trials) per cell.  The sweep folder is ``safety/``; its trials go into the
same executor stream as the rest of reproduce.

Every statistic is computed here from the trial records (``trials/<method>/
trial-K.json``): collisions and d_min violations per scene, the D_Min distribution,
runs that never converge within t_end (deadlocks), T_Conv, the paired cost of
safety (T_Conv and F_RMSE filter on / off over the scenes where both converge) and
the fallbacks of the records' ``safety_filter`` block.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dpafsa.experiments.reproduce.formatting import fmt_num

SCENARIO = "safety-forest"
SAFETY_METHODS = ("dpaf-sa", "hungarian-dp", "static")
FILTER_KEY = "safety.filter"
#: Filter off first: the paired ratios are ``decentralized / none``.
FILTERS = ("none", "decentralized")
FILTER_ON = "decentralized"
FILTER_OFF = "none"
#: The study's full size: 1,000 random dense scenes per cell.
DEFAULT_SCENES = 1000


def check_safety_scenes(scenes) -> int:
    """``--safety-scenes``: an integer >= 1 (ValueError with one line otherwise)."""
    if isinstance(scenes, bool) or not isinstance(scenes, int) or scenes < 1:
        raise ValueError(f"--safety-scenes must be an integer >= 1, got {scenes!r}")
    return scenes


def prepare_safety_study(out: Path, *, scenes: int, seed: int, overrides: Sequence[str] = ()):
    """Open (create or check) the sweep folder ``out``; run nothing.

    ``overrides``: extra scenario overrides (reproduce's ``--quick`` shortens the
    flights this way).  Returns the :class:`dpafsa.experiments.sweep.SweepPlan`; its
    experiments go into the caller's executor stream, :func:`finish_safety_study`
    summarises them.
    """
    from dpafsa.experiments.sweep import prepare_sweep

    return prepare_sweep(
        SCENARIO,
        out=out,
        grid={FILTER_KEY: list(FILTERS)},
        methods=list(SAFETY_METHODS),
        trials=check_safety_scenes(scenes),
        seed=seed,
        overrides=list(overrides),
    )


@dataclass(frozen=True)
class Row:
    """One method x filter cell, from its trial records.

    ``d_min_m``: per-scene D_Min [m] (UAV pairs and obstacle surfaces; negative =
    penetration); ``t_conv_s``, ``f_rmse_m``: per scene, None where E(t) never
    reaches eps before t_end.  ``fallbacks``: summed over the scenes, None when the
    records have no ``safety_filter`` block (filter off).
    """

    method: str
    filter: str
    scenes: int
    collisions: int  # scenes with at least one collision sample
    violations: int  # scenes with at least one sample below d_min (UAV pair or obstacle)
    d_min_m: tuple[float, ...]
    t_conv_s: tuple[float | None, ...]
    f_rmse_m: tuple[float | None, ...]
    fallbacks: int | None
    modified: int | None  # vehicle-steps the filter changed, summed over the scenes
    d_min_threshold_m: float

    @property
    def not_converged(self) -> int:
        return sum(1 for x in self.t_conv_s if x is None)

    def d_min_quantiles(self) -> tuple[float, float, float]:
        """(min, 1st percentile, median) of D_Min [m] (numpy's linear percentile)."""
        a = np.asarray(self.d_min_m, dtype=float)
        return float(a.min()), float(np.percentile(a, 1)), float(np.median(a))

    def t_conv_median_s(self) -> float | None:
        a = [x for x in self.t_conv_s if x is not None]
        return float(np.median(a)) if a else None


def row_of(experiment, method: str, filter_name: str) -> Row:
    """The :class:`Row` of ``method`` in one finished sweep point (its trial files)."""
    coll = viol = 0
    d_min, t_conv, f_rmse = [], [], []
    fallbacks = modified = None
    threshold = None
    for rec in experiment.records(method):
        m = rec["metrics"]
        coll += int(m["collisions"] > 0)
        viol += int(m["d_min_violations_uav"] + m["d_min_violations_obs"] > 0)
        d_min.append(float(m["d_min_m"]))
        t_conv.append(m["t_conv_s"])
        f_rmse.append(m["f_rmse_m"])
        threshold = float(m["d_min_threshold_m"])
        block = rec.get("safety_filter") or {}
        if block:
            fallbacks = (fallbacks or 0) + int(block["fallbacks"])
            modified = (modified or 0) + int(block["modified"])
    return Row(
        method,
        filter_name,
        len(d_min),
        coll,
        viol,
        tuple(d_min),
        tuple(t_conv),
        tuple(f_rmse),
        fallbacks,
        modified,
        threshold if threshold is not None else float("nan"),
    )


@dataclass(frozen=True)
class PairedCost:
    """The cost of safety for one method: per-scene ratios filter on / off.

    Over the scenes where both runs converge (T_Conv and F_RMSE defined); ``n`` of them.
    """

    method: str
    n: int
    t_conv_median: float | None
    t_conv_mean: float | None
    f_rmse_median: float | None
    f_rmse_mean: float | None


def paired_cost(on: Row, off: Row) -> PairedCost:
    """Ratios ``on / off`` of T_Conv and F_RMSE, scene by scene (same forest, same seed)."""
    pairs = [
        (a, b, c, d)
        for a, b, c, d in zip(on.t_conv_s, off.t_conv_s, on.f_rmse_m, off.f_rmse_m, strict=True)
        if a is not None and b is not None and c is not None and d is not None and b > 0
    ]
    rt = [a / b for a, b, _, _ in pairs]
    rf = [c / d for _, _, c, d in pairs if d > 0]

    def med(x):
        return float(np.median(x)) if x else None

    def mean(x):
        return float(np.mean(x)) if x else None

    return PairedCost(on.method, len(pairs), med(rt), mean(rt), med(rf), mean(rf))


@dataclass
class SafetyStudy:
    """A finished study: rows per method x filter, paired costs, the goal, the figure."""

    out: Path
    scenes: int
    rows: list[Row]
    costs: list[PairedCost]
    figure: Path | None = None
    extra: dict = field(default_factory=dict)

    def row(self, method: str, filter_name: str) -> Row:
        return next(r for r in self.rows if r.method == method and r.filter == filter_name)

    @property
    def goal_met(self) -> bool:
        """0 collisions and 0 d_min violations with the filter, for every method."""
        on = [r for r in self.rows if r.filter == FILTER_ON]
        return bool(on) and all(r.collisions == 0 and r.violations == 0 for r in on)

    def to_dict(self) -> dict:
        """JSON-ready: the table's numbers per cell, the paired costs, the goal."""
        cells = []
        for r in self.rows:
            lo, p1, med = r.d_min_quantiles()
            cells.append(
                {
                    "method": r.method,
                    "filter": r.filter,
                    "scenes": r.scenes,
                    "scenes_with_collision": r.collisions,
                    "scenes_with_d_min_violation": r.violations,
                    "d_min_min_m": lo,
                    "d_min_p1_m": p1,
                    "d_min_median_m": med,
                    "not_converged": r.not_converged,
                    "t_conv_median_s": r.t_conv_median_s(),
                    "fallbacks": r.fallbacks,
                    "modified_vehicle_steps": r.modified,
                }
            )
        return {
            "scenario": SCENARIO,
            "methods": list(SAFETY_METHODS),
            "filters": list(FILTERS),
            "scenes": self.scenes,
            "cells": cells,
            "paired_on_off": [c.__dict__ for c in self.costs],
            "goal_met": self.goal_met,
        }


def finish_safety_study(
    plan, out: Path, *, figures: bool = True, point_figures: bool | None = None
) -> SafetyStudy:
    """Summarise the finished sweep (``sweep.csv``, point summaries), rows, costs, figure."""
    from dpafsa.experiments.sweep import finish_sweep

    if point_figures is None:
        point_figures = figures
    finish_sweep(plan, figures=point_figures)
    rows = []
    for e, point in zip(plan.experiments, plan.points, strict=True):
        for m in SAFETY_METHODS:
            rows.append(row_of(e, m, point[FILTER_KEY]))
    rows.sort(key=lambda r: (SAFETY_METHODS.index(r.method), FILTERS.index(r.filter)))
    costs = []
    study = SafetyStudy(out, int(plan.experiments[0].trials), rows, costs)
    for m in SAFETY_METHODS:
        costs.append(paired_cost(study.row(m, FILTER_ON), study.row(m, FILTER_OFF)))
    if figures:
        from dpafsa.viz.figures import plot_distributions

        study.figure = plot_distributions(
            {f"{r.method}\n{r.filter}": r.d_min_m for r in rows},
            out / "figures" / "d_min_distribution.png",
            ylabel="D_Min (m)",
            lines={"d_min": rows[0].d_min_threshold_m, "contact": 0.0},
            title=f"{SCENARIO}: D_Min per scene ({study.scenes} scenes per cell)",
        )
    return study


# ----------------------------------------------------------------------------- report
def _ratio(median: float | None, mean: float | None) -> str:
    if median is None:
        return "-"
    return f"{median:.3f} (mean {mean:.4f})"


def safety_table(study: SafetyStudy):
    """One row per method x filter."""
    from dpafsa.viz.report import Table

    cost = {c.method: c for c in study.costs}
    rows, classes = [], []
    for r in study.rows:
        lo, p1, med = r.d_min_quantiles()
        c = cost[r.method]
        on = r.filter == FILTER_ON
        rows.append(
            (
                r.method,
                r.filter,
                str(r.collisions),
                str(r.violations),
                f"{lo:.2f} / {p1:.2f} / {med:.2f}",
                str(r.not_converged),
                fmt_num(r.t_conv_median_s(), digits=1),
                _ratio(c.t_conv_median, c.t_conv_mean) + f" (n {c.n})" if on else "-",
                _ratio(c.f_rmse_median, c.f_rmse_mean) if on else "-",
                "-" if r.fallbacks is None else str(r.fallbacks),
            )
        )
        ok = r.collisions == 0 and r.violations == 0
        classes.append("ok" if ok else ("bad" if on else "warn"))
    return Table(
        title=f"{SCENARIO}: {study.scenes} scenes per method and filter",
        columns=(
            "method",
            "filter",
            "scenes with a collision",
            "scenes with a d_min violation",
            "D_Min min / 1st pct / median (m)",
            "not converged in t_end",
            "T_Conv median (s)",
            "T_Conv ratio on/off median",
            "F_RMSE ratio on/off median",
            "fallbacks",
        ),
        rows=tuple(rows),
        row_classes=tuple(classes),
        note="Counts are scenes (trials) with at least one sample of contact (collision) or "
        "below d_min (UAV pair or obstacle surface). Ratios: scene by scene, filter on / off "
        "(same forest and seed), over the n scenes where both runs converge. Fallbacks: "
        "vehicle-steps without a safe input (maximum braking), summed over the scenes; '-' "
        "with the filter off.",
    )


def goal_sentence(study: SafetyStudy) -> str:
    """The plain sentence whether the goal holds."""
    on = [r for r in study.rows if r.filter == FILTER_ON]
    few = f" (the full study has {DEFAULT_SCENES:,})" if study.scenes < DEFAULT_SCENES else ""
    if study.goal_met:
        return (
            f"**The goal holds**: with the filter, 0 collisions and 0 d_min violations in "
            f"{study.scenes} dense scenes{few} for every method ({', '.join(SAFETY_METHODS)})."
        )
    bad = "; ".join(
        f"{r.method} {r.collisions} scenes with a collision, {r.violations} with a d_min violation"
        for r in on
        if r.collisions or r.violations
    )
    return f"**The goal does not hold**: with the filter, {bad} (of {study.scenes} scenes{few})."


def safety_section(study: SafetyStudy, root: Path):
    """The report section "Guaranteed separation (not in the paper)"."""
    from dpafsa.viz.report import FigureGrid, FigureRef, Section

    off = [r for r in study.rows if r.filter == FILTER_OFF]
    paragraphs = [
        "Potential fields give no separation guarantee; the safety filter "
        "(`safety.filter: decentralized`, braking-distance control-barrier constraints after "
        "Eq. 8, docs/MODEL.md sec. 14) is meant to give it by construction. Scene: "
        f"`{SCENARIO}` (paper-obstacles' starts, gains and limits through a random dense "
        "forest of cylinders, spheres and boxes, a new forest per scene, the same for every "
        f"method and filter setting of a scene), {study.scenes} scenes x "
        f"{', '.join(SAFETY_METHODS)} x filter {' / '.join(FILTERS)}. Folder: "
        f"`{study.out.relative_to(root).as_posix()}/` (a sweep: sweep.csv; per filter a "
        "compare folder with the trial files).",
        goal_sentence(study),
        "Without the filter: "
        + "; ".join(f"{r.method} {r.collisions} / {r.violations}" for r in off)
        + " scenes with a collision / a d_min violation.",
        "Deadlocks are reported, not hidden: 'not converged in t_end' counts the runs whose "
        "E(t) never reaches eps before the end of the flight.",
    ]
    figures = ()
    if study.figure is not None:
        figures = (
            FigureGrid(
                columns=1,
                figures=(FigureRef(study.figure, "D_Min per scene, per method and filter"),),
            ),
        )
    return Section(
        title="Guaranteed separation (not in the paper)",
        anchor="safety",
        paragraphs=tuple(paragraphs),
        tables=(safety_table(study),),
        figures=figures,
    )
