"""Allocation events in numba: the Eq. 4 cost and the built-in allocators, one signature.

A compiled control loop calls, at each allocation event,

1. :func:`eq4_cost` (Eq. 4 of the DPAF-SA paper) for the alive vehicles, then
2. :func:`allocate_event` ``(cost, previous, rng_state, params) -> EventResult``

with ``params`` an :class:`AllocParams` from the allocator's ``kernel_spec(n_slots)``
(static, hungarian, sa, consistent, sa-penalised).  Each event returns what
the Python allocator's :class:`~dpafsa.types.Assignment` holds: the same
``slot_of``, the same ``cost`` bit for bit, ``n_evals`` and the statistics of
its ``info``, and it takes the same numbers from the run's generator (PCG64
state array of :mod:`dpafsa.allocation.pcg64`, advanced in place).  Where the
Python allocator raises ``ValueError`` (a non-finite cost, ``previous`` not N
distinct slots, more vehicles than slots) the event returns a status other
than ``EVENT_OK`` and draws nothing.

Nothing here is a second implementation of an allocator's law: the SA chain
is the kernels of :mod:`dpafsa.allocation.annealing_kernels`, the exact
solver is :func:`dpafsa.allocation._lsap.lsap` (SciPy's algorithm, tested tie
for tie), the Eq. 4 matrix is :func:`dpafsa.allocation.cost._cost_kernel`; what
this module adds is the glue the Python allocators do in NumPy (warm start,
switching price, margin rule, the reported cost in NumPy's summation order).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from dpafsa.allocation._lsap import LSAP_OK, lsap
from dpafsa.allocation.annealing_kernels import (
    SMALL_MAX_SLOTS,
    anneal_kernel,
    anneal_small,
    energy,
    move_table,
)
from dpafsa.allocation.cost import _cost_kernel
from dpafsa.allocation.pcg64 import integers_int64, random_raw
from dpafsa.numerics.summation import pairwise_sum

ALLOC_STATIC, ALLOC_HUNGARIAN, ALLOC_SA, ALLOC_CONSISTENT, ALLOC_SA_PENALISED = range(5)
"""``AllocParams.kind``: which built-in allocator the event runs."""

EVENT_OK, EVENT_BAD_COST, EVENT_BAD_PREVIOUS, EVENT_TOO_MANY_VEHICLES = range(4)
"""``EventResult.status``: solved (the allocator's ``Status.OK``); the Python allocator
would raise ValueError: a cost entry not finite / ``previous`` not N distinct slots
in [0, S) / N > S."""


class Eq4Geometry(NamedTuple):
    """What Eq. 4 needs besides positions: slot offsets, centre, planar distances.

    slots : (S, 3) float64 C-contiguous slot offsets c_j [m]; use_leader : the
    centre is the virtual leader (``centre="leader"``), else the centroid of
    the vehicles allocated; planar : distances in the x-y plane only.
    """

    slots: np.ndarray
    use_leader: bool
    planar: bool


class Previous(NamedTuple):
    """The warm start: ``slot_of`` (N,) int64 of the vehicles allocated, used only if ``given``.

    ``given=False`` is the Python allocators' ``previous=None``.
    """

    slot_of: np.ndarray
    given: bool


class SAParams(NamedTuple):
    """The SA schedule (Eq. 5, Table 2) as the kernels of ``annealing_kernels`` take it.

    t_initial, cooling, t_min : float; inner_iterations : int; thr1, thr2 :
    uint64 move-kind thresholds of the small kernel (S <= 16); c_swap,
    c_reversal : cumulative move probabilities of the general kernel;
    tables : flat uint8, the small kernel's move tables for N = 1 .. S one after
    another, ``tables[table_start[n]:table_start[n + 1]]`` the one for N = n
    (empty unless 2 <= S <= 16); certify : bool, skip the moves where
    ``annealing_kernels.warm_start_certified`` proves the answer (S <= 16).
    """

    t_initial: float
    cooling: float
    inner_iterations: int
    t_min: float
    thr1: np.uint64
    thr2: np.uint64
    c_swap: float
    c_reversal: float
    tables: np.ndarray
    table_start: np.ndarray
    certify: bool


class AllocParams(NamedTuple):
    """One allocator's parameters (``kernel_spec`` of the built-in allocator classes).

    kind : ``ALLOC_*``; price_m, margin_m : switching price and margin
    (consistent, sa-penalised; ``inf`` price allowed); sa : :class:`SAParams`
    (sa, sa-penalised; a placeholder otherwise).
    """

    kind: int
    price_m: float
    margin_m: float
    sa: SAParams


class EventStats(NamedTuple):
    """The allocator's ``Assignment.info`` as numbers (NaN / -1 / False where it has no entry).

    SA (sa, sa-penalised): accepted, outer_steps, t_final, seed (``has_seed``).
    Margin rule (consistent, sa-penalised with a warm start, ``has_decision``):
    penalised, keep_cost, improvement, switched, kept.
    """

    has_seed: bool
    seed: np.uint64
    accepted: int
    outer_steps: int
    t_final: float
    has_decision: bool
    penalised: float
    keep_cost: float
    improvement: float
    switched: int
    kept: bool


class EventResult(NamedTuple):
    """status : ``EVENT_*``; slot_of : (N,) int64; cost : the Assignment's ``cost``;
    n_evals : its ``n_evals``; stats : :class:`EventStats` (its ``info``)."""

    status: int
    slot_of: np.ndarray
    cost: float
    n_evals: int
    stats: EventStats


# ---------------------------------------------------------------------------- building params


def sa_params(
    *,
    t_initial,
    cooling,
    inner_iterations,
    t_min,
    move_probabilities,
    thresholds,
    n_slots,
    certify,
) -> SAParams:
    """:class:`SAParams` of an SA allocator for ``n_slots`` slots (move tables built here)."""
    p_swap, _, p_insertion = move_probabilities
    if 2 <= n_slots <= SMALL_MAX_SLOTS:
        parts = [move_table(n, n_slots) for n in range(1, n_slots + 1)]
        start = np.zeros(n_slots + 2, dtype=np.int64)
        start[2:] = np.cumsum([len(t) for t in parts])
        tables = np.concatenate(parts)
    else:
        start, tables = np.zeros(n_slots + 2, dtype=np.int64), np.zeros(0, dtype=np.uint8)
    return SAParams(
        float(t_initial), float(cooling), int(inner_iterations), float(t_min),
        np.uint64(thresholds[0]), np.uint64(thresholds[1]), float(p_swap),
        float(1.0 - p_insertion), tables, start, bool(certify),
    )  # fmt: skip


_NO_SA = SAParams(
    1.0, 0.5, 1, 0.5, np.uint64(0), np.uint64(0), 0.0, 0.0,
    np.zeros(0, dtype=np.uint8), np.zeros(2, dtype=np.int64), False,
)  # fmt: skip


def alloc_params(kind: int, *, price_m=0.0, margin_m=0.0, sa: SAParams | None = None):
    """:class:`AllocParams` with every field of its declared type (one compiled signature)."""
    return AllocParams(int(kind), float(price_m), float(margin_m), _NO_SA if sa is None else sa)


# ---------------------------------------------------------------------------- Eq. 4


@njit(cache=True)
def eq4_cost(p, idx, geometry, leader_p):
    """The Eq. 4 cost matrix ``d_ij = |p_i - (centre + c_j)|`` of the vehicles ``idx``.

    Bit for bit :func:`dpafsa.allocation.cost.swarm_cost` (and ``cost_matrix`` of
    ``p[idx]``).  ``p`` (N, 3) float64 positions [m]; ``idx`` (K,) int64 the
    vehicles allocated; ``geometry`` :class:`Eq4Geometry`; ``leader_p`` (3,)
    virtual leader position [m] (read only with ``use_leader``).

    Returns ``ok`` (False: a selected position is not finite, or K = 0 with the
    centroid, which has no centre then), ``cost`` (K, S) [m] and ``desired``
    (S, 3) slot positions [m].
    """
    s = geometry.slots.shape[0]
    cost = np.empty((idx.shape[0], s))
    desired = np.empty((s, 3))
    if idx.shape[0] == 0 and not geometry.use_leader:
        desired[:] = np.nan
        return False, cost, desired
    centre = np.empty(3)
    if geometry.use_leader:
        centre[:] = leader_p
    else:
        centre[:] = np.nan  # the kernel's marker for the centroid
    ok = _cost_kernel(p, idx, geometry.slots, centre, geometry.planar, cost, desired)
    return ok, cost, desired


@njit(cache=True)
def previous_of(slot_of, idx, has_allocated):
    """The warm start the controller passes: ``slot_of[idx]`` if allocated and all >= 0.

    As ``AllocationMemory._allocate``: ``slot_of`` (N,) int64 of every vehicle
    (-1 none), ``idx`` (K,) the vehicles allocated now.
    """
    prev = np.empty(idx.shape[0], dtype=np.int64)
    given = has_allocated
    for a in range(idx.shape[0]):
        prev[a] = slot_of[idx[a]]
        if prev[a] < 0:
            given = False
    return Previous(prev, given)


# ---------------------------------------------------------------------------- glue


@njit(cache=True)
def assignment_cost(cost, slot_of):
    """``registry.assignment_cost``: ``cost[arange(N), slot_of].sum()``, NumPy's pairwise order.

    ``cost`` (N, S) float64; ``slot_of`` (N,) int64 in [0, S) (not checked).
    """
    n = slot_of.shape[0]
    buf = np.empty(n)
    for i in range(n):
        buf[i] = cost[i, slot_of[i]]
    return pairwise_sum(buf, 0, n)


@njit(cache=True)
def optimal_cost(cost):
    """``(ok, J*)``: the optimum of the linear assignment on ``cost``, as SciPy reports it.

    ``J* = float(cost[linear_sum_assignment(cost)].sum())`` bit for bit (the
    same pairs, :func:`~dpafsa.allocation._lsap.lsap`, summed in NumPy's
    pairwise order); ``ok`` False (``J*`` 0.0) where SciPy raises ValueError
    (a NaN or ``-inf`` entry, or no finite complete assignment).  ``cost``
    (nr, nc) float64, any shape.
    """
    status, rows, cols = lsap(cost)
    k = rows.shape[0]
    buf = np.empty(k)
    for a in range(k):
        buf[a] = cost[rows[a], cols[a]]
    return status == LSAP_OK, pairwise_sum(buf, 0, k)


@njit(cache=True)
def _check(cost, previous):
    """``registry.check_cost`` as a status."""
    n, s = cost.shape
    if n > s:
        return EVENT_TOO_MANY_VEHICLES
    for i in range(n):
        for j in range(s):
            if not np.isfinite(cost[i, j]):
                return EVENT_BAD_COST
    if previous.given:
        if previous.slot_of.shape[0] != n:
            return EVENT_BAD_PREVIOUS
        used = np.zeros(s, dtype=np.bool_)
        for i in range(n):
            p = previous.slot_of[i]
            if p < 0 or p >= s or used[p]:
                return EVENT_BAD_PREVIOUS
            used[p] = True
    return EVENT_OK


@njit(cache=True)
def _stats(has_seed, seed, accepted, outer, t_final):
    return EventStats(
        has_seed, seed, accepted, outer, t_final, False, np.nan, np.nan, np.nan, -1, False
    )


@njit(cache=True)
def _with_decision(st, penalised, keep_cost, improvement, switched, kept):
    return EventStats(
        st.has_seed, st.seed, st.accepted, st.outer_steps, st.t_final, True, penalised,
        keep_cost, improvement, switched, kept,
    )  # fmt: skip


@njit(cache=True)
def _solve(cost):
    """``consistent._solve_lsap`` / Hungarian: the slot of each vehicle (N <= S)."""
    status, rows, cols = lsap(cost)
    slot_of = np.empty(cost.shape[0], dtype=np.int64)
    if status != LSAP_OK:  # unreachable for a finite matrix with N <= S
        slot_of[:] = -1
        return slot_of
    for a in range(rows.shape[0]):
        slot_of[rows[a]] = cols[a]
    return slot_of


@njit(cache=True)
def _anneal(cost, previous, rng_state, sa):
    """``SimulatedAnnealingAllocator.allocate`` (Eq. 5) after validation: one raw draw.

    Returns (slot_of, e_best, n_evals, stats).
    """
    n, s = cost.shape
    seed = random_raw(rng_state)
    if 1 <= n <= s <= SMALL_MAX_SLOTS and s >= 2:
        table = sa.tables[sa.table_start[n] : sa.table_start[n + 1]]
        _, best, e_best, accepted, outer, t_last = anneal_small(
            cost, previous.slot_of, previous.given, sa.t_initial, sa.cooling,
            sa.inner_iterations, sa.t_min, sa.thr1, sa.thr2, seed, table, sa.certify,
        )  # fmt: skip
    else:
        # warm start: previous, then the free slots ascending (annealing._initial_permutation)
        perm = np.empty(s, dtype=np.int64)
        if previous.given:
            used = np.zeros(s, dtype=np.bool_)
            for k in range(n):
                perm[k] = previous.slot_of[k]
                used[perm[k]] = True
            k = n
            for j in range(s):
                if not used[j]:
                    perm[k] = j
                    k += 1
        else:
            for j in range(s):
                perm[j] = j
        if n == 0 or s == 1:
            best, accepted, outer, t_last = perm[:n].copy(), 0, 0, sa.t_initial
            e_best = energy(cost, perm, n)
        else:
            best, e_best, accepted, outer, t_last = anneal_kernel(
                cost, perm, n, sa.t_initial, sa.cooling, sa.inner_iterations, sa.t_min,
                sa.c_swap, sa.c_reversal, seed,
            )  # fmt: skip
    return best, e_best, outer * sa.inner_iterations, _stats(True, seed, accepted, outer, t_last)


@njit(cache=True)
def _switching_matrix(cost, previous, price_m):
    """``consistent.switching_cost_matrix``: ``cost + price_m`` except at each previous slot."""
    aug = cost + price_m
    for i in range(cost.shape[0]):
        aug[i, previous[i]] = cost[i, previous[i]]
    return aug


@njit(cache=True)
def _decide(cost, candidate, previous, price_m, margin_m, st):
    """``SwitchingCost.decide``: keep ``previous`` unless ``candidate`` beats it by > margin."""
    keep = assignment_cost(cost, previous)
    base = assignment_cost(cost, candidate)
    n_sw = 0
    for i in range(previous.shape[0]):
        n_sw += candidate[i] != previous[i]
    pen = base + (price_m * n_sw if n_sw else 0.0)
    improvement = keep - pen
    take = improvement > margin_m and n_sw > 0
    chosen = candidate.copy() if take else previous.copy()
    switched = n_sw if take else 0
    return chosen, _with_decision(st, pen, keep, improvement, switched, not take)


@njit(cache=True)
def allocate_event(cost, previous, rng_state, params):
    """One allocation event of a built-in allocator on the Eq. 4 matrix.

    Parameters
    ----------
    cost : (N, S) float64, C-contiguous
        Eq. 4 cost [m] (:func:`eq4_cost`).
    previous : Previous
        Warm start (``given=False``: none, the first allocation).
    rng_state : (6,) uint64
        The run's PCG64 state (:func:`dpafsa.allocation.pcg64.export_state`),
        advanced in place by exactly the draws the Python allocator makes:
        one ``random_raw`` for sa and sa-penalised (an ``integers(0, 2**63 - 1)``
        for sa-penalised with an infinite price and a warm start), none otherwise.
    params : AllocParams

    Returns
    -------
    EventResult
        As the Python allocator's Assignment; ``status != EVENT_OK`` where it
        raises (``slot_of`` then all -1, nothing drawn).
    """
    n, s = cost.shape
    status = _check(cost, previous)
    st = _stats(False, np.uint64(0), 0, 0, np.nan)
    if status != EVENT_OK:
        return EventResult(status, np.full(n, -1, dtype=np.int64), np.nan, 0, st)
    kind = params.kind
    prev = previous.slot_of
    if kind == ALLOC_STATIC:
        slot_of = prev.copy() if previous.given else np.arange(n)
        return EventResult(EVENT_OK, slot_of, assignment_cost(cost, slot_of), 0, st)
    if kind == ALLOC_HUNGARIAN or (kind == ALLOC_CONSISTENT and not previous.given):
        slot_of = _solve(cost)
        return EventResult(EVENT_OK, slot_of, assignment_cost(cost, slot_of), 1, st)
    if kind == ALLOC_CONSISTENT:
        if np.isinf(params.price_m):
            candidate = prev
        else:
            candidate = _solve(_switching_matrix(cost, prev, params.price_m))
        slot_of, st = _decide(cost, candidate, prev, params.price_m, params.margin_m, st)
        return EventResult(EVENT_OK, slot_of, assignment_cost(cost, slot_of), 1, st)
    if kind == ALLOC_SA:
        slot_of, e_best, n_evals, st = _anneal(cost, previous, rng_state, params.sa)
        return EventResult(EVENT_OK, slot_of, e_best, n_evals, st)
    # ALLOC_SA_PENALISED
    if not previous.given:
        slot_of, _, n_evals, st = _anneal(cost, previous, rng_state, params.sa)
        return EventResult(EVENT_OK, slot_of, assignment_cost(cost, slot_of), n_evals, st)
    if np.isinf(params.price_m):
        # nothing can beat previous; one draw all the same (the Python allocator's seed)
        seed = np.uint64(integers_int64(rng_state, 0, 2**63 - 1))
        st = _stats(True, seed, -1, -1, np.nan)
        slot_of, st = _decide(cost, prev, prev, params.price_m, params.margin_m, st)
        return EventResult(EVENT_OK, slot_of, assignment_cost(cost, slot_of), 0, st)
    aug = _switching_matrix(cost, prev, params.price_m)
    candidate, _, n_evals, st = _anneal(aug, previous, rng_state, params.sa)
    slot_of, st = _decide(cost, candidate, prev, params.price_m, params.margin_m, st)
    return EventResult(EVENT_OK, slot_of, assignment_cost(cost, slot_of), n_evals, st)
