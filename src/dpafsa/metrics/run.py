"""All metrics of one run: :class:`Metrics` and :func:`compute_metrics`.

See the package docstring (:mod:`dpafsa.metrics`) for the definitions and the
dictionary key names.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dpafsa.metrics import _kernels
from dpafsa.metrics.consistency import CHATTER_WINDOW_S, consistency_metrics
from dpafsa.metrics.formation import check_trajectory, checked_formation_error, convergence_indices
from dpafsa.metrics.safety import count_obstacles, obstacle_separation, uav_separation
from dpafsa.types import Status, Trajectory

#: Keys of :meth:`Metrics.summary_row`, in table order.
SUMMARY_KEYS = (
    "f_rmse_m",
    "d_min_m",
    "d_min_uav_m",
    "d_min_obs_m",
    "t_conv_s",
    "t_settle_s",
    "collisions",
    "switches",
    "switch_rate_per_uav_min",
    "chatter",
    "time_reassigned_s",
    "alloc_regret_mean_m",
    "effort_m2ps3",
    "path_length_mean_m",
    "alloc_ms_median",
    "alloc_ms_p99",
)


@dataclass(frozen=True, eq=False)
class Metrics:
    """Metrics of one trajectory (Sec. 4.1 of the paper plus diagnostics).

    Undefined values are ``None`` (never NaN or inf). Per-UAV fields are
    read-only (N,) arrays. Field names equal the keys of :meth:`to_dict`.
    """

    status: Status
    eps_m: float
    r_o_m: float
    d_min_threshold_m: float
    n_samples: int
    n_uav: int
    t_conv_s: float | None
    t_settle_s: float | None
    f_rmse_m: float | None
    final_error_m: float | None
    d_min_m: float | None
    d_min_uav_m: float | None
    d_min_obs_m: float | None
    collided: bool
    collisions: int
    collisions_uav: int
    collisions_obs: int
    d_min_violations_uav: int
    d_min_violations_obs: int
    switches: int
    switches_per_uav: np.ndarray
    switch_rate_per_uav_min: float | None
    chatter: int
    time_reassigned_s: float
    alloc_regret_mean_m: float | None
    alloc_regret_max_m: float | None
    path_length_per_uav_m: np.ndarray
    path_length_mean_m: float
    path_length_total_m: float
    effort_per_uav_m2ps3: np.ndarray
    effort_m2ps3: float
    n_alloc_calls: int
    alloc_ms_median: float | None
    alloc_ms_p99: float | None

    def to_dict(self) -> dict[str, Any]:
        """Every field as plain JSON-serialisable Python (str, int, float, bool, None, list)."""
        return {name: _plain(getattr(self, name)) for name in self.__dataclass_fields__}

    def summary_row(self) -> dict[str, float | int | None]:
        """Flat scalar metrics for tables and Monte Carlo statistics (keys: ``SUMMARY_KEYS``).

        Numbers or None only; the status is :attr:`status` (or ``to_dict()["status"]``).
        """
        return {key: _plain(getattr(self, key)) for key in SUMMARY_KEYS}


def _plain(value: Any) -> Any:
    if isinstance(value, Status):
        return value.value
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value)
    return value


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def _check_nonneg(name: str, x: float) -> float:
    try:
        x = float(x)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a real number, got {type(x).__name__}") from None
    if not (np.isfinite(x) and x >= 0):
        raise ValueError(f"{name} must be finite and >= 0, got {x}")
    return x


def compute_metrics(traj: Trajectory, **options: Any) -> Metrics:
    """Every metric of one run: :func:`compute_metrics_with_error` (its keyword options,
    documented there) without the E(t) curve."""
    return compute_metrics_with_error(traj, **options)[0]


def compute_metrics_with_error(
    traj: Trajectory,
    *,
    obstacles: Any = None,
    r_o_m: float,
    d_min_m: float,
    eps_m: float = 1.0,
    alloc_times_s: np.ndarray | None = None,
    centre: str = "centroid",
    planar_centre: bool = False,
    chatter_window_s: float = CHATTER_WINDOW_S,
    slot_sets: Sequence[tuple[float, int, int]] | None = None,
) -> tuple[Metrics, np.ndarray]:
    """Compute every metric of one run, and the formation error E(t) they were taken from.

    Parameters
    ----------
    traj : the recorded run; only alive vehicles count anywhere.
    obstacles : object with ``distance(p (K,3)) -> (K, M)`` signed surface
        distance [m] and ``len()`` (:class:`dpafsa.fields.ObstacleSet`), or None.
    r_o_m : UAV radius r_o [m] (Eq. 7); UAV contact below ``2 r_o`` centre
        distance, obstacle contact below ``r_o`` surface distance.
    d_min_m : required safety distance d_min [m] (Sec. 2).
    eps_m : convergence threshold on E(t) [m], > 0.
    alloc_times_s : (K,) wall-clock time of each allocation call [s] (NaN: not timed, an
        allocation run inside the compiled loop), or None.
    centre, planar_centre : the run's allocation reference (``Problem.centre``,
        ``Problem.planar_centre``), for the allocation regret
        (:mod:`dpafsa.metrics.consistency`).
    chatter_window_s : a switch undone within this time is chatter [s] (default 2).
    slot_sets : ``(t_s, first, count)`` of each slot set of a scheduled run
        (:func:`dpafsa.metrics.consistency.slot_sets_of` of ``Problem.epochs``), or None.

    Returns
    -------
    Metrics with ``status`` COLLISION if any contact happened, else
    NOT_CONVERGED if E(t) never reached ``eps_m``, else OK; and E(t), (T,) [m]
    (:func:`~dpafsa.metrics.formation_error`'s second array, computed once here).
    """
    n_t, n = check_trajectory(traj)
    r_o_m = _check_nonneg("r_o_m", r_o_m)
    d_min_m = _check_nonneg("d_min_m", d_min_m)
    eps_m = float(eps_m)
    if not (np.isfinite(eps_m) and eps_m > 0):
        raise ValueError(f"eps_m must be finite and > 0, got {eps_m}")

    t = np.asarray(traj.t, dtype=float)
    p = np.asarray(traj.p, dtype=float)
    alive = np.asarray(traj.alive)

    e, big_e = checked_formation_error(traj, n_t, n)
    k_conv, k_settle = convergence_indices(big_e, eps_m=eps_m)
    t_conv = None if k_conv is None else float(t[k_conv])
    t_settle = None if k_settle is None else float(t[k_settle])
    f_rmse = None
    if k_conv is not None:
        window = e[k_conv:]
        f_rmse = float(np.sqrt(np.nanmean(window * window)))

    uav = uav_separation(p, alive, contact_m=2.0 * r_o_m)
    d_min_uav = _finite_or_none(uav.min_m.min())
    d_min_obs = None
    collisions_obs = violations_obs = 0
    if count_obstacles(obstacles) > 0:
        obs = obstacle_separation(p, alive, obstacles, contact_m=r_o_m)
        d_min_obs = _finite_or_none(obs.min_m.min())
        collisions_obs = int(obs.contacts.sum())
        violations_obs = int(np.count_nonzero(obs.min_m < d_min_m))
    defined = [d for d in (d_min_uav, d_min_obs) if d is not None]
    collisions_uav = int(uav.contacts.sum())
    collisions = collisions_uav + collisions_obs

    # Switches, path lengths (alive at both ends of a step) and efforts in one compiled
    # pass.  Zero-order hold: u at sample k acts for dt_k = t_{k+1} - t_k; the last
    # sample reuses the last step, so a uniform grid gives sum_k |u_k|^2 dt.
    switches_per_uav = np.empty(n, dtype=np.int64)
    path_per_uav = np.empty(n)
    effort_per_uav = np.empty(n)
    _kernels.per_uav_sums(
        np.ascontiguousarray(t, dtype=np.float64),
        np.ascontiguousarray(p, dtype=np.float64),
        np.ascontiguousarray(traj.u, dtype=np.float64),
        np.ascontiguousarray(alive, dtype=np.bool_),
        np.ascontiguousarray(traj.slot_of, dtype=np.int64),
        switches_per_uav,
        path_per_uav,
        effort_per_uav,
    )

    n_calls, alloc_median, alloc_p99 = _alloc_stats(alloc_times_s)
    cons = consistency_metrics(
        traj,
        centre=centre,
        planar=planar_centre,
        chatter_window_s=chatter_window_s,
        slot_sets=slot_sets,
    )

    if collisions > 0:
        status = Status.COLLISION
    elif t_conv is None:
        status = Status.NOT_CONVERGED
    else:
        status = Status.OK
    metrics = Metrics(
        status=status,
        eps_m=eps_m,
        r_o_m=r_o_m,
        d_min_threshold_m=d_min_m,
        n_samples=n_t,
        n_uav=n,
        t_conv_s=t_conv,
        t_settle_s=t_settle,
        f_rmse_m=f_rmse,
        final_error_m=_finite_or_none(big_e[-1]),
        d_min_m=min(defined) if defined else None,
        d_min_uav_m=d_min_uav,
        d_min_obs_m=d_min_obs,
        collided=collisions > 0,
        collisions=collisions,
        collisions_uav=collisions_uav,
        collisions_obs=collisions_obs,
        d_min_violations_uav=int(np.count_nonzero(uav.min_m < d_min_m)),
        d_min_violations_obs=violations_obs,
        switches=int(switches_per_uav.sum()),
        switches_per_uav=_readonly(switches_per_uav.astype(np.int64)),
        switch_rate_per_uav_min=cons.switch_rate_per_uav_min,
        chatter=cons.chatter,
        time_reassigned_s=cons.time_reassigned_s,
        alloc_regret_mean_m=cons.alloc_regret_mean_m,
        alloc_regret_max_m=cons.alloc_regret_max_m,
        path_length_per_uav_m=_readonly(path_per_uav),
        path_length_mean_m=float(path_per_uav.mean()),
        path_length_total_m=float(path_per_uav.sum()),
        effort_per_uav_m2ps3=_readonly(effort_per_uav),
        effort_m2ps3=float(effort_per_uav.sum()),
        n_alloc_calls=n_calls,
        alloc_ms_median=alloc_median,
        alloc_ms_p99=alloc_p99,
    )
    return metrics, big_e


def _alloc_stats(alloc_times_s: np.ndarray | None) -> tuple[int, float | None, float | None]:
    if alloc_times_s is None:
        return 0, None, None
    a = np.asarray(alloc_times_s, dtype=float)
    if a.ndim != 1:
        raise ValueError(f"alloc_times_s must have shape (K,), got {a.shape}")
    timed = a[~np.isnan(a)]  # NaN: a call that was not timed (allocation in the kernel)
    if not np.all(np.isfinite(timed)) or np.any(timed < 0):
        raise ValueError("alloc_times_s must be finite and >= 0 (or NaN: not timed)")
    if timed.size == 0:
        return int(a.size), None, None
    ms = 1e3 * timed
    return int(a.size), float(np.median(ms)), float(np.percentile(ms, 99))
