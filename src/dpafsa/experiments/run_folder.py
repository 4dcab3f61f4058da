"""Run folders: scenario.yaml, metrics.json, trajectory.npz, figures/ — written atomically.

A folder is assembled under a hidden sibling name and renamed into place in
one step, so an interrupted run never leaves a folder that looks complete.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from dpafsa.types import Trajectory

RUN_SCHEMA = "dpafsa.run/1"


class RunFolderError(ValueError):
    """A run folder cannot be written or read (message is one line)."""


def save_trajectory(path: Path, traj: Trajectory) -> None:
    """Write ``trajectory.npz``: t, p, v, u, leader_p, leader_v, slot_of, slots, alive."""
    np.savez_compressed(
        path,
        t=traj.t,
        p=traj.p,
        v=traj.v,
        u=traj.u,
        leader_p=traj.leader_p,
        leader_v=traj.leader_v,
        slot_of=traj.slot_of,
        slots=traj.slots,
        alive=traj.alive,
    )


def load_trajectory(path: str | Path) -> Trajectory:
    """Read a ``trajectory.npz`` written by :func:`save_trajectory`."""
    with np.load(path) as z:
        return Trajectory(**{k: z[k] for k in Trajectory.__dataclass_fields__})


def json_default(o: Any):
    """JSON encoder hook for numpy scalars and arrays (anything else becomes str)."""
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def write_json(path: Path, data: dict, *, compact: bool = False) -> None:
    """Write JSON atomically (temp file + rename); indented, or on one line with ``compact``
    (5x faster to write: the C encoder; used for the many per-trial files)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    with os.fdopen(fd, "w") as fh:
        json.dump(data, fh, indent=None if compact else 2, default=json_default, allow_nan=False)
        fh.write("\n")
    os.chmod(tmp, 0o644)  # mkstemp creates 0600; results are meant to be shared
    os.replace(tmp, path)


def check_out_path(out: str | os.PathLike, *, option: str = "--out") -> Path:
    """Refuse an output path that cannot become a folder, before any work is done.

    ``out`` itself must be a folder or not exist, and the nearest existing
    ancestor must be a folder (a file there would make the final ``mkdir``
    fail after the whole run).

    Raises
    ------
    RunFolderError
        One line naming ``option`` and the offending path.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RunFolderError(f"{option}: {out} is a file, not a folder")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise RunFolderError(
                    f"{option}: cannot create {out}: {parent} is a file, not a folder"
                )
            break
    return out


def check_run_destination(out: str | os.PathLike, *, force: bool = False) -> Path:
    """Check that a run folder can be written at ``out``; return it as a Path.

    An existing dpafsa run folder (one with ``metrics.json``) may be replaced;
    any other existing folder only with ``force``.

    Raises
    ------
    RunFolderError
        One line, as for :func:`check_out_path`, or for a foreign folder.
    """
    out = check_out_path(out)
    if out.exists() and not force and not (out / "metrics.json").is_file():
        raise RunFolderError(
            f"--out: {out} exists and is not a dpafsa run folder; choose another or pass --force"
        )
    return out


def write_run_folder(
    out_dir: str | Path,
    *,
    scenario_yaml: str,
    trajectory: Trajectory | None,
    metrics: dict,
    extra: dict | None = None,
    obstacles=None,
    figures: bool = True,
    overwrite: bool = False,
    title: str = "",
    eps_m: float = 1.0,
    extra_files: dict[str, str | bytes | Path] | None = None,
) -> Path:
    """Assemble a run folder and move it into place atomically.

    Parameters
    ----------
    out_dir : destination; must not exist unless ``overwrite``.
    scenario_yaml : the fully resolved scenario (reproduces the run).
    trajectory : the recorded run, or None for a summary-only folder (no
        ``trajectory.npz``, no figures).
    metrics : JSON-ready dict written as ``metrics.json`` (with ``extra`` merged in).
    figures : also render PNGs into ``figures/`` (imports ``dpafsa.viz``).
    extra_files : more files for the folder, by name: text, bytes, or a
        ``Path`` to copy; written before the folder appears, like the rest.
    """
    out = check_out_path(out_dir)
    if out.exists() and not overwrite:
        raise RunFolderError(f"--out: {out} already exists; choose another folder or pass --force")
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        (stage / "scenario.yaml").write_text(scenario_yaml)
        if trajectory is not None:  # None: a summary-only folder
            save_trajectory(stage / "trajectory.npz", trajectory)
        if figures and trajectory is not None:
            from dpafsa.viz.figures import save_run_figures

            save_run_figures(
                trajectory, stage / "figures", obstacles=obstacles, title=title, eps_m=eps_m
            )
        for name, content in (extra_files or {}).items():
            target = stage / name
            if isinstance(content, Path):
                shutil.copyfile(content, target)
            elif isinstance(content, bytes):
                target.write_bytes(content)
            else:
                target.write_text(content)
        data = {"schema": RUN_SCHEMA, **(extra or {}), **metrics}
        write_json(stage / "metrics.json", data)
        if out.exists():
            trash = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
            os.replace(out, trash / "old")
            os.replace(stage, out)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.replace(stage, out)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return out
