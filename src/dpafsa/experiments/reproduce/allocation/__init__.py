"""``dpafsa reproduce --allocation-study``: where allocation matters (issue 7, not in the paper).

Paired Monte Carlo trials per cell of the grid sensing noise sigma
(``sensing.position_sigma_m``) x latency condition (``sensing.neighbour_latency_s`` 0 and
100 ms, and 100 ms again with ``sensing.neighbour_compensation = extrapolate``) for the
methods :data:`STUDY_METHODS`, on three scenes (:func:`study_scenarios`):
paper-obstacles-noisy, random cylinder fields (a new field per trial) and gap-column
(square -> column -> square).  Each scene is a sweep folder
(:mod:`dpafsa.experiments.sweep`) under ``allocation/<label>/``, its compensated cells a
second one under ``allocation/extrapolate/<label>/``; their trials go into the same
executor stream as the rest of reproduce.

Modules: :mod:`.cells` (scenes, grid, sweep folders, :class:`Cell`), :mod:`.goal` (the
issue's Goal, :func:`goal_check`, and :func:`claim_statements` of which paper claims hold
where), :mod:`.report` (figures against noise, tables, :func:`allocation_section`); here
:func:`finish_allocation_study`, which makes an :class:`AllocationStudy` of them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from dpafsa.experiments.reproduce.allocation.cells import (
    BASELINE,
    COMPENSATED_FOLDER,
    COMPENSATION_KEY,
    COMPENSATIONS,
    LATENCIES_S,
    LATENCY_KEY,
    QUICK_SIGMAS_M,
    RANDOM_FIELD_OVERRIDES,
    SIGMA_KEY,
    SIGMAS_M,
    STUDY_METHODS,
    STUDY_METRICS,
    STUDY_TRIALS,
    Cell,
    StudyScenario,
    cells_of,
    check_study_trials,
    condition_label,
    prepare_allocation_study,
    sort_cells,
    study_grids,
    study_scenarios,
)
from dpafsa.experiments.reproduce.allocation.goal import (
    GOAL_BOUNDS,
    GOAL_CONDITIONS,
    GOAL_SCENE,
    GOAL_SIGMA_M,
    GOAL_TRIALS,
    PAPER_CLAIMS_PCT,
    GoalCheck,
    GoalItem,
    cell_verdict,
    claim_statements,
    compensation_statement,
    goal_check,
    goal_checks,
)
from dpafsa.experiments.reproduce.allocation.report import (
    allocation_section,
    goal_table,
    plot_study,
)

__all__ = [
    "BASELINE",
    "COMPENSATED_FOLDER",
    "COMPENSATIONS",
    "COMPENSATION_KEY",
    "GOAL_BOUNDS",
    "GOAL_CONDITIONS",
    "GOAL_SCENE",
    "GOAL_SIGMA_M",
    "GOAL_TRIALS",
    "LATENCIES_S",
    "LATENCY_KEY",
    "PAPER_CLAIMS_PCT",
    "QUICK_SIGMAS_M",
    "RANDOM_FIELD_OVERRIDES",
    "SIGMAS_M",
    "SIGMA_KEY",
    "STUDY_METHODS",
    "STUDY_METRICS",
    "STUDY_TRIALS",
    "AllocationStudy",
    "Cell",
    "GoalCheck",
    "GoalItem",
    "StudyScenario",
    "allocation_section",
    "cell_verdict",
    "cells_of",
    "check_study_trials",
    "claim_statements",
    "compensation_statement",
    "condition_label",
    "finish_allocation_study",
    "goal_check",
    "goal_checks",
    "goal_table",
    "plot_study",
    "prepare_allocation_study",
    "sort_cells",
    "study_from_cells",
    "study_grids",
    "study_scenarios",
]


@dataclass
class AllocationStudy:
    """A finished study: cells of every scene, the Goal checks, statements, figures, folder.

    ``goals``: :func:`goal_checks` (key of :data:`GOAL_CONDITIONS` -> check, None where
    the grid has no such cell).
    """

    out: Path
    scenes: tuple[StudyScenario, ...]
    cells: list[Cell]
    goals: dict[str, GoalCheck | None]
    statements: list[str]
    figures: dict[str, Path] = field(default_factory=dict)

    @property
    def goal(self) -> GoalCheck | None:
        """The issue's Goal as stated: 0.5 m, 100 ms, no compensation."""
        return self.goals.get("goal")

    @property
    def goal_compensated(self) -> GoalCheck | None:
        """The Goal's bounds at 0.5 m, 100 ms + extrapolate."""
        return self.goals.get("goal_compensated")

    @property
    def goal_context(self) -> GoalCheck | None:
        """The Goal's bounds at 0.5 m, 0 ms (context, not the Goal)."""
        return self.goals.get("goal_latency_0")

    def to_dict(self) -> dict:
        """JSON-ready: per cell the means, CIs, n and paired rows of every metric; the Goals."""
        return {
            "methods": list(STUDY_METHODS),
            "cells": [
                {
                    "scene": c.scene,
                    "latency_s": c.latency_s,
                    "compensation": c.compensation,
                    "condition": c.condition,
                    "sigma_m": c.sigma_m,
                    "trials": c.trials,
                    "folder": str(c.folder.relative_to(self.out.parent)),
                    "stats": {m: {k: c.stats[m][k] for k in STUDY_METRICS} for m in STUDY_METHODS},
                    "paired_vs_hungarian_dp": c.paired,
                    "status_counts": c.status_counts,
                }
                for c in self.cells
            ],
            **{k: None if g is None else g.to_dict() for k, g in self.goals.items()},
            "statements": self.statements,
        }


def study_from_cells(
    out: Path, scenes: Sequence[StudyScenario], cells: Sequence[Cell]
) -> AllocationStudy:
    """The study of finished cells (sorted by :func:`sort_cells`): Goals and statements."""
    scenes = tuple(dict.fromkeys(scenes))
    cells = sort_cells(cells, [s.label for s in scenes])
    statements = claim_statements(cells)
    comp = compensation_statement(cells)
    if comp is not None:
        statements.append(comp)
    return AllocationStudy(out, scenes, cells, goal_checks(cells), statements)


def finish_allocation_study(
    plans: Sequence[tuple[StudyScenario, object]],
    out: Path,
    *,
    figures: bool = True,
    point_figures: bool | None = None,
) -> AllocationStudy:
    """Summarise the finished sweeps (their files), the Goals, the statements and the figures.

    ``figures``: the study's plots against noise; ``point_figures`` (default: as
    ``figures``): every cell's box plots and E(t) overlay in its compare folder.
    """
    from dpafsa.experiments.sweep import finish_sweep

    if point_figures is None:
        point_figures = figures
    cells: list[Cell] = []
    for scene, plan in plans:
        cells += cells_of(scene, plan, finish_sweep(plan, figures=point_figures))
    study = study_from_cells(out, [s for s, _ in plans], cells)
    if figures:
        study.figures = plot_study(study)
    return study
