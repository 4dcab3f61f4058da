"""Temporal consistency of the allocation: switch rate, chatter, time re-assigned, cost regret.

Not in the paper, which argues (Sec. 3.3, Sec. 4.1) that memoryless
allocation "jumps between adjacent frames" without measuring it; these are
our definitions, computed from the recorded truth:

``switch_rate_per_uav_min``
    slot switches per vehicle per minute: ``switches`` / (vehicle-minutes
    alive at both ends of a sample step); None without such a step.
``chatter``
    switches undone within ``chatter_window_s`` (default 2 s): vehicle i
    leaves slot a at sample k and holds a again at some sample k' > k with
    ``t[k'] - t[k] <= window`` while alive throughout.  Each such leaving
    switch counts once (the return is not counted again unless it is itself
    undone in time).
``time_reassigned_s``
    mean over vehicles of the time [s] a vehicle spends alive in a slot other
    than the first one it held (samples weighted by ``dt_k = t_{k+1} - t_k``,
    the last sample reusing the last step, as the effort metric).  0 for a
    run that never switches; a run that re-assigns for good at time T counts
    the rest of the run.
``alloc_regret_mean_m``, ``alloc_regret_max_m``
    cost regret of the assignment in force against the exact optimum of
    Eq. 4 on the *true* positions: at sample k, ``J(slot_of_k) - min J``
    with J the sum of the Eq. 4 distances (same centre as the run:
    centroid or leader, 3-D or planar), over the alive vehicles; mean and
    max over the evaluated samples [m].  0 for an optimal allocator on exact
    state; positive when the allocator sees noisy state or pays to keep slots.
    Evaluated at no more than ``max_regret_samples`` samples spread evenly
    over the run (our default 200: a linear assignment per sample), and None
    with more than ``max_regret_vehicles`` alive vehicles (our default 250: a
    250 x 250 solve takes about a millisecond, so 200 of them stay well below
    the run's own cost; at N = 1000 they would take seconds).

With an in-flight reconfiguration (``formation.schedule``: trajectories then
number the slots of all sets together) pass ``slot_sets``: a change of slot
set is not a switch, chatter and "first slot" restart in each set, and the
regret's optimum is over the set in force.

Core module: numpy; the regret's loop is one compiled kernel
(:func:`dpafsa.metrics._kernels.regret_samples`: the Eq. 4 cost and the exact
assignment of :mod:`dpafsa.allocation.event_kernels`, SciPy's optimum bit for bit).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dpafsa.metrics import _kernels
from dpafsa.types import Trajectory

__all__ = [
    "ConsistencyMetrics",
    "sample_epochs",
    "slot_sets_of",
    "allocation_regret",
    "chatter_count",
    "consistency_metrics",
    "switch_events",
]

#: Default window of a chatter event [s] (a slot switch undone within 2 s counts as chatter).
CHATTER_WINDOW_S = 2.0
MAX_REGRET_SAMPLES = 200
MAX_REGRET_VEHICLES = 250


@dataclass(frozen=True)
class ConsistencyMetrics:
    """The temporal-consistency numbers of one run (see the module docstring)."""

    switch_rate_per_uav_min: float | None
    chatter: int
    time_reassigned_s: float
    alloc_regret_mean_m: float | None
    alloc_regret_max_m: float | None


def _sample_weights(t: np.ndarray) -> np.ndarray:
    dt = np.diff(t)
    return np.append(dt, dt[-1]) if dt.size else np.zeros(1)


SlotSets = Sequence[tuple[float, int, int]]


def slot_sets_of(epochs: Sequence) -> list[tuple[float, int, int]] | None:
    """``(t_s, first, count)`` of each slot set from ``Problem.epochs`` (None: a single set)."""
    if len(epochs) <= 1:
        return None
    return [(float(e.t_s), int(e.base), int(np.asarray(e.slots).shape[0])) for e in epochs]


def sample_epochs(t: np.ndarray, slot_sets: SlotSets | None) -> np.ndarray:
    """(T,) int64 index of the slot set in force at each sample (0 without ``slot_sets``).

    Set k is in force from its ``t_s`` on (within 1e-9 s, as the controller switches).
    """
    t = np.asarray(t, dtype=float)
    if not slot_sets:
        return np.zeros(t.shape[0], dtype=np.int64)
    starts = np.array([s[0] for s in slot_sets], dtype=float)
    return np.maximum(np.searchsorted(starts, t + 1e-9, side="right") - 1, 0).astype(np.int64)


def switch_events(
    slot_of: np.ndarray, alive: np.ndarray, epoch: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Sample index k >= 1 and vehicle i of every switch (alive at k-1 and k, slot changes).

    Parameters
    ----------
    slot_of : (T, N) int64 slots; alive : (T, N) bool.
    epoch : (T,) slot set in force (:func:`sample_epochs`); a change of set is no switch.

    Returns
    -------
    k, i : (E,) int64 each, ordered by vehicle then time.
    """
    slot_of = np.asarray(slot_of)
    alive = np.asarray(alive, dtype=bool)
    sw = alive[1:] & alive[:-1] & (slot_of[1:] != slot_of[:-1])
    if epoch is not None:
        sw &= (epoch[1:] == epoch[:-1])[:, None]
    i, k = np.nonzero(sw.T)
    return k.astype(np.int64) + 1, i.astype(np.int64)


