"""The allocation study's plan and cells: scenes, grid, sweep folders, :class:`Cell`.

The grid is sensing noise sigma (``sensing.position_sigma_m``) x latency condition:
neighbour latency (``sensing.neighbour_latency_s``) without compensation, and every
non-zero latency again with ``sensing.neighbour_compensation = extrapolate``
(:data:`COMPENSATIONS`).  At latency 0 and no loss compensation changes nothing (the
received states have age 0; bit-identical runs, ``tests/test_sensing.py``).  With the
scenes' 2 % loss it acts only where a packet was lost (the state kept instead is older
and gets extrapolated), so every trial differs a little but the 0 ms cells are not run
again with it: our choice, to spend the trials on the condition the
compensation is for (docs/sensing.md, the allocation study, gives the measured size of the change).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

#: Methods in display order (static = the paper's SPA; consistent-dp = ours: switching cost).
STUDY_METHODS = ("static", "hungarian-dp", "dpaf-sa", "consistent-dp")
#: Order of the compare experiments: every method before hungarian-dp, so the paired
#: rows ``X - hungarian-dp`` exist and their relative difference is against Hungarian-DP.
_EXPERIMENT_ORDER = ("consistent-dp", "dpaf-sa", "static", "hungarian-dp")
BASELINE = "hungarian-dp"
SIGMA_KEY = "sensing.position_sigma_m"
LATENCY_KEY = "sensing.neighbour_latency_s"
COMPENSATION_KEY = "sensing.neighbour_compensation"
#: Latency compensation of the cells: ``none`` (received states used as they are) at every latency,
#: ``extrapolate`` (docs/MODEL.md sec. 15) only at the non-zero latencies.
COMPENSATIONS = ("none", "extrapolate")
#: Folder of the compensated sweeps, beside the scenes' own: ``<out>/extrapolate/<scene>/``.
COMPENSATED_FOLDER = "extrapolate"
#: The study's grid of noise x latency (values as YAML text, as for ``--grid``).
SIGMAS_M = ("0", "0.25", "0.5", "1", "2")
LATENCIES_S = ("0", "0.1")
#: ``reproduce --quick``: a 2 x 2 grid (checks the pipeline only).
QUICK_SIGMAS_M = ("0", "1")
STUDY_TRIALS = 30
#: Metrics of the study: summary key -> label.
STUDY_METRICS = {
    "switches": "switches",
    "f_rmse_m": "F_RMSE (m)",
    "d_min_m": "D_Min (m)",
    "t_conv_s": "T_Conv (s)",
}
#: not in the paper; our choice: 20 random cylinders (radius 2-6 m, z 0-80 m) in the
#: square the swarm crosses diagonally in 120 s, a new field per trial, instead of the
#: listed obstacles, because the study asks for random fields and 20 in 320 m x 320 m
#: puts about 7 in the swarm's ~85 m wide band (the study's first test used 20 forests)
RANDOM_FIELD_OVERRIDES = (
    "obstacles.spheres=[]",
    "obstacles.cylinders=[]",
    "obstacles.boxes=[]",
    "obstacles.random.count=20",
    "obstacles.random.region_min_m=[20, 20]",
    "obstacles.random.region_max_m=[340, 340]",
    "obstacles.random.radius_range_m=[2, 6]",
    "obstacles.random.z_range_m=[0, 80]",
    "obstacles.random.per_trial=true",
)


@dataclass(frozen=True)
class StudyScenario:
    """One scene of the study: a label (its folder), the scenario, base overrides, a note."""

    label: str
    scenario: str
    overrides: tuple[str, ...]
    note: str


def _noisy_sensing_override() -> str:
    """``sensing={...}``: paper-obstacles-noisy's whole sensing section, as one override."""
    from dpafsa.scenario import load_scenario

    cfg = load_scenario("paper-obstacles-noisy")
    return "sensing=" + json.dumps(cfg.sensing.model_dump(mode="json"), sort_keys=True)


def study_scenarios() -> tuple[StudyScenario, ...]:
    """The three scenes; every one is seen through paper-obstacles-noisy's sensing model
    (bias, velocity noise, 30 Hz, 2 % loss), the grid varying sigma and latency."""
    return (
        StudyScenario(
            "paper-obstacles-noisy",
            "paper-obstacles-noisy",
            (),
            "the paper's obstacle-rich run (our obstacle field) seen through a small "
            "multirotor's estimator and radio",
        ),
        StudyScenario(
            "random-fields",
            "paper-obstacles-noisy",
            RANDOM_FIELD_OVERRIDES,
            "paper-obstacles-noisy with its six obstacles replaced by 20 random cylinders "
            "(radius 2-6 m) in x, y 20..340 m, a new field in every trial (our choice)",
        ),
        StudyScenario(
            "gap-column",
            "gap-column",
            (_noisy_sensing_override(),),
            "square -> column at 10 s -> square at 72 s through a 16 m gap between two "
            "walls, with paper-obstacles-noisy's sensing section",
        ),
    )


def check_study_trials(trials: int | Mapping[str, int]) -> dict[str, int]:
    """Trials per scene label: one integer for all, or ``{label: K}`` for every label."""
    labels = [s.label for s in study_scenarios()]
    if isinstance(trials, Mapping):
        unknown = sorted(set(trials) - set(labels))
        if unknown or set(trials) != set(labels):
            raise ValueError(
                f"allocation trials: give every scene of {', '.join(labels)}, "
                f"got {', '.join(map(str, trials)) or 'none'}"
            )
        out = dict(trials)
    else:
        out = dict.fromkeys(labels, trials)
    for label, k in out.items():
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise ValueError(f"--allocation-trials must be an integer >= 1, got {k!r} ({label})")
    return out


