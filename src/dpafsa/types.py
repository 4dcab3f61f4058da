"""Plain data shared by every layer: statuses, assignments, trajectories.

Frozen dataclasses without logic.  Arrays are structure-of-arrays: rows are
vehicles, columns are x, y, z in a local ENU frame (metres, seconds).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np


class Status(StrEnum):
    """Outcome of a computation; stored in results, never raised."""

    OK = "ok"
    NOT_CONVERGED = "not-converged"
    COLLISION = "collision"
    INFEASIBLE = "infeasible"
    TIME_LIMIT = "time-limit"
    FALLBACK = "fallback"
    FAILED = "failed"


@dataclass(frozen=True)
class Assignment:
    """Result of one allocation call.

    slot_of : (N,) int64, ``slot_of[i]`` is the slot of vehicle i (SciPy's
        ``linear_sum_assignment`` column convention); entries are distinct.
    cost : total cost ``sum_i cost[i, slot_of[i]]`` of the returned assignment.
    status : :class:`Status`; ``message`` explains anything but OK.
    n_evals : number of candidate evaluations (SA moves, MILP nodes, ...).
    info : allocator-specific extras (MILP gap, solve time, plan, ...).
    """

    slot_of: np.ndarray
    cost: float
    status: Status = Status.OK
    message: str = ""
    n_evals: int = 0
    info: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class AllocationContext:
    """What a trajectory-aware allocator (MILP) may use besides the cost matrix.

    p, v : (N, 3) current states of the vehicles being allocated.
    desired : (S, 3) slot positions around the dynamic virtual centre (Eq. 4).
    offsets : (S, 3) slot offsets relative to the virtual leader.
    leader_p, leader_v : (3,) virtual leader state now.
    obstacles : a :class:`dpafsa.fields.ObstacleSet`.
    """

    t_s: float
    p: np.ndarray
    v: np.ndarray
    desired: np.ndarray
    offsets: np.ndarray
    leader_p: np.ndarray
    leader_v: np.ndarray
    obstacles: Any
    v_max_mps: float
    a_max_mps2: float
    dt_s: float
    d_min_m: float
    r_o_m: float


@dataclass(frozen=True)
class Trajectory:
    """Recorded history of one simulation.

    t : (T,) sample times [s];  p, v, u : (T, N, 3) positions [m], velocities
    [m/s], saturated control inputs [m/s^2];  leader_p, leader_v : (T, 3) the
    virtual leader's state, or with ``metrics.reference: tracked`` the reference
    Eq. 8 tracked (``control.pipeline.tracked_reference``; the metrics measure
    against whichever is recorded);
    slot_of : (T, N) int64 slot of each vehicle (-1 for a lost vehicle);
    slots : (S, 3) slot offsets relative to the leader [m];
    alive : (T, N) bool, vehicle still flying.
    """

    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    u: np.ndarray
    leader_p: np.ndarray
    leader_v: np.ndarray
    slot_of: np.ndarray
    slots: np.ndarray
    alive: np.ndarray
