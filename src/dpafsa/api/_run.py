"""One scenario with one method: ``run`` -> ``RunResult``."""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dpafsa.api._scenario import ScenarioSource, load_scenario
from dpafsa.experiments.runner import RunOutcome, run_config
from dpafsa.metrics import Metrics, formation_error, formation_error_vectors
from dpafsa.scenario import ScenarioConfig
from dpafsa.sim import Problem, SimResult
from dpafsa.types import Status, Trajectory

#: Array names of a trajectory, in ``trajectory.npz`` order.
TRAJECTORY_ARRAYS = tuple(Trajectory.__dataclass_fields__)


@dataclass(frozen=True)
class RunTrajectory(Trajectory):
    """The recorded history of one run, with helpers.

    The same named arrays as [`Trajectory`][dpafsa.api.Trajectory] and a run
    folder's ``trajectory.npz``: ``t`` (T,) [s]; ``p``, ``v``, ``u`` (T, N, 3)
    positions [m], velocities [m/s] and applied inputs [m/s^2] in a local ENU
    frame; ``leader_p``, ``leader_v`` (T, 3) the virtual leader (or, with the
    scenario's ``metrics.reference: tracked``, the reference Eq. 8 tracked, which the
    metrics then measure against); ``slot_of`` (T, N) int64 slot of
    each vehicle (-1 once lost); ``slots`` (S, 3) slot offsets from the leader
    [m]; ``alive`` (T, N) bool. A ``RunTrajectory`` is a ``Trajectory``, so it
    goes wherever one does (metrics, figures).
    """

    @classmethod
    def of(cls, trajectory: Trajectory) -> RunTrajectory:
        """Wrap a plain [`Trajectory`][dpafsa.api.Trajectory] (the arrays are shared, not copied).

        Parameters
        ----------
        trajectory : Trajectory
            Any trajectory, e.g. ``SimResult.trajectory``.

        Returns
        -------
        RunTrajectory
            The same arrays with the helpers of this class.
        """
        if isinstance(trajectory, cls):
            return trajectory
        return cls(**{k: getattr(trajectory, k) for k in TRAJECTORY_ARRAYS})

    @classmethod
    def load(cls, path: str | os.PathLike) -> RunTrajectory:
        """Read ``trajectory.npz`` from a run folder (or the file itself).

        Parameters
        ----------
        path : str or os.PathLike
            A run folder written by ``dpafsa run`` or [`RunResult.save`][dpafsa.api.RunResult.save],
            or its ``trajectory.npz``.

        Returns
        -------
        RunTrajectory
            The arrays exactly as stored.
        """
        from dpafsa.experiments.run_folder import load_trajectory

        p = Path(path)
        return cls.of(load_trajectory(p / "trajectory.npz" if p.is_dir() else p))

    @property
    def n_samples(self) -> int:
        """T, the number of recorded samples."""
        return int(self.t.shape[0])

    @property
    def n_vehicles(self) -> int:
        """N, the number of vehicles."""
        return int(self.p.shape[1])

    def arrays(self) -> dict[str, np.ndarray]:
        """The named arrays, as in ``trajectory.npz``.

        Returns
        -------
        dict of str to numpy.ndarray
            ``t, p, v, u, leader_p, leader_v, slot_of, slots, alive``.
        """
        return {k: getattr(self, k) for k in TRAJECTORY_ARRAYS}

    def errors(self) -> tuple[np.ndarray, np.ndarray]:
        """Slot error of every vehicle and the swarm's RMS formation error.

        Returns
        -------
        e : numpy.ndarray
            (T, N) float64 distance of each vehicle to its leader-relative
            slot, ``|p_i - (leader_p + slots[slot_of_i])|`` [m]; NaN once lost.
        E : numpy.ndarray
            (T,) float64 root mean square of ``e`` over the vehicles alive at
            each sample [m] (the E(t) whose first crossing of eps is T_Conv).
        """
        return formation_error(self)

    def slot_errors(self) -> np.ndarray:
        """Slot error per axis (paper Fig. 6b,c show the x and y columns).

        Returns
        -------
        numpy.ndarray
            (T, N, 3) float64 ``p_i - (leader_p + slots[slot_of_i])`` [m];
            NaN rows for lost vehicles.
        """
        return formation_error_vectors(self)

    def to_dataframe(self) -> Any:
        """One row per sample and vehicle, as a pandas DataFrame (pandas is optional).

        Returns
        -------
        pandas.DataFrame
            Columns ``t_s, vehicle, alive, slot, x_m, y_m, z_m, vx_mps, vy_mps,
            vz_mps, ux_mps2, uy_mps2, uz_mps2, ex_m, ey_m, ez_m, e_m`` (the last
            four: slot error per axis and its norm), T * N rows, time-major.

        Raises
        ------
        ImportError
            If pandas is not installed.
        """
        try:
            import pandas as pd
        except ImportError:
            raise ImportError(
                "RunTrajectory.to_dataframe needs pandas (pip install pandas); "
                "the arrays themselves are in .arrays()"
            ) from None
        n_t, n = self.n_samples, self.n_vehicles
        err = self.slot_errors()
        cols: dict[str, np.ndarray] = {
            "t_s": np.repeat(self.t, n),
            "vehicle": np.tile(np.arange(n), n_t),
            "alive": self.alive.reshape(-1),
            "slot": self.slot_of.reshape(-1),
        }
        for name, arr, unit in (("", self.p, "m"), ("v", self.v, "mps"), ("u", self.u, "mps2")):
            for k, axis in enumerate("xyz"):
                cols[f"{name}{axis}_{unit}"] = arr[:, :, k].reshape(-1)
        for k, axis in enumerate("xyz"):
            cols[f"e{axis}_m"] = err[:, :, k].reshape(-1)
        cols["e_m"] = np.linalg.norm(err, axis=2).reshape(-1)
        return pd.DataFrame(cols)