def chatter_count(
    t: np.ndarray,
    slot_of: np.ndarray,
    alive: np.ndarray,
    *,
    window_s: float = CHATTER_WINDOW_S,
    epoch: np.ndarray | None = None,
) -> int:
    """Switches undone within ``window_s`` (module docstring, ``chatter``).

    t : (T,) sample times [s]; slot_of : (T, N); alive : (T, N) bool; window_s > 0;
    epoch : (T,) slot set in force (the window ends where the set changes).
    """
    window_s = float(window_s)
    if not (np.isfinite(window_s) and window_s > 0):
        raise ValueError(f"window_s must be finite and > 0, got {window_s}")
    t = np.asarray(t, dtype=float)
    slot_of = np.asarray(slot_of)
    alive = np.asarray(alive, dtype=bool)
    ks, iis = switch_events(slot_of, alive, epoch)
    count = 0
    for k, i in zip(ks.tolist(), iis.tolist(), strict=True):
        left = slot_of[k - 1, i]
        end = int(np.searchsorted(t, t[k] + window_s * (1 + 1e-12), side="right"))
        seg_alive = alive[k:end, i]
        if epoch is not None:
            seg_alive = seg_alive & (epoch[k:end] == epoch[k])
        # alive (and in the same slot set) throughout: cut at the first sample it is not
        dead = np.flatnonzero(~seg_alive)
        stop = k + (int(dead[0]) if dead.size else end - k)
        if np.any(slot_of[k:stop, i] == left):
            count += 1
    return count