def study_grids(
    sigmas: Sequence[str], latencies: Sequence[str], compensations: Sequence[str]
) -> list[tuple[str, dict[str, list[str]]]]:
    """``[(compensation, sweep grid)]``: one sweep per compensation of :data:`COMPENSATIONS`.

    ``none``: latency x sigma (the study's grid); ``extrapolate``: the non-zero latencies
    only, the compensation a grid key of its own (so the point folders and sweep.csv
    name it).  Values are YAML text, as for ``--grid``.
    """
    unknown = [c for c in compensations if c not in COMPENSATIONS]
    if unknown:
        raise ValueError(
            f"compensations: must be of {', '.join(COMPENSATIONS)}, got {', '.join(unknown)}"
        )
    out = []
    for comp in compensations:
        if comp == "none":
            out.append((comp, {LATENCY_KEY: list(latencies), SIGMA_KEY: list(sigmas)}))
            continue
        lats = [x for x in latencies if float(x) > 0]
        if lats:
            out.append(
                (comp, {LATENCY_KEY: lats, COMPENSATION_KEY: [comp], SIGMA_KEY: list(sigmas)})
            )
    return out


def prepare_allocation_study(
    out: Path,
    *,
    trials: int | Mapping[str, int],
    seed: int,
    overrides: Mapping[str, Sequence[str]] = {},  # noqa: B006 - read only
    sigmas: Sequence[str] = SIGMAS_M,
    latencies: Sequence[str] = LATENCIES_S,
    compensations: Sequence[str] = COMPENSATIONS,
) -> list[tuple[StudyScenario, object]]:
    """Open (create or check) the sweep folders of every scene under ``out``; run nothing.

    Per scene one sweep ``out/<label>/`` without compensation and one
    ``out/extrapolate/<label>/`` with it (its non-zero latencies; :func:`study_grids`).
    ``overrides``: extra overrides per scene label (reproduce's ``--quick`` shortens the
    flights this way).  Returns ``[(scene, SweepPlan)]``; the plans' experiments go
    into the caller's executor stream, :func:`finish_allocation_study` summarises them.
    Every sweep resumes on its own (:mod:`dpafsa.experiments.sweep`).
    """
    from dpafsa.experiments.sweep import prepare_sweep

    per = check_study_trials(trials)
    grids = study_grids(sigmas, latencies, compensations)
    plans = []
    for comp, grid in grids:
        base = out if comp == "none" else out / COMPENSATED_FOLDER
        for scene in study_scenarios():
            plan = prepare_sweep(
                scene.scenario,
                out=base / scene.label,
                grid=grid,
                methods=list(_EXPERIMENT_ORDER),
                trials=per[scene.label],
                seed=seed,
                overrides=[*scene.overrides, *overrides.get(scene.label, ())],
            )
            plans.append((scene, plan))
    return plans


def condition_label(latency_s: float, compensation: str) -> str:
    """``"0 ms"``, ``"100 ms"``, ``"100 ms + extrapolate"``: a latency condition's name."""
    text = f"{latency_s * 1000:g} ms"
    return text if compensation == "none" else f"{text} + {compensation}"


@dataclass(frozen=True)
class Cell:
    """One grid cell of one scene: per-method statistics and paired rows against Hungarian-DP.

    ``stats[method][metric]``: :func:`dpafsa.experiments.stats.describe`;
    ``paired[method][metric]``: :func:`dpafsa.experiments.stats.paired_comparison` of
    ``method - hungarian-dp`` (same trial seeds), for every method but hungarian-dp.
    ``compensation``: ``sensing.neighbour_compensation`` of the cell's runs.
    """

    scene: str
    latency_s: float
    sigma_m: float
    trials: int
    folder: Path
    stats: dict
    paired: dict
    status_counts: dict
    compensation: str = "none"

    @property
    def condition(self) -> str:
        """The latency condition (:func:`condition_label`)."""
        return condition_label(self.latency_s, self.compensation)

    @property
    def where(self) -> str:
        """``"paper-obstacles-noisy 100 ms + extrapolate 0.5 m"``: the cell in a sentence."""
        return f"{self.scene} {self.condition} {self.sigma_m:g} m"


def cells_of(scene: StudyScenario, plan, summaries: Sequence[dict]) -> list[Cell]:
    """The :class:`Cell` of every point of a finished sweep (compensation from its grid)."""
    out = []
    for e, point, summary in zip(plan.experiments, plan.points, summaries, strict=True):
        paired: dict = {}
        for p in summary["paired"]:
            if p["method_b"] == BASELINE and p["metric"] in STUDY_METRICS:
                paired.setdefault(p["method_a"], {})[p["metric"]] = p
        out.append(
            Cell(
                scene=scene.label,
                latency_s=float(point[LATENCY_KEY]),
                sigma_m=float(point[SIGMA_KEY]),
                trials=int(e.trials),
                folder=e.out,
                stats={m: summary["per_method"][m]["stats"] for m in STUDY_METHODS},
                paired=paired,
                status_counts={m: summary["per_method"][m]["status_counts"] for m in STUDY_METHODS},
                compensation=str(point.get(COMPENSATION_KEY, "none")),
            )
        )
    return out


def sort_cells(cells: Sequence[Cell], scenes: Sequence[str]) -> list[Cell]:
    """Scene (in ``scenes``' order), latency, compensation (none first), sigma."""
    return sorted(
        cells,
        key=lambda c: (
            scenes.index(c.scene),
            c.latency_s,
            COMPENSATIONS.index(c.compensation),
            c.sigma_m,
        ),
    )
