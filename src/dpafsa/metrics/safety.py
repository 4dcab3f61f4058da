"""Separation statistics per sample: UAV-UAV centre distances and UAV-obstacle clearances.

Both functions look only at alive vehicles and return one value per sample so
that the caller can take minima and count contact events or threshold
violations. UAV pairs use a dense vectorised distance matrix for small swarms
and a KD-tree nearest-neighbour query per sample for large ones (N = 1000,
T = 5000 takes seconds, not minutes); the two paths give the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from dpafsa.fields.obstacles import ObstacleSet
from dpafsa.metrics import _kernels

#: Largest swarm for which the dense (T, N, N) path is used.
DENSE_MAX_N = 64
#: Entries of the per-chunk (samples x N x N) or (samples x N x M) work arrays.
_CHUNK_ELEMS = 2_000_000


@dataclass(frozen=True)
class SeparationSeries:
    """Per-sample separation of one kind (UAV pairs or UAV-obstacle).

    min_m : (T,) float64, smallest distance at each sample [m]; ``inf`` when
        the sample has nothing to measure (fewer than two alive UAVs, or no
        alive UAV / no obstacle).
    contacts : (T,) int64, number of (pair) or (uav, obstacle) contacts at
        each sample, i.e. distances strictly below the contact distance.
    """

    min_m: np.ndarray
    contacts: np.ndarray


def uav_separation(
    p: np.ndarray, alive: np.ndarray, *, contact_m: float, method: str = "auto"
) -> SeparationSeries:
    """Centre-to-centre distances between alive UAVs, per sample.

    Parameters
    ----------
    p : (T, N, 3) positions [m].
    alive : (T, N) bool.
    contact_m : a pair with centre distance ``< contact_m`` is a contact
        (``2 r_o`` for two UAVs of radius r_o, Eq. 7).
    method : ``"dense"``, ``"kdtree"`` or ``"auto"`` (dense for N <= DENSE_MAX_N).
    """
    if method not in ("auto", "dense", "kdtree"):
        raise ValueError(f"method must be 'auto', 'dense' or 'kdtree', got {method!r}")
    if method == "auto":
        method = "dense" if p.shape[1] <= DENSE_MAX_N else "kdtree"
    if method == "dense":
        return _uav_separation_dense(p, alive, contact_m)
    return _uav_separation_kdtree(p, alive, contact_m)


def _uav_separation_dense(p: np.ndarray, alive: np.ndarray, contact_m: float) -> SeparationSeries:
    n_t = p.shape[0]
    min_m = np.empty(n_t)
    contacts = np.empty(n_t, dtype=np.int64)
    _kernels.pair_separation(
        np.ascontiguousarray(p, dtype=np.float64),
        np.ascontiguousarray(alive, dtype=np.bool_),
        float(contact_m),
        min_m,
        contacts,
    )
    return SeparationSeries(min_m=min_m, contacts=contacts)


def _uav_separation_kdtree(p: np.ndarray, alive: np.ndarray, contact_m: float) -> SeparationSeries:
    n_t = p.shape[0]
    min_m = np.full(n_t, np.inf)
    contacts = np.zeros(n_t, dtype=np.int64)
    for k in range(n_t):
        q = p[k][alive[k]]
        if q.shape[0] < 2:
            continue
        tree = cKDTree(q)
        dd, _ = tree.query(q, k=2)
        min_m[k] = dd[:, 1].min()
        if min_m[k] < contact_m:
            # query_pairs keeps d <= r; the contact test is strict.
            ij = tree.query_pairs(contact_m, output_type="ndarray")
            d = np.linalg.norm(q[ij[:, 0]] - q[ij[:, 1]], axis=1)
            contacts[k] = np.count_nonzero(d < contact_m)
    return SeparationSeries(min_m=min_m, contacts=contacts)


def obstacle_separation(
    p: np.ndarray, alive: np.ndarray, obstacles: Any, *, contact_m: float
) -> SeparationSeries:
    """Signed UAV-centre-to-obstacle-surface distances, per sample.

    Parameters
    ----------
    p : (T, N, 3) positions [m].
    alive : (T, N) bool.
    obstacles : object with ``distance(q (K,3)) -> (K, M)`` signed surface
        distance [m] (negative inside), e.g. :class:`dpafsa.fields.ObstacleSet`.
    contact_m : a (uav, obstacle) pair with distance ``< contact_m`` is a
        contact (r_o, Sec. 3.2 of the paper).
    """
    n_t, n, _ = p.shape
    min_m = np.full(n_t, np.inf)
    contacts = np.zeros(n_t, dtype=np.int64)
    n_obs = count_obstacles(obstacles)
    if n_obs == 0:
        return SeparationSeries(min_m=min_m, contacts=contacts)
    if isinstance(obstacles, ObstacleSet):  # compiled: the same SDFs, no (T*N, M) array
        _kernels.obstacle_separation(
            np.ascontiguousarray(p, dtype=np.float64),
            np.ascontiguousarray(alive, dtype=np.bool_),
            np.array(obstacles._geometry, order="C"),
            obstacles._n_spheres,
            obstacles._n_cylinders,
            float(contact_m),
            min_m,
            contacts,
        )
        return SeparationSeries(min_m=min_m, contacts=contacts)
    return _obstacle_separation_numpy(p, alive, obstacles, n_obs, contact_m, min_m, contacts)


def _obstacle_separation_numpy(p, alive, obstacles, n_obs, contact_m, min_m, contacts):
    """Any object with ``distance(q) -> (K, M)``: evaluated in chunks of samples."""
    n_t, n, _ = p.shape
    chunk = max(1, _CHUNK_ELEMS // (n * n_obs))
    for k0 in range(0, n_t, chunk):
        k1 = min(n_t, k0 + chunk)
        rows, cols = np.nonzero(alive[k0:k1])
        if rows.size == 0:
            continue
        d = np.asarray(obstacles.distance(p[k0:k1][rows, cols]), dtype=float)
        if d.shape != (rows.size, n_obs):
            raise ValueError(
                f"obstacles.distance must return shape ({rows.size}, {n_obs}), got {d.shape}"
            )
        per_uav = np.full((k1 - k0, n), np.inf)
        per_uav[rows, cols] = d.min(axis=1)
        min_m[k0:k1] = per_uav.min(axis=1)
        hits = np.zeros((k1 - k0, n), dtype=np.int64)
        hits[rows, cols] = np.count_nonzero(d < contact_m, axis=1)
        contacts[k0:k1] = hits.sum(axis=1)
    return SeparationSeries(min_m=min_m, contacts=contacts)


def count_obstacles(obstacles: Any) -> int:
    """Number of obstacles M: ``len(obstacles)``, else probed with one ``distance`` call."""
    if obstacles is None:
        return 0
    if not callable(getattr(obstacles, "distance", None)):
        raise TypeError(
            "obstacles must have a method distance(p (N,3)) -> (N,M), "
            f"got {type(obstacles).__name__}"
        )
    try:
        return int(len(obstacles))
    except TypeError:
        d = np.asarray(obstacles.distance(np.zeros((1, 3))))
        if d.ndim != 2 or d.shape[0] != 1:
            raise ValueError(
                f"obstacles.distance must return shape (1, M) for one point, got {d.shape}"
            ) from None
        return int(d.shape[1])
