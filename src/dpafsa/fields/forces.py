"""Repulsive forces on a swarm: UAV pairs (KD-tree) plus obstacles (dense).

The force on UAV i is ``F_i = -grad_i U_i`` with (MODEL.md sec. 7)

.. math::

    U_i = \\sum_{j \\ne i} U_{uav}(|p_i - p_j|) + \\sum_m U_{obs}(d_m(p_i)),

where ``d_m`` is the signed distance to obstacle m.  For a UAV pair the
gradient is ``dU/drho * (p_i - p_j)/|p_i - p_j|``; for an obstacle it is
``dU/drho * grad d_m``.  This ``F_i`` is the term ``U_APe_i`` that Eq. 8 of
the paper scales by ``k_u3``.

For :class:`ClassicField` and :class:`CotangentField` the sums run in compiled
kernels (:mod:`dpafsa.fields.kernels`); swarms of up to ``DENSE_FORCE_LIMIT``
alive vehicles test all pairs there instead of building a KD-tree.  Other
:class:`RepulsiveField` implementations use the NumPy path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from dpafsa.fields import kernels
from dpafsa.fields.obstacles import ObstacleSet, _as_points
from dpafsa.fields.potentials import RepulsiveField
from dpafsa.numerics.geometry import NO_GEOMETRY

DENSE_PAIR_LIMIT = 1 << 16
""":func:`point_potential` evaluates K x M UAV distances densely up to this many, else KD-trees."""

DENSE_FORCE_LIMIT = 64
""":func:`repulsive_force` tests all UAV pairs up to this many alive vehicles, else a KD-tree."""


@dataclass(frozen=True)
class ForceResult:
    """Repulsive forces on every vehicle.

    force : (N, 3) float64
        ``F_i = -grad U_i`` [potential units / m]; zero rows for dead vehicles.
    potential : (N,) float64
        Summed repulsive potential ``U_i`` of each vehicle (a UAV pair's
        potential is counted for both members); 0 for dead vehicles.
    n_pairs : int
        UAV-UAV pairs (both alive) within ``field.cutoff("uav")``.
    n_obstacle_pairs : int
        (UAV, obstacle) pairs closer than ``field.cutoff("obstacle")``.
    obstacle_force : (N, 3) float64 or None
        The obstacles' share of ``force`` (used by the local-minimum escape).
    """

    force: np.ndarray
    potential: np.ndarray
    n_pairs: int
    n_obstacle_pairs: int = 0
    obstacle_force: np.ndarray | None = None


def _alive_mask(alive: np.ndarray | None, n: int) -> np.ndarray:
    if alive is None:
        return np.ones(n, dtype=bool)
    a = np.asarray(alive)
    if a.shape != (n,) or a.dtype != np.bool_:
        raise ValueError(f"alive: expected a ({n},) bool array, got {a.dtype} {a.shape}")
    return a


def _check_obstacles(obstacles: ObstacleSet | None) -> ObstacleSet | None:
    if obstacles is not None and not isinstance(obstacles, ObstacleSet):
        raise TypeError(f"obstacles: expected ObstacleSet or None, got {type(obstacles).__name__}")
    return obstacles if obstacles is not None and len(obstacles) else None


def _pair_vectors(diff: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances and unit vectors of (K, 3) differences; coincident pairs get +x."""
    dist = np.sqrt(np.einsum("kj,kj->k", diff, diff))
    unit = np.zeros_like(diff)
    nz = dist > 0.0
    unit[nz] = diff[nz] / dist[nz, None]
    unit[~nz, 0] = 1.0
    return dist, unit


