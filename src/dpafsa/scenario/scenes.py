"""Seeded random dense obstacle scenes: vertical cylinders, spheres and boxes (not in the paper).

:func:`random_dense_scene` draws a scene for the evidence that the safety filter keeps
vehicles apart (a formation flying through a forest of mixed obstacles).  Obstacles are static:
constant-velocity moving obstacles are not generated, since
:class:`~dpafsa.fields.ObstacleSet` and the safety filter model static geometry only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dpafsa.fields import ObstacleSet

#: not in the paper; our limit: obstacles one dense scene may ask for (density x area)
MAX_DENSE_OBSTACLES = 10_000

__all__ = ["DenseScene", "random_dense_scene"]

KINDS = ("cylinder", "sphere", "box")


@dataclass(frozen=True)
class DenseScene:
    """A generated scene.

    obstacles : ObstacleSet (columns spheres, cylinders, boxes, as always).
    starts : (N, 3) float64 start positions [m] (a near-square grid).
    n_requested : obstacles asked for (density times region area).
    n_placed : obstacles placed; fewer than requested when ``max_draws`` draws found no
        free spot for the next one (the scene is then as dense as the rules allow).
    """

    obstacles: ObstacleSet
    starts: np.ndarray
    n_requested: int
    n_placed: int


def _grid_starts(n: int, centre: np.ndarray, spacing: float) -> np.ndarray:
    cols = int(np.ceil(np.sqrt(n)))
    k = np.arange(n)
    xy = np.column_stack([k % cols, k // cols]).astype(np.float64) * spacing
    xy -= xy.mean(axis=0) if n else 0.0
    return np.column_stack([xy + centre[:2], np.full(n, centre[2])])


def random_dense_scene(
    rng: np.random.Generator,
    *,
    density_per_ha: float = 40.0,
    n_vehicles: int = 8,
    region_min_m: Sequence[float] = (20.0, 20.0),
    region_max_m: Sequence[float] = (120.0, 120.0),
    z_range_m: Sequence[float] = (0.0, 40.0),
    start_centre_m: Sequence[float] = (0.0, 0.0, 10.0),
    start_spacing_m: float = 4.0,
    kind_weights: Sequence[float] = (0.5, 0.25, 0.25),
    size_range_m: Sequence[float] = (1.0, 5.0),
    clearance_m: float = 8.0,
    gap_m: float = 3.0,
    max_draws: int = 200,
    starts: np.ndarray | None = None,
) -> DenseScene:
    """Draw a random dense scene of cylinders, spheres and boxes.

    Parameters
    ----------
    rng : numpy.random.Generator
        The only source of randomness (same generator state -> same scene).
    density_per_ha : float, keyword-only
        Obstacles per hectare (10^4 m^2) of the x-y region, >= 0; the scene asks for
        ``round(density * area / 1e4)`` obstacles.
    n_vehicles : int
        Number of start positions, >= 1.
    region_min_m, region_max_m : (2,) floats
        x-y rectangle [m] of obstacle centres.
    z_range_m : (2,) floats
        Vertical extent [m]: cylinders span it; sphere centres and box centres are
        uniform in it.
    start_centre_m, start_spacing_m : (3,) floats, float
        Centre [m] and spacing [m] of the start grid.
    kind_weights : (3,) floats
        Relative frequency of cylinder, sphere, box (>= 0, not all zero).
    size_range_m : (2,) floats
        Radius of cylinders and spheres, half-extent of each box axis [m], uniform.
    clearance_m : float
        Least surface distance from every start [m] (exact signed distance).
    gap_m : float
        Least gap between the bounding boxes of two obstacles [m], so that passages
        remain.
    max_draws : int
        Draws per obstacle before the generator stops placing more.
    starts : (N, 3) array or None
        Given start positions [m] to keep clear (e.g. a scenario's); then
        ``n_vehicles``, ``start_centre_m`` and ``start_spacing_m`` are ignored.

    Draw order per attempt: kind (``rng.choice``), centre x-y (``rng.uniform`` 2), z
    (1), size (3 for a box, else 1).
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng: expected numpy.random.Generator, got {type(rng).__name__}")
    lo = np.asarray(region_min_m, dtype=np.float64)
    hi = np.asarray(region_max_m, dtype=np.float64)
    if lo.shape != (2,) or hi.shape != (2,) or np.any(hi <= lo):
        raise ValueError(f"region_max_m: need 2 values > region_min_m, got {lo} .. {hi}")
    z0, z1 = (float(z) for z in z_range_m)
    if not z1 > z0:
        raise ValueError(f"z_range_m: z_max must be > z_min, got [{z0}, {z1}]")
    if not (np.isfinite(density_per_ha) and density_per_ha >= 0):
        raise ValueError(f"density_per_ha: must be finite and >= 0, got {density_per_ha!r}")
    if int(n_vehicles) < 1:
        raise ValueError(f"n_vehicles: must be >= 1, got {n_vehicles!r}")
    w = np.asarray(kind_weights, dtype=np.float64)
    if w.shape != (3,) or np.any(w < 0) or w.sum() <= 0:
        raise ValueError(f"kind_weights: need 3 values >= 0, not all 0, got {kind_weights!r}")
    s0, s1 = (float(x) for x in size_range_m)
    if not 0 < s0 <= s1:
        raise ValueError(f"size_range_m: need 0 < min <= max, got [{s0}, {s1}]")
    for name, val in (("clearance_m", clearance_m), ("gap_m", gap_m)):
        if not (np.isfinite(val) and val >= 0):
            raise ValueError(f"{name}: must be finite and >= 0, got {val!r}")
    if int(max_draws) < 1:
        raise ValueError(f"max_draws: must be >= 1, got {max_draws!r}")
    if starts is None:
        starts = _grid_starts(
            int(n_vehicles), np.asarray(start_centre_m, dtype=np.float64), start_spacing_m
        )
    else:
        starts = np.array(starts, dtype=np.float64)
        if starts.ndim != 2 or starts.shape[1] != 3 or not np.all(np.isfinite(starts)):
            raise ValueError(f"starts: expected a finite (N, 3) array, got shape {starts.shape}")
    area = float(np.prod(hi - lo))
    n_req = int(round(density_per_ha * area / 1e4))
    if n_req > MAX_DENSE_OBSTACLES:
        raise ValueError(
            f"density_per_ha: {density_per_ha:g} per ha over {area / 1e4:.3g} ha asks for "
            f"{n_req} obstacles; allowed: at most {MAX_DENSE_OBSTACLES}"
        )
    p_kind = w / w.sum()
    spheres, cylinders, boxes = [], [], []
    box_lo = np.empty((n_req, 3))
    box_hi = np.empty((n_req, 3))
    placed = 0
    for _ in range(n_req):
        for _draw in range(int(max_draws)):
            kind = KINDS[int(rng.choice(3, p=p_kind))]
            cxy = rng.uniform(lo, hi)
            cz = float(rng.uniform(z0, z1))
            if kind == "box":
                half = rng.uniform(s0, s1, size=3)
                c = np.array([cxy[0], cxy[1], cz])
                blo, bhi = c - half, c + half
                cand = ObstacleSet.from_lists(boxes=[(blo, bhi)])
            else:
                r = float(rng.uniform(s0, s1))
                if kind == "cylinder":
                    blo = np.array([cxy[0] - r, cxy[1] - r, z0])
                    bhi = np.array([cxy[0] + r, cxy[1] + r, z1])
                    cand = ObstacleSet.from_lists(cylinders=[(cxy, r, z0, z1)])
                else:
                    c = np.array([cxy[0], cxy[1], cz])
                    blo, bhi = c - r, c + r
                    cand = ObstacleSet.from_lists(spheres=[(c, r)])
            if cand.distance(starts).min() < clearance_m:
                continue
            if placed:
                sep = np.maximum(box_lo[:placed] - bhi, blo - box_hi[:placed]).max(axis=1)
                if np.any(sep < gap_m):
                    continue
            box_lo[placed], box_hi[placed] = blo, bhi
            if kind == "box":
                boxes.append((blo, bhi))
            elif kind == "cylinder":
                cylinders.append((cxy, r, z0, z1))
            else:
                spheres.append((c, r))
            placed += 1
            break
        else:
            break
    obstacles = ObstacleSet.from_lists(spheres=spheres, cylinders=cylinders, boxes=boxes)
    return DenseScene(obstacles=obstacles, starts=starts, n_requested=n_req, n_placed=placed)