def allocation_regret(
    traj: Trajectory,
    *,
    centre: str = "centroid",
    planar: bool = False,
    max_samples: int = MAX_REGRET_SAMPLES,
    max_vehicles: int = MAX_REGRET_VEHICLES,
    slot_sets: SlotSets | None = None,
) -> np.ndarray | None:
    """Regret [m] of the assignment in force against the Eq. 4 optimum on the true state.

    Returns the regrets at the evaluated samples (up to ``max_samples`` spread
    evenly, first and last included; samples without alive vehicles, or with
    a vehicle outside the slot set in force, skipped), or None when more than
    ``max_vehicles`` are alive at some evaluated sample.  ``slot_sets``: see
    :func:`slot_sets_of` (the optimum is over the set in force).
    """
    t = np.asarray(traj.t)
    n_t = t.shape[0]
    if max_samples < 1:
        raise ValueError(f"max_samples must be >= 1, got {max_samples}")
    ks = np.unique(np.linspace(0, n_t - 1, min(n_t, int(max_samples))).round().astype(np.int64))
    slots = np.ascontiguousarray(traj.slots, dtype=np.float64)
    sets = list(slot_sets) if slot_sets else [(0.0, 0, slots.shape[0])]
    out = np.empty(ks.shape[0])
    status, n_out = _kernels.regret_samples(
        np.ascontiguousarray(traj.p, dtype=np.float64),
        np.ascontiguousarray(traj.alive, dtype=np.bool_),
        np.ascontiguousarray(traj.slot_of, dtype=np.int64),
        np.ascontiguousarray(traj.leader_p, dtype=np.float64),
        slots,
        ks,
        sample_epochs(t, slot_sets),
        np.array([int(f) for _, f, _ in sets], dtype=np.int64),
        np.array([int(c) for _, _, c in sets], dtype=np.int64),
        {"centroid": 0, "leader": 1}.get(centre, -1),
        bool(planar),
        int(max_vehicles),
        out,
    )
    if status == _kernels.REGRET_TOO_MANY:
        return None
    if status == _kernels.REGRET_BAD_CENTRE:
        raise ValueError(f"centre: expected 'centroid' or 'leader', got {centre!r}")
    if status == _kernels.REGRET_BAD_P:
        raise ValueError("p: contains NaN or infinite entries")
    if status == _kernels.REGRET_BAD_COST:
        raise ValueError("cost matrix is infeasible or contains invalid numeric entries")
    return out[:n_out].copy()


def consistency_metrics(
    traj: Trajectory,
    *,
    centre: str = "centroid",
    planar: bool = False,
    chatter_window_s: float = CHATTER_WINDOW_S,
    max_regret_samples: int = MAX_REGRET_SAMPLES,
    max_regret_vehicles: int = MAX_REGRET_VEHICLES,
    slot_sets: SlotSets | None = None,
) -> ConsistencyMetrics:
    """All temporal-consistency metrics of ``traj`` (module docstring).

    ``centre`` and ``planar`` must be the run's allocation settings
    (``Problem.centre``, ``Problem.planar_centre``) for the regret to be
    measured against the cost the allocator minimised; ``slot_sets`` the
    run's slot sets (:func:`slot_sets_of` of ``Problem.epochs``) with a schedule.
    """
    t = np.asarray(traj.t, dtype=float)
    alive = np.asarray(traj.alive, dtype=bool)
    slot_of = np.asarray(traj.slot_of)
    epoch = sample_epochs(t, slot_sets)
    n_sw = int(switch_events(slot_of, alive, epoch)[0].size)
    both = alive[1:] & alive[:-1]
    vehicle_min = float((np.diff(t)[:, None] * both).sum()) / 60.0
    rate = n_sw / vehicle_min if vehicle_min > 0 else None

    w = _sample_weights(t)
    time_away = np.zeros(slot_of.shape[1])
    for e in np.unique(epoch).tolist():
        rows = np.flatnonzero(epoch == e)
        a, so = alive[rows], slot_of[rows]
        first_k = np.argmax(a, axis=0)  # first alive sample of each vehicle in this set
        first_slot = so[first_k, np.arange(so.shape[1])]
        away = a & (so != first_slot[None, :]) & a.any(axis=0)[None, :]
        time_away += (away * w[rows, None]).sum(axis=0)
    time_reassigned = float(time_away.mean()) if time_away.size else 0.0

    regret = allocation_regret(
        traj,
        centre=centre,
        planar=planar,
        max_samples=max_regret_samples,
        max_vehicles=max_regret_vehicles,
        slot_sets=slot_sets,
    )
    mean_r = max_r = None
    if regret is not None and regret.size:
        mean_r, max_r = float(regret.mean()), float(regret.max())
    return ConsistencyMetrics(
        switch_rate_per_uav_min=rate,
        chatter=chatter_count(t, slot_of, alive, window_s=chatter_window_s, epoch=epoch),
        time_reassigned_s=time_reassigned,
        alloc_regret_mean_m=mean_r,
        alloc_regret_max_m=max_r,
    )