@dataclass(frozen=True, eq=False)
class RunResult:
    """One finished run: the scenario it flew, its metrics and its trajectory.

    Attributes
    ----------
    scenario : ScenarioConfig
        The fully resolved scenario (``run.method``, ``run.seed``, ... filled
        in); [`save`][dpafsa.api.RunResult.save] writes it as ``scenario.yaml``,
        which reproduces the run.
    metrics : Metrics
        Every metric of the run (frozen dataclass; [`Metrics.to_dict`][dpafsa.api.Metrics.to_dict]).
    trajectory : RunTrajectory
        The recorded history.
    problem : Problem
        The built problem (obstacles, slots, gains, ...) the simulation ran.
    sim : SimResult
        The simulator's own result: status, allocation times, escape counts.
    """

    scenario: ScenarioConfig
    metrics: Metrics
    trajectory: RunTrajectory
    problem: Problem
    sim: SimResult

    @classmethod
    def _of(cls, outcome: RunOutcome) -> RunResult:
        return cls(
            scenario=outcome.config,
            metrics=outcome.metrics,
            trajectory=RunTrajectory.of(outcome.result.trajectory),
            problem=outcome.problem,
            sim=outcome.result,
        )

    @property
    def status(self) -> Status:
        """``ok``, ``not-converged`` or ``collision`` (the metrics' status)."""
        return self.metrics.status

    @property
    def title(self) -> str:
        """``"<scenario> - <method>"``, the title of the run's figures."""
        return f"{self.scenario.name} - {self.scenario.run.method}"

    def metrics_document(self) -> dict[str, Any]:
        """The content of the run folder's ``metrics.json`` (without its ``schema`` key).

        Returns
        -------
        dict
            ``scenario, method, field, allocation_centre, virtual_centre_weight,
            metrics_reference, seed, trial, version, status,
            sim_status, sim_message, metrics, allocator_status_counts, escape,
            timing``; JSON-ready. Deterministic for a seed except ``timing``
            and ``metrics.alloc_ms_median`` / ``alloc_ms_p99`` (wall clock).
        """
        return RunOutcome(self.scenario, self.problem, self.sim, self.metrics).metrics_document()

    def scenario_yaml(self) -> str:
        """The resolved scenario as YAML (``dpafsa run`` of this text reproduces the run)."""
        from dpafsa.experiments.runner import resolved_yaml

        return resolved_yaml(self.scenario)

    def save(
        self,
        out: str | os.PathLike,
        *,
        figures: bool = True,
        force: bool = False,
        trajectory: bool = True,
    ) -> Path:
        """Write the run folder ``dpafsa run --out`` writes (atomically).

        Parameters
        ----------
        out : str or os.PathLike
            The folder: ``scenario.yaml``, ``metrics.json``,
            ``trajectory.npz`` and ``figures/``. An existing run folder is
            replaced; any other existing path is refused unless ``force``.
        figures : bool
            Also render the PNG figures (imports matplotlib).
        force : bool
            Replace ``out`` even if it is not a dpafsa run folder.
        trajectory : bool
            Also write ``trajectory.npz``; False writes a summary-only folder
            (``scenario.yaml`` and ``metrics.json``, no figures), for large swarms.

        Returns
        -------
        pathlib.Path
            The folder written.

        Raises
        ------
        RunFolderError
            ``out`` cannot be written (its parent is a file, it is a foreign
            folder, ...), one line.
        """
        from dpafsa.experiments.run_folder import check_run_destination, write_run_folder

        dest = check_run_destination(out, force=force)
        return write_run_folder(
            dest,
            scenario_yaml=self.scenario_yaml(),
            trajectory=self.trajectory if trajectory else None,
            metrics=self.metrics_document(),
            obstacles=self.problem.obstacles,
            figures=figures and trajectory,
            overwrite=True,
            title=self.title,
            eps_m=self.problem.eps_m,
        )

    def plot(self, out_dir: str | os.PathLike) -> list[Path]:
        """Write the run folder's three figures into ``out_dir``.

        The same as [`plot_run(self, out_dir)`][dpafsa.api.plot_run].

        Parameters
        ----------
        out_dir : str or os.PathLike
            Folder for the PNG files (created if missing).

        Returns
        -------
        list of pathlib.Path
            ``trajectories_3d.png``, ``formation_error.png``, ``axis_errors.png``.
        """
        from dpafsa.viz.figures import save_run_figures

        return save_run_figures(
            self.trajectory,
            out_dir,
            obstacles=self.problem.obstacles,
            title=self.title,
            eps_m=self.problem.eps_m,
        )


