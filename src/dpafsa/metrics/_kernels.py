"""Compiled kernels behind :mod:`dpafsa.metrics` (private).

Separation (:mod:`~dpafsa.metrics.safety`): per sample, the smallest UAV-UAV
centre distance and the smallest UAV-obstacle surface distance over alive
vehicles, and the number of contacts, without the (T, N, N) or (T*N, M) work
arrays of the NumPy paths.  Distances are computed with the same operations
as those paths (``np.linalg.norm`` sums x, y, z in order; the obstacle SDFs
are :func:`dpafsa.numerics.geometry.sdf_one`), and minima and counts do not depend on the
order, so both give the same numbers bit for bit.

The per-vehicle formation error and E(t) (:mod:`~dpafsa.metrics.formation`),
the per-UAV switches, path lengths and efforts (:mod:`~dpafsa.metrics.run`) and
the allocation regret's loop (:mod:`~dpafsa.metrics.consistency`), with the
numbers of the NumPy / SciPy code they replace.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dpafsa.allocation.event_kernels import Eq4Geometry, assignment_cost, eq4_cost, optimal_cost
from dpafsa.numerics.geometry import sdf_one
from dpafsa.numerics.summation import pairwise_sum


@njit(cache=True)
def pair_separation(p, alive, contact_m, min_m, contacts):
    """Fill ``min_m`` (T,) and ``contacts`` (T,) from positions (T, N, 3) and alive (T, N)."""
    n_t, n = p.shape[0], p.shape[1]
    for k in range(n_t):
        best = np.inf
        hits = 0
        for i in range(n):
            if not alive[k, i]:
                continue
            for j in range(i + 1, n):
                if not alive[k, j]:
                    continue
                dx = p[k, i, 0] - p[k, j, 0]
                dy = p[k, i, 1] - p[k, j, 1]
                dz = p[k, i, 2] - p[k, j, 2]
                d = math.sqrt((dx * dx + dy * dy) + dz * dz)
                if d < best or d != d:
                    best = d
                if d < contact_m:
                    hits += 1
        min_m[k] = best
        contacts[k] = hits


#: Relative margin on the Lipschitz bound of :func:`obstacle_separation` (rounding of the
#: SDFs and of the accumulated step lengths is ~1e-13 of the coordinates; 1e-8 is ample).
_BOUND_TOL = 1e-8


@njit(cache=True)
def obstacle_separation(p, alive, geom, ms, mc, contact_m, min_m, contacts):
    """Per-sample minimum signed obstacle distance over alive UAVs, and contacts.

    Exactly the minimum and the count over every (alive UAV, obstacle) pair,
    but a pair is evaluated only when it can matter: an SDF is 1-Lipschitz
    (spheres, boxes, capped cylinders), so ``d`` of a pair is at least its last
    evaluated value minus the path the UAV flew since (``slack``, less a
    margin); a pair whose bound is above both the sample's minimum so far and
    ``contact_m`` is neither the minimum nor a contact.  The previous sample's
    nearest pair is evaluated first for a tight minimum.  NaN (positions or
    geometry) defeats every bound, so such pairs are always evaluated.
    """
    n_t, n = p.shape[0], p.shape[1]
    n_obs = geom.shape[0]
    g_scale = 1.0
    for m in range(n_obs):
        for c in range(geom.shape[1]):
            if abs(geom[m, c]) > g_scale:
                g_scale = abs(geom[m, c])
    slack = np.full((n, n_obs), -np.inf)
    bi, bm = -1, -1
    for k in range(n_t):
        if k > 0:
            for i in range(n):
                dx = p[k, i, 0] - p[k - 1, i, 0]
                dy = p[k, i, 1] - p[k - 1, i, 1]
                dz = p[k, i, 2] - p[k - 1, i, 2]
                step = math.sqrt((dx * dx + dy * dy) + dz * dz)
                for m in range(n_obs):
                    slack[i, m] -= step
        best = np.inf
        hits = 0
        seed_i, seed_m = -1, -1
        if bi >= 0 and alive[k, bi]:
            seed_i, seed_m = bi, bm
            d = sdf_one(p[k, bi, 0], p[k, bi, 1], p[k, bi, 2], geom, bm, ms, mc)[0]
            slack[bi, bm] = d
            best = d
            if d < contact_m:
                hits += 1
        for i in range(n):
            if not alive[k, i]:
                continue
            px, py, pz = p[k, i, 0], p[k, i, 1], p[k, i, 2]
            tol = _BOUND_TOL * (1.0 + abs(px) + abs(py) + abs(pz) + g_scale)
            for m in range(n_obs):
                if i == seed_i and m == seed_m:
                    continue
                lb = slack[i, m] - tol * (1.0 + abs(slack[i, m]))
                if lb > best and lb > contact_m:
                    continue  # d >= lb: neither the minimum nor a contact
                d = sdf_one(px, py, pz, geom, m, ms, mc)[0]
                slack[i, m] = d
                if d < best or d != d:
                    best = d
                    bi, bm = i, m
                if d < contact_m:
                    hits += 1
        min_m[k] = best
        contacts[k] = hits


REGRET_OK, REGRET_TOO_MANY, REGRET_BAD_CENTRE, REGRET_BAD_P, REGRET_BAD_COST = range(5)
"""Status of :func:`regret_samples`: done; more than ``max_vehicles`` alive at an
evaluated sample (the regret is None); where the Python loop raises
ValueError: ``centre`` neither centroid nor leader, or a position not finite
(``swarm_cost``), or a cost SciPy's ``linear_sum_assignment`` rejects."""


