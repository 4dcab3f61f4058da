"""A finished allocation study: its cells, Goal checks and statements (:class:`AllocationStudy`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from dpafsa.experiments.reproduce.allocation.cells import (
    STUDY_METHODS,
    STUDY_METRICS,
    Cell,
    StudyScenario,
    sort_cells,
)
from dpafsa.experiments.reproduce.allocation.goal import (
    GoalCheck,
    claim_statements,
    compensation_statement,
    goal_checks,
)

__all__ = ["AllocationStudy", "study_from_cells"]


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
        """The Goal as stated: 0.5 m, 100 ms, no compensation."""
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
