"""The single runs of ``dpafsa reproduce`` (paper Fig. 6, Fig. 7): run, or reuse a folder."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dpafsa import __version__
from dpafsa.experiments.reproduce.formatting import fmt_num
from dpafsa.experiments.reproduce.plan import PAPER_NAMES, Log


@dataclass(frozen=True)
class SingleRunTask:
    """One single run (picklable): the resolved scenario text (method, seed set; trial null)."""

    scenario_yaml: str
    method: str


def run_single(task: SingleRunTask) -> dict:
    """Run one nominal (non-randomised) run; return its metrics, trajectory and obstacles."""
    from dpafsa.experiments.runner import run_config
    from dpafsa.scenario import validate_scenario
    from dpafsa.scenario.io import parse_yaml

    cfg = validate_scenario(
        parse_yaml(task.scenario_yaml, source="scenario.yaml"), source="scenario.yaml"
    )
    outcome = run_config(cfg)
    return {
        "metrics": outcome.metrics_document(),
        "trajectory": outcome.result.trajectory,
        "obstacles": outcome.problem.obstacles,
        "eps_m": outcome.problem.eps_m,
    }


@dataclass(frozen=True)
class SingleRun:
    """A finished single run as the report uses it."""

    scenario: str
    method: str
    folder: Path
    doc: dict
    trajectory: Any
    obstacles: Any
    eps_m: float
    reused: bool
    axis_settle_s: tuple[float | None, float | None] = (None, None)

    @property
    def metrics(self) -> dict:
        return self.doc["metrics"]


def axis_settle_times(traj: Any, eps_m: float) -> tuple[float | None, float | None]:
    """Per-axis settle times: from when on every UAV's |x| (|y|) slot error stays <= eps [s].

    The paper reads the convergence of Fig. 6b,c / 7b,c off the x and y error
    curves; this is our closest definition (max over UAVs, T_Settle rule).
    """
    from dpafsa.metrics import convergence_times, formation_error_vectors

    err = np.abs(formation_error_vectors(traj))
    t = np.asarray(traj.t, dtype=float)
    out = []
    for k in (0, 1):
        with np.errstate(invalid="ignore"):
            worst = np.nanmax(np.where(np.isnan(err[:, :, k]), -np.inf, err[:, :, k]), axis=1)
        worst = np.where(np.isfinite(worst), worst, np.nan)
        out.append(convergence_times(t, worst, eps_m=eps_m)[1])
    return out[0], out[1]


def resolved_scenario(name: str, method: str, seed: int, overrides: Sequence[str]):
    """The config and resolved YAML text of one single run (``trial`` cleared)."""
    from dpafsa.scenario import dump_scenario, load_scenario

    cfg = load_scenario(
        name,
        overrides=[*overrides, f"run.method={method}", f"run.seed={int(seed)}", "run.trial=null"],
    )
    return cfg, dump_scenario(cfg)


def code_fingerprint() -> dict[str, str]:
    """The Monte Carlo engine's fingerprint of the numerical code (reuse only on a match)."""
    from dpafsa.experiments.trials import code_fingerprint as fingerprint

    return fingerprint()


def reusable_run(folder: Path, yaml_text: str) -> dict | None:
    """The metrics document of ``folder`` if it can be reused for ``yaml_text``, else None.

    Reusable: same resolved scenario text, dpafsa version and code fingerprint, and its
    trajectory and figures are there.
    """
    try:
        if (folder / "scenario.yaml").read_text(encoding="utf-8") != yaml_text:
            return None
        doc = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if doc.get("version") != __version__ or not (folder / "trajectory.npz").is_file():
        return None
    if (doc.get("code") or {}).get("sha256") != code_fingerprint()["sha256"]:
        return None  # other numerical code or library versions: run again
    if not (folder / "figures" / "trajectories_3d.png").is_file():
        return None
    return doc


def run_singles(
    specs: Sequence[tuple[str, str]],
    *,
    out: Path,
    seed: int,
    overrides: dict[str, Sequence[str]],
    executor: Any,
    log: Log,
) -> dict[tuple[str, str], SingleRun]:
    """Run (or reuse) the single runs ``(scenario, method)`` into ``runs/<scenario>-<method>/``."""
    from dpafsa.experiments.run_folder import load_trajectory, write_run_folder
    from dpafsa.scenario import build_problem

    results: dict[tuple[str, str], SingleRun] = {}
    todo: list[tuple[tuple[str, str], SingleRunTask]] = []
    cfgs = {}
    for name, method in specs:
        cfg, text = resolved_scenario(name, method, seed, overrides.get(name, ()))
        cfgs[(name, method)] = (cfg, text)
        folder = out / "runs" / f"{name}-{method}"
        doc = reusable_run(folder, text)
        if doc is not None:
            problem = build_problem(cfg)
            traj = load_trajectory(folder / "trajectory.npz")
            results[(name, method)] = SingleRun(
                name,
                method,
                folder,
                doc,
                traj,
                problem.obstacles,
                problem.eps_m,
                True,
                axis_settle_times(traj, problem.eps_m),
            )
            log(f"reused {folder}")
        else:
            todo.append(((name, method), SingleRunTask(text, method)))
    for (name, method), res in executor.map_unordered(run_single, todo):
        cfg, text = cfgs[(name, method)]
        folder = out / "runs" / f"{name}-{method}"
        write_run_folder(
            folder,
            scenario_yaml=text,
            trajectory=res["trajectory"],
            metrics=res["metrics"],
            obstacles=res["obstacles"],
            extra={"code": code_fingerprint()},
            figures=True,
            overwrite=True,
            title=f"{name} - {PAPER_NAMES.get(method, method)}",
            eps_m=res["eps_m"],
        )
        m = res["metrics"]["metrics"]
        log(
            f"ran {name} / {method}: T_Conv {fmt_num(m.get('t_conv_s'), 's')}, "
            f"F_RMSE {fmt_num(m.get('f_rmse_m'), 'm')}, D_Min {fmt_num(m.get('d_min_m'), 'm')}, "
            f"{res['metrics']['timing']['wall_time_s']:.1f} s"
        )
        results[(name, method)] = SingleRun(
            name,
            method,
            folder,
            res["metrics"],
            res["trajectory"],
            res["obstacles"],
            res["eps_m"],
            False,
            axis_settle_times(res["trajectory"], res["eps_m"]),
        )
    return {k: results[k] for k in specs}
