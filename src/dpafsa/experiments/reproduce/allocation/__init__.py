"""``dpafsa reproduce --allocation-study``: where allocation matters (not in the paper).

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
study's Goal, :func:`goal_check`, and :func:`claim_statements` of which paper claims hold
where), :mod:`.report` (figures against noise, tables, :func:`allocation_section`); here
:func:`finish_allocation_study`, which makes an :class:`AllocationStudy` (:mod:`.study`) of them.
"""

from __future__ import annotations

from collections.abc import Sequence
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
from dpafsa.experiments.reproduce.allocation.study import AllocationStudy, study_from_cells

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