def run(
    scenario: ScenarioSource,
    *overrides: str | Mapping[str, Any],
    method: str | None = None,
    field: str | None = None,
    seed: int | None = None,
    trial: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    **values: Any,
) -> RunResult:
    """Fly one scenario with one method; return its metrics and trajectory.

    This is ``dpafsa run`` without the files: the same scenario resolution,
    seeds and simulation, so the same arguments give bit-identical arrays and
    metrics (``RunResult.save`` then writes the same run folder).

    Parameters
    ----------
    scenario : str, os.PathLike, Mapping or ScenarioConfig
        What [`load_scenario`][dpafsa.api.load_scenario] accepts.
    *overrides : str or Mapping
        ``"key=value"`` strings or mappings of dotted keys, as for
        [`load_scenario`][dpafsa.api.load_scenario].
    method, field, seed, trial : optional
        Shortcuts for ``run.method``, ``run.field``, ``run.seed``,
        ``run.trial`` (``trial=k`` reruns Monte Carlo trial k of
        [`compare`][dpafsa.api.compare] alone).
    progress : callable, optional
        ``progress(step, n_steps)`` after every simulation step.
    **values
        Section overrides, as for [`load_scenario`][dpafsa.api.load_scenario].

    Returns
    -------
    RunResult
        The resolved scenario, metrics, trajectory, problem and simulator result.

    Raises
    ------
    ScenarioError
        A bad override or scenario value (with the field path in ``err.path``).

    Examples
    --------
    >>> import dpafsa
    >>> res = dpafsa.run("paper-open", method="hungarian-dp", sim={"t_end_s": 10})
    >>> res.metrics.to_dict()["d_min_m"] > 0
    True
    """
    cfg = load_scenario(
        scenario, *overrides, method=method, field=field, seed=seed, trial=trial, **values
    )
    return RunResult._of(run_config(cfg, progress=progress))
