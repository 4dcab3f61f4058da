"""The allocation study in the report: figures against noise, tables, the section."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from dpafsa.experiments.reproduce.allocation.cells import (
    COMPENSATED_FOLDER,
    STUDY_METHODS,
    STUDY_METRICS,
    condition_label,
)
from dpafsa.experiments.reproduce.allocation.goal import (
    GOAL_CONDITIONS,
    GOAL_SCENE,
    GOAL_SIGMA_M,
    GOAL_TRIALS,
    GoalCheck,
)
from dpafsa.experiments.reproduce.formatting import fmt_ci, fmt_num, fmt_p, fmt_pct

if TYPE_CHECKING:
    from dpafsa.experiments.reproduce.allocation.study import AllocationStudy


def plot_study(study: AllocationStudy) -> dict[str, Path]:
    """One figure per metric against noise: a panel per scene and latency condition (a row
    per scene), a line per method; ``figures/<metric>_vs_noise.png``."""
    from dpafsa.viz.figures import plot_metric_vs_noise

    fig_dir = study.out / "figures"
    out = {}
    for key, label in STUDY_METRICS.items():
        panels: dict = {}
        for c in study.cells:
            name = f"{c.scene}, latency {c.condition}"
            panel = panels.setdefault(name, {m: [] for m in STUDY_METHODS})
            for m in STUDY_METHODS:
                s = c.stats[m][key]
                panel[m].append((c.sigma_m, s["mean"], s["ci95_low"], s["ci95_high"]))
        out[key] = plot_metric_vs_noise(
            panels,
            fig_dir / f"{key}_vs_noise.png",
            ylabel=label,
            title=f"{label}: mean and 95 % CI over paired trials",
        )
    return out


# ----------------------------------------------------------------------------- report
def _cell_table(study: AllocationStudy, scene: str):
    from dpafsa.viz.report import Table

    rows = []
    for c in study.cells:
        if c.scene != scene:
            continue
        for m in STUDY_METHODS:
            cells = [c.condition, f"{c.sigma_m:g}", m]
            for key in STUDY_METRICS:
                s = c.stats[m][key]
                txt = fmt_num(s["mean"], digits=2)
                if s["ci95_low"] is not None:
                    txt += " " + fmt_ci(s["ci95_low"], s["ci95_high"], 2)
                if s["n"] < c.trials:
                    txt += f" (n {s['n']})"
                cells.append(txt)
            for key in ("f_rmse_m", "d_min_m", "switches"):
                p = c.paired.get(m, {}).get(key)
                cells.append(
                    "-"
                    if not p
                    else f"{fmt_pct(p.get('rel_diff_pct'))} (p {fmt_p(p.get('t_pvalue'))})"
                )
            rows.append(tuple(cells))
    trials = sorted({c.trials for c in study.cells if c.scene == scene})
    return Table(
        title=f"{scene} ({', '.join(map(str, trials))} paired trials per cell)",
        columns=(
            "latency",
            "sigma (m)",
            "method",
            *(f"{v} mean [95% CI]" for v in STUDY_METRICS.values()),
            "F_RMSE vs HD",
            "D_Min vs HD",
            "switches vs HD",
        ),
        rows=tuple(rows),
        note="Means over the trials where the metric is defined (n shown when fewer than "
        "all: T_Conv and F_RMSE are undefined in a trial whose E(t) never reaches eps); "
        "'vs HD': paired relative difference of the method against hungarian-dp over the "
        "trials where both are defined, with the paired t-test p.",
    )


def goal_table(goal: GoalCheck, *, what: str = "Goal"):
    """The Goal's items as a table (``what``: its title's first word)."""
    from dpafsa.viz.report import Table

    rows, classes = [], []
    for i in goal.items:
        rows.append(
            (
                STUDY_METRICS[i.metric],
                f"{i.op} {i.bound:g}",
                fmt_num(i.mean_new),
                fmt_num(i.mean_base),
                fmt_num(i.ratio),
                fmt_p(i.p_value),
                {True: "met", False: "not met", None: "undefined"}[i.met],
            )
        )
        classes.append({True: "ok", False: "bad"}.get(i.met, "warn"))
    return Table(
        title=f"{what}: consistent-dp vs hungarian-dp at sigma {goal.sigma_m:g} m, latency "
        f"{goal.condition}, {goal.trials} paired trials: " + ("MET" if goal.met else "NOT MET"),
        columns=(
            "metric",
            "bound (ratio)",
            "consistent-dp mean",
            "hungarian-dp mean",
            "ratio",
            "paired t p",
            "verdict",
        ),
        rows=tuple(rows),
        row_classes=tuple(classes),
        note="Ratio of the means (consistent-dp / hungarian-dp) over the paired trials where "
        "the metric is defined for both. Undefined: no such trial (e.g. none converged) or "
        "hungarian-dp's mean is 0. The Goal needs every "
        f"bound met with >= {GOAL_TRIALS} trials.",
    )


#: What each Goal check is in the report (key of GOAL_CONDITIONS -> (name in the
#: sentence, table title's start)).
_GOAL_NAMES = {
    "goal": ("Goal", "Goal (as stated: no compensation)"),
    "goal_compensated": (
        "Goal with latency compensation",
        "Goal's bounds with latency compensation (beyond the Goal)",
    ),
    "goal_latency_0": (
        "Goal's bounds without latency (context, not the Goal)",
        "Same bounds at 0 ms latency (context, not the Goal)",
    ),
}


def goal_sentence(goal: GoalCheck, what: str) -> str:
    """``**<what> at <condition>: met / not met**: every bound with its numbers.``"""
    verdict = {True: "met", False: "not met", None: "undefined"}
    items = []
    for i in goal.items:
        if i.ratio is not None:
            nums = f"{fmt_num(i.mean_new)} / {fmt_num(i.mean_base)} = {fmt_num(i.ratio)}"
        elif i.n_new == 0:
            nums = "undefined (no paired trial where both have it)"
        else:
            nums = f"{fmt_num(i.mean_new)} / {fmt_num(i.mean_base)} (ratio undefined)"
        items.append(
            f"{STUDY_METRICS[i.metric]} {nums}, bound {i.op} {i.bound:g}: {verdict[i.met]}"
            + (f" (paired t p {fmt_p(i.p_value)}, n {i.n_new})" if i.n_new else "")
        )
    short = "" if goal.trials >= GOAL_TRIALS else f", the Goal asks for {GOAL_TRIALS}"
    return (
        f"**{what} at {goal.sigma_m:g} m, {goal.condition}: "
        + ("met" if goal.met else "not met")
        + "** (consistent-dp / hungarian-dp, means over the paired trials; "
        + f"{goal.trials} trials{short}): "
        + "; ".join(items)
        + "."
    )


def allocation_section(study: AllocationStudy, root: Path):
    """The report section "Where allocation matters (not in the paper)"."""
    from dpafsa.viz.report import FigureGrid, FigureRef, Section

    sigmas = sorted({c.sigma_m for c in study.cells})
    conditions = list(dict.fromkeys(c.condition for c in study.cells))
    rel = study.out.relative_to(root).as_posix()
    paragraphs = [
        "The paper credits DPAF-SA's allocation layer with F_RMSE -46.1 % and D_Min +39.6 % "
        "against Hungarian-DP. With exact sensing every allocator flies the same paths, so "
        "here the controller sees noisy, delayed states (`sensing`): position noise sigma "
        f"{', '.join(f'{x:g}' for x in sigmas)} m x neighbour latency "
        f"{', '.join(conditions)}, methods "
        f"{', '.join(STUDY_METHODS)}, paired trials (trial k of every method and cell uses "
        "the same seed). Scenes: "
        + "; ".join(f"`{s.label}`: {s.note}" for s in study.scenes)
        + ". Every scene uses paper-obstacles-noisy's other sensing values (bias, velocity "
        f"noise, 30 Hz, 2 % loss). Folders: `{rel}/<scene>/`"
        + (
            f", the compensated cells `{rel}/{COMPENSATED_FOLDER}/<scene>/`"
            if any(c.compensation != "none" for c in study.cells)
            else ""
        )
        + " (sweep.csv; per cell a compare folder with trials, summary.json, paired.csv).",
        "Known: with neighbour latency L and received states used as they are "
        "(`sensing.neighbour_compensation: none`, the study's model and "
        "paper-obstacles-noisy's value) each link of the Eq. 9 chain lags |v_0| L and the "
        "chain adds the lags up (the vehicle d links down sits d |v_0| L behind its slot), "
        "so at 100 ms E(t) may never reach eps = 1 m: T_Conv and F_RMSE (computed from "
        "T_Conv on) are then undefined and shown as '-', not hidden or replaced. The option "
        "`sensing.neighbour_compensation: extrapolate` (docs/MODEL.md sec. 15) predicts "
        "every received state by its age at its received velocity and removes that lag: "
        "the cells '100 ms + extrapolate' are the 100 ms cells again with it (not at 0 ms, "
        "where it only acts on the 2 % lost packets).",
        "F_RMSE is the RMS slot error from T_Conv on (the paper's metrics, MODEL.md): where "
        "the methods reach eps at different times, their F_RMSE covers different parts of "
        "the flight. On gap-column, whose starts are the square's slots, T_Conv falls in the "
        "column phase for one method and after the re-formation for another, so there "
        "F_RMSE and T_Conv must be read together (a method that reaches eps earlier also "
        "counts the re-formation transient).",
        *study.statements,
    ]
    tables = []
    for key, (name, title) in _GOAL_NAMES.items():
        g = study.goals.get(key)
        if g is None:
            lat, comp = GOAL_CONDITIONS[key]
            paragraphs.append(
                f"**{name}**: not evaluated (the grid has no {GOAL_SCENE} "
                f"cell at {GOAL_SIGMA_M:g} m and {condition_label(lat, comp)})."
            )
            continue
        paragraphs.append(goal_sentence(g, name))
        tables.append(goal_table(g, what=title))
    tables += [_cell_table(study, s.label) for s in study.scenes]
    figures = ()
    if study.figures:
        figures = (
            FigureGrid(
                columns=1,
                figures=tuple(
                    FigureRef(
                        p,
                        f"{STUDY_METRICS[k]} against sensing noise, a panel per scene and "
                        "latency condition",
                    )
                    for k, p in study.figures.items()
                ),
            ),
        )
    return Section(
        title="Where allocation matters (not in the paper)",
        anchor="allocation",
        paragraphs=tuple(paragraphs),
        tables=tuple(tables),
        figures=figures,
    )