@njit(cache=True)
def regret_samples(
    p, alive, slot_of, leader_p, slots, ks, epoch, set_first, set_count, centre_kind, planar,
    max_vehicles, out,
):  # fmt: skip
    """Regret of the assignment in force at the samples ``ks`` into ``out``: ``(status, n)``.

    The loop of :func:`dpafsa.metrics.consistency.allocation_regret` with its
    numbers: Eq. 4 by ``eq4_cost`` (``swarm_cost`` bit for bit), the optimum by
    ``optimal_cost`` (SciPy's pairs), both sums in NumPy's order.  ``p`` (T, N, 3)
    float64; ``alive`` (T, N) bool; ``slot_of`` (T, N) int64; ``leader_p``
    (T, 3); ``slots`` (S, 3) all slot sets; ``ks`` (K,) sample indices;
    ``epoch`` (T,) set in force; ``set_first``, ``set_count`` (E,) each set's
    slots; ``centre_kind`` 0 centroid, 1 leader, else invalid; ``out`` (K,).
    Stops at the first sample with a status other than ``REGRET_OK``.
    """
    n_out = 0
    for a in range(ks.shape[0]):
        k = ks[a]
        idx = np.flatnonzero(alive[k])
        if idx.shape[0] == 0:
            continue
        if idx.shape[0] > max_vehicles:
            return REGRET_TOO_MANY, n_out
        e = epoch[k]
        first, count = set_first[e], set_count[e]
        local = np.empty(idx.shape[0], dtype=np.int64)
        inside = True
        for b in range(idx.shape[0]):
            local[b] = slot_of[k, idx[b]] - first
            if local[b] < 0 or local[b] >= count:
                inside = False
        if not inside:
            continue  # the sample of a change of slot set, before the new allocation
        if centre_kind != 0 and centre_kind != 1:
            return REGRET_BAD_CENTRE, n_out
        geometry = Eq4Geometry(
            np.ascontiguousarray(slots[first : first + count]), centre_kind == 1, planar
        )
        ok, cost, _ = eq4_cost(p[k], idx, geometry, leader_p[k])
        if not ok:
            return REGRET_BAD_P, n_out
        chosen = assignment_cost(cost, local)
        solved, best = optimal_cost(cost)
        if not solved:
            return REGRET_BAD_COST, n_out
        d = chosen - best
        out[n_out] = d if d > 0.0 else 0.0  # max(0.0, d)
        n_out += 1
    return REGRET_OK, n_out


@njit(cache=True)
def slot_errors(p, leader_p, slots, slot_of, alive, e):
    """Fill ``e`` (T, N) with ``|p_i - (leader_p + slots[slot_of_i])|``, NaN without a slot.

    ``np.linalg.norm(slot_error_vectors(...), axis=2)`` bit for bit (the desired
    position first, then the difference, then ``(x^2 + y^2) + z^2`` as NumPy
    reduces three components) without its (T, N, 3) work arrays.  ``p``
    (T, N, 3), ``leader_p`` (T, 3), ``slots`` (S, 3) float64; ``slot_of``
    (T, N) int64; ``alive`` (T, N) bool.
    """
    for k in range(p.shape[0]):
        for i in range(p.shape[1]):
            s = slot_of[k, i]
            if not alive[k, i] or s < 0:
                e[k, i] = np.nan
                continue
            dx = p[k, i, 0] - (leader_p[k, 0] + slots[s, 0])
            dy = p[k, i, 1] - (leader_p[k, 1] + slots[s, 1])
            dz = p[k, i, 2] - (leader_p[k, 2] + slots[s, 2])
            e[k, i] = math.sqrt((dx * dx + dy * dy) + dz * dz)


