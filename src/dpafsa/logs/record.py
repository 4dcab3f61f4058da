"""``run.mcap``: a recorded run as an MCAP file with Foxglove schemas.

:func:`write_run_mcap` writes a trajectory (every recorded sample) on the
channels of :class:`~dpafsa.logs.channels.SwarmChannels`;
:func:`export_run_folder` does it for a run folder written by ``dpafsa run``
(``dpafsa export RUN_DIR --mcap``), rebuilding the obstacles from its
``scenario.yaml`` exactly as the run built them (same seed and trial).

The file is written under a hidden temporary name in the destination folder
and renamed into place when complete, so an interrupted export never leaves a
``run.mcap`` that looks whole.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import foxglove
import numpy as np

from dpafsa.logs.channels import SwarmChannels, series_columns
from dpafsa.types import Trajectory

__all__ = ["MCAP_NAME", "McapFile", "RunLogError", "export_run_folder", "write_run_mcap"]

MCAP_NAME = "run.mcap"
#: MCAP header profile (free text in the spec; Foxglove shows it).
PROFILE = "dpafsa"


class RunLogError(ValueError):
    """A log cannot be written or its run folder read (message is one line)."""


class McapFile:
    """An MCAP writer on a ``foxglove.Context`` that appears at ``path`` only when complete.

    Messages go to a hidden ``.<name>.*.partial`` file in the same folder;
    :meth:`commit` closes it and renames it to ``path`` (replacing a previous
    file). :meth:`abort` closes it and deletes it, or with ``keep=True``
    renames it ``<stem>.partial.mcap`` (a readable file whose name says it is
    not a whole run, e.g. a flight log cut short).
    """

    def __init__(self, path: str | os.PathLike, context) -> None:
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise RunLogError(f"--mcap: folder {self.path.parent} does not exist")
        fd, tmp = tempfile.mkstemp(
            prefix=f".{self.path.name}.", suffix=".partial", dir=self.path.parent
        )
        os.close(fd)
        self.tmp = Path(tmp)
        try:
            self.writer = foxglove.open_mcap(
                tmp,
                allow_overwrite=True,
                context=context,
                writer_options=foxglove.mcap.MCAPWriteOptions(profile=PROFILE),
            )
        except BaseException:
            self.tmp.unlink(missing_ok=True)
            raise

    def write_metadata(self, metadata: dict) -> None:
        """``name -> dict`` as MCAP metadata records (non-string values as JSON)."""
        for name, record in metadata.items():
            self.writer.write_metadata(
                name,
                {
                    str(key): val if isinstance(val, str) else json.dumps(val, default=str)
                    for key, val in record.items()
                },
            )

    def commit(self) -> Path:
        """Finish the file and move it to ``path``."""
        self.writer.close()
        os.chmod(self.tmp, 0o644)  # mkstemp creates 0600; results are meant to be shared
        os.replace(self.tmp, self.path)
        return self.path

    def abort(self, *, keep: bool = False) -> Path | None:
        """Finish the file and delete it (or keep it as ``<stem>.partial.mcap``)."""
        self.writer.close()
        if not keep:
            self.tmp.unlink(missing_ok=True)
            return None
        kept = self.path.with_name(f"{self.path.stem}.partial{self.path.suffix}")
        os.chmod(self.tmp, 0o644)
        os.replace(self.tmp, kept)
        return kept


def write_run_mcap(
    path: str | os.PathLike,
    trajectory: Trajectory,
    *,
    obstacles=None,
    a_max_mps2: float | None = None,
    metadata: dict | None = None,
    escape_active: np.ndarray | None = None,
    safety_modified: np.ndarray | None = None,
) -> Path:
    """Write one run as MCAP, atomically (:class:`McapFile`: temp file + rename).

    Every recorded sample k gives one ``/tf`` and one ``/swarm/series``
    message at log time ``round(t[k] * 1e9)`` ns (simulation time); the scene,
    allocation and activity topics are logged at the first sample and at each
    change (see :mod:`dpafsa.logs.channels`).

    Parameters
    ----------
    path : destination file (its folder must exist); replaced if present.
    trajectory : the recorded run (``trajectory.npz`` arrays).
    obstacles : ObstacleSet or None, drawn on ``/scene/obstacles``.
    a_max_mps2 : the vehicles' input bound, for the ``saturated`` flags.
    metadata : ``name -> dict`` written as MCAP metadata records; values are
        stored as strings (non-strings as JSON).
    escape_active, safety_modified : (T, N) bool or None
        Per-sample escape / safety-filter activity, for ``/control/activity``
        (the simulation does not record them yet: None writes nulls).

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    traj = trajectory
    n_t, n = traj.p.shape[:2]
    for name, arr in (("escape_active", escape_active), ("safety_modified", safety_modified)):
        if arr is not None and np.shape(arr) != (n_t, n):
            raise ValueError(f"{name}: expected shape ({n_t}, {n}), got {np.shape(arr)}")
    ctx = foxglove.Context()
    channels = SwarmChannels(
        ctx, n_vehicles=n, slots=traj.slots, obstacles=obstacles,
        a_max_mps2=a_max_mps2,
    )  # fmt: skip
    cols = series_columns(traj)
    sat = channels.saturated(traj.u)
    t_list, p_list = traj.t.tolist(), traj.p.tolist()
    out = McapFile(path, ctx)
    try:
        for k in range(len(t_list)):
            channels.log_sample(
                t_list[k],
                traj.p[k],
                traj.leader_p[k],
                traj.slot_of[k],
                traj.alive[k],
                {name: col[k] for name, col in cols.items()},
                p_list=p_list[k],
                saturated=None if sat is None else sat[k],
                escape_active=None if escape_active is None else escape_active[k],
                safety_modified=None if safety_modified is None else safety_modified[k],
            )
        out.write_metadata(metadata or {})
    except BaseException:
        out.abort()
        raise
    channels.close()
    return out.commit()