def repulsive_force(
    p: np.ndarray,
    field: RepulsiveField,
    obstacles: ObstacleSet | None,
    *,
    alive: np.ndarray | None = None,
) -> ForceResult:
    """Repulsive force ``F_i = -grad U_i`` on each UAV (Eq. 6 or Eq. 7, MODEL.md sec. 7).

    UAV pairs within ``field.cutoff("uav")`` are found with
    ``scipy.spatial.cKDTree.query_pairs``, so memory and time scale with the
    number of close pairs, not N^2; obstacles are evaluated densely (N, M).
    For the built-in fields, swarms of up to ``DENSE_FORCE_LIMIT`` alive
    vehicles test all pairs in a compiled kernel instead (same pairs, no tree).

    Parameters
    ----------
    p : (N, 3) float64
        Positions [m].  Rows of dead vehicles are ignored (may be NaN).
    field : RepulsiveField
        E.g. :class:`ClassicField` or :class:`CotangentField`.
    obstacles : ObstacleSet or None
        Static obstacles; ``None`` or an empty set means none.
    alive : (N,) bool, optional, keyword-only
        Vehicles still flying; dead ones neither feel nor exert forces.
        Default: all alive.

    Returns
    -------
    ForceResult
        ``force`` (N, 3), ``potential`` (N,), pair counts.  Two coincident
        UAVs i < j are pushed apart along +x (i) and -x (j), deterministically.
    """
    p = _as_points(p)
    n = p.shape[0]
    mask = _alive_mask(alive, n)
    obstacles = _check_obstacles(obstacles)
    kernel_params = getattr(field, "_kernel_params", None)
    params = kernel_params() if callable(kernel_params) else None
    if params is None:
        return _repulsive_force_numpy(p, field, obstacles, alive=mask)
    p = kernels.as_kernel_array(p)
    mask = kernels.as_kernel_array(mask)
    if not kernels.all_alive_finite(p, mask):
        bad = np.flatnonzero(mask & ~np.all(np.isfinite(p), axis=1))
        raise ValueError(f"p: non-finite position for alive vehicle(s) {bad.tolist()}")
    if obstacles is None:
        geom, ms, mc = NO_GEOMETRY, 0, 0
    else:
        geom, ms, mc = obstacles._geometry, obstacles._n_spheres, obstacles._n_cylinders
    force = np.zeros((n, 3))
    potential = np.zeros(n)
    obstacle_force = np.zeros((n, 3))
    idx = np.flatnonzero(mask) if n > DENSE_FORCE_LIMIT else None
    if idx is None or idx.size <= DENSE_FORCE_LIMIT:
        n_pairs, n_obs = kernels.dense_forces(
            p, mask, geom, ms, mc, params, force, potential, obstacle_force
        )
    else:
        pairs = cKDTree(p[idx]).query_pairs(field.cutoff("uav"), output_type="ndarray")
        n_pairs = int(pairs.shape[0])
        n_obs = kernels.listed_forces(
            p,
            mask,
            idx,
            np.ascontiguousarray(pairs, dtype=np.int64),
            geom,
            ms,
            mc,
            params,
            force,
            potential,
            obstacle_force,
        )
    return ForceResult(
        force=force,
        potential=potential,
        n_pairs=int(n_pairs),
        n_obstacle_pairs=int(n_obs),
        obstacle_force=obstacle_force,
    )