@njit(cache=True)
def formation_errors(p, leader_p, slots, slot_of, alive, e, big_e):
    """:func:`slot_errors` into ``e`` (T, N) and ``formation.rms_error(e)`` into ``big_e``
    (T,) in one pass, bit for bit.

    E(t) = ``sqrt(sum / n_ok)`` over the non-NaN errors of the sample, the sum of
    ``where(ok, e * e, 0.0)`` along the vehicles in NumPy's pairwise order
    (``numerics.summation.pairwise_sum``); NaN where no vehicle has an error.
    """
    n = p.shape[1]
    sq = np.empty(n)
    for k in range(p.shape[0]):
        n_ok = 0
        for i in range(n):
            s = slot_of[k, i]
            if not alive[k, i] or s < 0:
                e[k, i] = np.nan
                sq[i] = 0.0
                continue
            dx = p[k, i, 0] - (leader_p[k, 0] + slots[s, 0])
            dy = p[k, i, 1] - (leader_p[k, 1] + slots[s, 1])
            dz = p[k, i, 2] - (leader_p[k, 2] + slots[s, 2])
            d = math.sqrt((dx * dx + dy * dy) + dz * dz)
            e[k, i] = d
            if d == d:
                sq[i] = d * d
                n_ok += 1
            else:
                sq[i] = 0.0
        big_e[k] = np.nan if n_ok == 0 else math.sqrt(pairwise_sum(sq, 0, n) / n_ok)


@njit(cache=True)
def per_uav_sums(t, p, u, alive, slot_of, switches, path, effort):
    """Per-UAV switches (N,) int64, path length (N,) [m] and effort (N,) [m^2/s^3] of
    :func:`dpafsa.metrics.compute_metrics`, in one pass, bit for bit.

    The NumPy they replace: ``both = alive[1:] & alive[:-1]``; switches
    ``count_nonzero(both & (slot_of[1:] != slot_of[:-1]), axis=0)``; path
    ``where(both, norm(diff(p, axis=0), axis=2), 0).sum(axis=0)``; effort
    ``where(alive, sum(u**2, axis=2) * dt[:, None], 0).sum(axis=0)`` with ``dt`` the
    sample spacing, its last step repeated (0 for one sample).  NumPy sums the
    three components in order and reduces the (non-contiguous) time axis
    sequentially from 0, as here; with one vehicle that axis is contiguous and
    NumPy sums it pairwise, as here then (``numerics.summation.pairwise_sum``).
    ``t`` (T,), ``p``, ``u`` (T, N, 3) float64; ``alive`` (T, N) bool;
    ``slot_of`` (T, N) int64.
    """
    n_t, n = p.shape[0], p.shape[1]
    for i in range(n):
        switches[i] = 0
        path[i] = 0.0
        effort[i] = 0.0
    one = n == 1  # the terms are kept and summed pairwise at the end
    path_terms = np.empty(max(n_t - 1, 0) if one else 0)
    effort_terms = np.empty(n_t if one else 0)
    for k in range(n_t):
        if k + 1 < n_t:
            dt = t[k + 1] - t[k]
        elif n_t > 1:
            dt = t[k] - t[k - 1]
        else:
            dt = 0.0
        for i in range(n):
            ux, uy, uz = u[k, i, 0], u[k, i, 1], u[k, i, 2]
            term = ((ux * ux + uy * uy) + uz * uz) * dt
            if one:
                effort_terms[k] = term if alive[k, i] else 0.0
            else:
                effort[i] += term if alive[k, i] else 0.0
            if k + 1 == n_t:
                continue
            both = alive[k + 1, i] and alive[k, i]
            if both and slot_of[k + 1, i] != slot_of[k, i]:
                switches[i] += 1
            dx = p[k + 1, i, 0] - p[k, i, 0]
            dy = p[k + 1, i, 1] - p[k, i, 1]
            dz = p[k + 1, i, 2] - p[k, i, 2]
            step = math.sqrt((dx * dx + dy * dy) + dz * dz)
            if one:
                path_terms[k] = step if both else 0.0
            else:
                path[i] += step if both else 0.0
    if one:
        path[0] = pairwise_sum(path_terms, 0, path_terms.shape[0])
        effort[0] = pairwise_sum(effort_terms, 0, n_t)