def run_metadata(doc: dict) -> dict:
    """MCAP metadata records from a ``metrics.json`` document.

    ``dpafsa.run``: scenario, method, seed, trial, status, version and the
    channel conventions; ``dpafsa.summary``: the per-run counts that have no
    per-step record (escape accepted/rejected, the safety filter's statistics,
    allocator status counts, the headline metrics).
    """
    keys = ("scenario", "method", "field", "seed", "trial", "status", "version")
    run = {k: doc.get(k) for k in keys}
    run["time"] = "log time = simulation time, round(t_s * 1e9) ns from t = 0"
    run["frames"] = "world = local ENU [m]; leader, uav<i> translated from world"
    m = doc.get("metrics", {})
    summary = {
        "escape": doc.get("escape", {}),
        "safety_filter": doc.get("safety_filter", {}),
        "allocator_status_counts": doc.get("allocator_status_counts", {}),
        "metrics": {
            k: m.get(k) for k in ("f_rmse_m", "d_min_m", "t_conv_s", "switches", "collisions")
        },
    }
    return {"dpafsa.run": run, "dpafsa.summary": summary}


def write_result_mcap(result, folder: str | os.PathLike) -> Path:
    """``folder/run.mcap`` from an in-memory ``api.RunResult`` (``dpafsa run --mcap``)."""
    problem = result.problem
    return write_run_mcap(
        Path(folder) / MCAP_NAME,
        result.trajectory,
        obstacles=problem.obstacles,
        a_max_mps2=float(problem.dynamics.a_max_mps2),
        metadata=run_metadata(result.metrics_document()),
    )


def export_run_folder(run_dir: str | os.PathLike) -> Path:
    """Write ``RUN_DIR/run.mcap`` from a run folder's files.

    Reads ``trajectory.npz``, ``metrics.json`` and ``scenario.yaml``; the
    obstacles are rebuilt from the scenario with the run's seed and trial
    (:func:`dpafsa.experiments.runner.run_problem`), so a Monte Carlo trial's
    randomised obstacle field is the one that was flown.

    Raises
    ------
    RunLogError
        One line: the folder is not a run folder, has no trajectory
        (``--summary-only``), or its files cannot be read.
    """
    from dpafsa import api
    from dpafsa.experiments.run_folder import load_trajectory
    from dpafsa.experiments.runner import run_problem

    folder = Path(run_dir)
    if not folder.is_dir():
        raise RunLogError(f"RUN_DIR: {folder} is not a folder")
    for name in ("metrics.json", "scenario.yaml"):
        if not (folder / name).is_file():
            raise RunLogError(f"RUN_DIR: {folder} has no {name}; not a dpafsa run folder")
    if not (folder / "trajectory.npz").is_file():
        raise RunLogError(
            f"RUN_DIR: {folder} has no trajectory.npz (a --summary-only run); rerun without it"
        )
    try:
        doc = json.loads((folder / "metrics.json").read_text())
        traj = load_trajectory(folder / "trajectory.npz")
    except (OSError, ValueError, KeyError) as exc:
        raise RunLogError(f"RUN_DIR: cannot read {folder}: {exc}") from None
    try:
        cfg = api.load_scenario(folder / "scenario.yaml")
        problem, _ = run_problem(cfg)
    except api.ScenarioError as exc:
        raise RunLogError(f"RUN_DIR: {folder / 'scenario.yaml'}: {exc}") from None
    if problem.n_vehicles != traj.p.shape[1]:
        raise RunLogError(
            f"RUN_DIR: scenario.yaml has {problem.n_vehicles} vehicles, "
            f"trajectory.npz {traj.p.shape[1]}; the folder was edited"
        )
    return write_run_mcap(
        folder / MCAP_NAME,
        traj,
        obstacles=problem.obstacles,
        a_max_mps2=float(problem.dynamics.a_max_mps2),
        metadata=run_metadata(doc),
    )