def _repulsive_force_numpy(
    p: np.ndarray,
    field: RepulsiveField,
    obstacles: ObstacleSet | None,
    *,
    alive: np.ndarray | None = None,
) -> ForceResult:
    """NumPy path of :func:`repulsive_force`: KD-tree pairs, ``field.potential``/``dpotential``.

    Used for fields without compiled parameters and as the reference of the
    differential tests.
    """
    p = _as_points(p)
    n = p.shape[0]
    mask = _alive_mask(alive, n)
    obstacles = _check_obstacles(obstacles)
    idx = np.flatnonzero(mask)
    pa = p[idx]
    if not np.all(np.isfinite(pa)):
        bad = idx[~np.all(np.isfinite(pa), axis=1)]
        raise ValueError(f"p: non-finite position for alive vehicle(s) {bad.tolist()}")
    na = idx.size
    force_a = np.zeros((na, 3))
    pot_a = np.zeros(na)

    n_pairs = 0
    if na >= 2:
        pairs = cKDTree(pa).query_pairs(field.cutoff("uav"), output_type="ndarray")
        n_pairs = int(pairs.shape[0])
        if n_pairs:
            i, j = pairs[:, 0], pairs[:, 1]
            dist, unit = _pair_vectors(pa[i] - pa[j])
            u = field.potential(dist, pair="uav")
            f_i = -field.dpotential(dist, pair="uav")[:, None] * unit
            for k in range(3):
                force_a[:, k] += np.bincount(i, weights=f_i[:, k], minlength=na)
                force_a[:, k] -= np.bincount(j, weights=f_i[:, k], minlength=na)
            pot_a += np.bincount(i, weights=u, minlength=na) + np.bincount(
                j, weights=u, minlength=na
            )

    n_obs = 0
    if obstacles is not None and na:
        d, g = obstacles.distance_and_gradient(pa)
        n_obs = int(np.count_nonzero(d < field.cutoff("obstacle")))
        pot_a += field.potential(d, pair="obstacle").sum(axis=1)
        f_obs_a = -np.einsum("nm,nmk->nk", field.dpotential(d, pair="obstacle"), g)
        force_a += f_obs_a
    else:
        f_obs_a = np.zeros((na, 3))

    force = np.zeros((n, 3))
    potential = np.zeros(n)
    obstacle_force = np.zeros((n, 3))
    force[idx] = force_a
    potential[idx] = pot_a
    obstacle_force[idx] = f_obs_a
    return ForceResult(
        force=force,
        potential=potential,
        n_pairs=n_pairs,
        n_obstacle_pairs=n_obs,
        obstacle_force=obstacle_force,
    )


def point_potential(
    q: np.ndarray,
    field: RepulsiveField,
    obstacles: ObstacleSet | None,
    others: np.ndarray,
) -> np.ndarray:
    """Repulsive potential a UAV would have at each query point (MODEL.md sec. 7, sec. 9).

    ``U(q_k) = sum_j U_uav(|q_k - others_j|) + sum_m U_obs(d_m(q_k))``: the
    same sum as :attr:`ForceResult.potential`, for a UAV placed at ``q_k``
    with the rest of the swarm at ``others`` (exclude the UAV itself).  Used
    by the local-minimum escape's Metropolis test.  Small problems
    (``K * M <= DENSE_PAIR_LIMIT``) are evaluated densely, larger ones with
    ``cKDTree.sparse_distance_matrix`` (memory O(close pairs)).

    Parameters
    ----------
    q : (K, 3) float64
        Candidate positions [m].
    field : RepulsiveField
    obstacles : ObstacleSet or None
    others : (M, 3) float64
        Positions [m] of the other (alive) UAVs; may be empty.

    Returns
    -------
    (K,) float64
        Potential; ``+inf`` where the point is at or inside contact with
        another UAV (distance <= ``field.contact("uav")``) or an obstacle
        (signed distance <= ``field.contact("obstacle")``).
    """
    q = _as_points(q, "q")
    others = _as_points(others, "others")
    obstacles = _check_obstacles(obstacles)
    for name, a in (("q", q), ("others", others)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: positions must be finite")
    k = q.shape[0]
    out = np.zeros(k)
    if others.shape[0] and k:
        if k * others.shape[0] <= DENSE_PAIR_LIMIT:
            diff = q[:, None, :] - others[None, :, :]
            dist = np.sqrt(np.einsum("kmj,kmj->km", diff, diff))
            out += field.potential(dist, pair="uav").sum(axis=1)
            out[np.any(dist <= field.contact("uav"), axis=1)] = np.inf
        else:
            sdm = cKDTree(q).sparse_distance_matrix(
                cKDTree(others), field.cutoff("uav"), output_type="ndarray"
            )
            rows, dist = sdm["i"].astype(np.intp), sdm["v"]
            out += np.bincount(rows, weights=field.potential(dist, pair="uav"), minlength=k)
            out[rows[dist <= field.contact("uav")]] = np.inf
    if obstacles is not None and k:
        d = obstacles.distance(q)
        out += field.potential(d, pair="obstacle").sum(axis=1)
        out[np.any(d <= field.contact("obstacle"), axis=1)] = np.inf
    return out
