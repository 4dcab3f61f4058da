"""What the report sections of ``dpafsa reproduce`` read: the run's results in one object."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dpafsa.experiments.reproduce.claims import ClaimResult
from dpafsa.experiments.reproduce.plan import (
    REPLAY_FRAMES,
)
from dpafsa.experiments.reproduce.runs import SingleRun


@dataclass
class ReportContext:
    """What the report sections read: the finished runs, claims, timings and study sections."""

    out: Path
    paper: dict
    trials: int
    seed: int
    quick: bool
    singles: dict[tuple[str, str], SingleRun]
    mc_summary: dict
    mc_folder: Path
    claims: list[ClaimResult]
    overrides: dict[str, Sequence[str]]
    timings: dict[str, float]
    executor_desc: str
    extra_figures: dict[str, Path] = field(default_factory=dict)
    #: the studies' report sections (:mod:`.studies`), after the obstacle-rich one
    study_sections: tuple[Any, ...] = ()
    #: the studies' options on the report's command line, e.g. " --allocation-study"
    study_options: str = ""

    @property
    def replay_frames(self) -> int:
        return REPLAY_FRAMES[1] if self.quick else REPLAY_FRAMES[0]
