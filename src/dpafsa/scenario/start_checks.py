"""Checks of the start positions: separation between starts and clearance to obstacles.

Used by :class:`dpafsa.scenario.schema.ScenarioConfig`'s validator and by the
per-trial start randomisation (:mod:`dpafsa.scenario.build`); each raises a
:class:`~dpafsa.scenario.errors.FieldError` naming the start and the bound.
"""

from __future__ import annotations

import numpy as np

from dpafsa.scenario.errors import FieldError

__all__ = ["check_obstacle_clearance", "check_start_positions", "close_pairs"]


def check_start_positions(
    cfg, p: np.ndarray, need_m: float, *, what: str = "safety.d_min_m"
) -> None:
    """Raise FieldError naming the first pair of starts closer than ``need_m``."""
    bad = close_pairs(p, need_m)
    if not bad.size:
        return
    i, j = (int(x) for x in bad[0])
    d = float(np.linalg.norm(p[i] - p[j]))
    if cfg.vehicles.initial_grid is not None:
        raise FieldError(
            "vehicles.initial_grid.spacing_m",
            f"starts {i} and {j} are {d:.3g} m apart; need >= {what} = {need_m}",
        )
    raise FieldError(
        f"vehicles.initial_positions_m[{i}]",
        f"is {d:.3g} m from [{j}]; need >= {what} = {need_m}",
    )


def close_pairs(p: np.ndarray, need_m: float) -> np.ndarray:
    """Pairs (K, 2), i < j, lexicographically sorted, with |p_i - p_j| < need_m."""
    if len(p) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    from scipy.spatial import cKDTree

    pairs = cKDTree(p).query_pairs(need_m, output_type="ndarray")
    if not len(pairs):
        return np.zeros((0, 2), dtype=np.int64)
    pairs = np.sort(pairs, axis=1)
    d = np.linalg.norm(p[pairs[:, 0]] - p[pairs[:, 1]], axis=1)
    pairs = pairs[d < need_m]
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


def check_obstacle_clearance(cfg, p: np.ndarray, obstacles) -> None:
    """Raise FieldError for the first start closer than d_min to (or inside) an obstacle."""
    d_min = cfg.safety.d_min_m
    dist = obstacles.distance(p)
    nearest = dist.min(axis=1)
    bad = np.flatnonzero(nearest < d_min)
    if not bad.size:
        return
    i = int(bad[0])
    col = int(np.argmin(dist[i]))
    obs = cfg.obstacles.column_path(col)
    where = (
        f"vehicles.initial_positions_m[{i}]"
        if cfg.vehicles.initial_grid is None
        else f"vehicles.initial_grid (start {i})"
    )
    if nearest[i] < 0:
        raise FieldError(where, f"is inside {obs}; need >= safety.d_min_m = {d_min} m clearance")
    raise FieldError(
        where, f"is {nearest[i]:.3g} m from {obs}; need >= safety.d_min_m = {d_min} m clearance"
    )
