"""Exact linear assignment in numba, the same answer as SciPy's ``linear_sum_assignment``.

A port of SciPy's ``scipy/optimize/rectangular_lsap/rectangular_lsap.cpp``
(Crouse's shortest augmenting path, a modified Jonker-Volgenant algorithm;
D. F. Crouse, "On implementing 2D rectangular assignment algorithms", IEEE
TAES 52(4), 2016), written anew in the same operation order so that it picks
the same optimum on ties: the free columns are scanned in reverse order, the
argmin prefers an unassigned column on equal path cost, and the dual updates
and the augmentation run in SciPy's order.  A tall matrix (more rows than
columns) is solved transposed and the pairs sorted by row, as SciPy does.

Where SciPy raises, the kernel returns a status instead (``LSAP_*``):
``LSAP_INVALID`` for a NaN or ``-inf`` entry ("matrix contains invalid
numeric entries") and ``LSAP_INFEASIBLE`` when ``+inf`` entries leave no
complete assignment ("cost matrix is infeasible"); the pairs are then empty.
Only ``maximize=False`` is ported (the allocators minimise Eq. 4).
"""

from __future__ import annotations

import numpy as np
from numba import njit

LSAP_OK, LSAP_INFEASIBLE, LSAP_INVALID = 0, 1, 2
"""Status of :func:`lsap`: solved; no finite complete assignment; NaN or -inf entry."""


@njit(cache=True)
def _augmenting_path(nc, cost, u, v, path, row4col, spc, i, sr, sc, remaining):
    """Shortest augmenting path from free row ``i``: (sink or -1 if none, its path cost)."""
    min_val = 0.0
    num_remaining = nc
    for it in range(nc):
        # reverse order: a constant cost matrix gives the identity (SciPy #11602)
        remaining[it] = nc - it - 1
    sr[:] = False
    sc[:] = False
    spc[:] = np.inf
    sink = -1
    while sink == -1:
        index = -1
        lowest = np.inf
        sr[i] = True
        for it in range(num_remaining):
            j = remaining[it]
            r = min_val + cost[i, j] - u[i] - v[j]
            if r < spc[j]:
                path[j] = i
                spc[j] = r
            # on a tie prefer a column that ends the path (integer costs)
            if spc[j] < lowest or (spc[j] == lowest and row4col[j] == -1):
                lowest = spc[j]
                index = it
        min_val = lowest
        if min_val == np.inf:
            return -1, min_val
        j = remaining[index]
        if row4col[j] == -1:
            sink = j
        else:
            i = row4col[j]
        sc[j] = True
        num_remaining -= 1
        remaining[index] = remaining[num_remaining]
    return sink, min_val


@njit(cache=True)
def _solve_wide(cost, col4row):
    """Solve a (nr, nc) problem with nr <= nc into ``col4row`` (nr,); return the status."""
    fw = np.zeros(cost.shape[0] + 2 * cost.shape[1])
    return _solve_wide_into(cost, col4row, fw)


@njit(cache=True)
def _solve_wide_into(cost, col4row, fw):
    """:func:`_solve_wide` with its float work array ``fw`` (u, v, path costs) given."""
    nr, nc = cost.shape
    for i in range(nr):
        for j in range(nc):
            x = cost[i, j]
            if x != x or x == -np.inf:
                return LSAP_INVALID
    # three work arrays instead of eight (allocation dominates at N ~ 8)
    u, v, spc = fw[:nr], fw[nr : nr + nc], fw[nr + nc :]
    iw = np.full(3 * nc, -1, dtype=np.int64)
    path, row4col, remaining = iw[:nc], iw[nc : 2 * nc], iw[2 * nc :]
    col4row[:] = -1
    bw = np.zeros(nr + nc, dtype=np.bool_)
    sr, sc = bw[:nr], bw[nr:]
    for cur in range(nr):
        sink, min_val = _augmenting_path(nc, cost, u, v, path, row4col, spc, cur, sr, sc, remaining)
        if sink < 0:
            return LSAP_INFEASIBLE
        u[cur] += min_val
        for i in range(nr):
            if sr[i] and i != cur:
                u[i] += min_val - spc[col4row[i]]
        for j in range(nc):
            if sc[j]:
                v[j] -= min_val - spc[j]
        j = sink
        while True:
            i = path[j]
            row4col[j] = i
            col4row[i], j = j, col4row[i]
            if i == cur:
                break
    return LSAP_OK


@njit(cache=True)
def lsap(cost):
    """Minimum-cost assignment of a (nr, nc) float64 matrix, as ``linear_sum_assignment``.

    Parameters
    ----------
    cost : (nr, nc) float64
        Any shape, including nr = 0 or nc = 0 and nr > nc.

    Returns
    -------
    status : int
        ``LSAP_OK``, ``LSAP_INFEASIBLE`` or ``LSAP_INVALID`` (module docstring).
    rows, cols : (min(nr, nc),) int64
        SciPy's ``(row_ind, col_ind)``: rows ascending; with status != OK both
        have length 0.
    """
    nr, nc = cost.shape
    k = min(nr, nc)
    empty = np.zeros(0, dtype=np.int64)
    if k == 0:
        return LSAP_OK, empty, empty
    rows = np.empty(k, dtype=np.int64)
    cols = np.empty(k, dtype=np.int64)
    if nc < nr:
        # transposed: columns become rows, then the pairs are sorted by (original) row
        col4row = np.empty(nc, dtype=np.int64)
        status = _solve_wide(np.ascontiguousarray(cost.T), col4row)
        if status != LSAP_OK:
            return status, empty, empty
        order = np.argsort(col4row)
        for a in range(k):
            rows[a] = col4row[order[a]]
            cols[a] = order[a]
        return LSAP_OK, rows, cols
    status = _solve_wide(cost, cols)
    if status != LSAP_OK:
        return status, empty, empty
    for a in range(k):
        rows[a] = a
    return LSAP_OK, rows, cols
