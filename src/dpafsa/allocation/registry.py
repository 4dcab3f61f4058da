"""Allocator protocol and the registry that maps scenario names to classes."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from dpafsa.types import AllocationContext, Assignment


@runtime_checkable
class Allocator(Protocol):
    """Solve the UAV-to-slot assignment problem of Eq. 4.

    Parameters of ``allocate``
    --------------------------
    cost : (N, S) float64, N <= S; ``cost[i, j]`` is d_ij of Eq. 4 [m].
    previous : (N,) int64 slot of each vehicle from the last call, or None.
    rng : numpy.random.Generator; deterministic allocators ignore it.
    context : AllocationContext or None; only trajectory-aware allocators use it.
    """

    name: str

    def allocate(
        self,
        cost: np.ndarray,
        previous: np.ndarray | None,
        *,
        rng: np.random.Generator,
        context: AllocationContext | None = None,
    ) -> Assignment: ...


_REGISTRY: dict[str, type] = {}


def register_allocator(name: str):
    """Class decorator: make ``cls`` available as ``name`` in scenario files."""

    def deco(cls: type) -> type:
        if name in _REGISTRY and _REGISTRY[name] is not cls:
            raise ValueError(f"allocator name {name!r} registered twice")
        cls.name = name
        _REGISTRY[name] = cls
        return cls

    return deco


def available_allocators() -> list[str]:
    """Names accepted by :func:`make_allocator`, sorted."""
    return sorted(_REGISTRY)


def has_points_path(name: str) -> bool:
    """True if the registered allocator ``name`` takes positions (``allocate_points``).

    Such an allocator is called without the dense (N, S) cost matrix at large N
    (``control.allocation_step``); unknown names are False.
    """
    return hasattr(_REGISTRY.get(name), "allocate_points")


def make_allocator(name: str, **params) -> Allocator:
    """Instantiate a registered allocator; unknown names list the known ones."""
    try:
        cls = _REGISTRY[name]
    except KeyError:
        known = ", ".join(available_allocators())
        raise ValueError(f"unknown allocator {name!r}; known: {known}") from None
    return cls(**params)


def check_cost(
    cost: np.ndarray, previous: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Validate an allocation call's inputs; return float64 cost and int64 previous."""
    cost = np.asarray(cost, dtype=np.float64)
    if cost.ndim != 2:
        raise ValueError(f"cost: expected a 2-D (vehicles, slots) array, got shape {cost.shape}")
    n, s = cost.shape
    if n > s:
        raise ValueError(f"cost: {n} vehicles but only {s} slots; need vehicles <= slots")
    if not np.isfinite(cost.sum()) and not np.all(np.isfinite(cost)):
        raise ValueError("cost: contains NaN or infinite entries")
    if previous is not None:
        previous = np.asarray(previous, dtype=np.int64)
        if previous.shape != (n,):
            raise ValueError(f"previous: expected shape ({n},), got {previous.shape}")
        if n and (previous.min() < 0 or previous.max() >= s or len(set(previous.tolist())) != n):
            raise ValueError(f"previous: must be {n} distinct slot indices in [0, {s})")
    return cost, previous


def assignment_cost(cost: np.ndarray, slot_of: np.ndarray) -> float:
    """Total cost ``sum_i cost[i, slot_of[i]]``."""
    return float(cost[np.arange(cost.shape[0]), slot_of].sum())
