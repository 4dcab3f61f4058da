"""Compiled kernels of the sparse exact assignment solver (see sparse_assignment.py).

Notation (min-cost LSAP with N rows = vehicles <= S columns = slots):
dual feasibility ``u[i] + v[j] <= w[e]`` on every edge e = (i, j) of the
candidate graph (CSR ``indptr``, ``col``, ``w``), matched edges tight
(``u[i] + v[j] = w[e]``), and, when N < S, every unmatched column at the
largest price (``v[j] = 0 >= v[k]`` for all k).  ``row_match[i]`` is the
column of row i (-1 free), ``col_match[j]`` the row of column j (-1 free).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit


class Edges(NamedTuple):
    """Edges of a candidate graph: ``rows``, ``cols`` (E,) int64 and ``costs`` (E,) [m]."""

    rows: np.ndarray
    cols: np.ndarray
    costs: np.ndarray


class Switching(NamedTuple):
    """The switching adjustment of the weights: ``prev`` (N,) int64 each row's previous
    column (-1 none) and ``lam`` (N,) its price for leaving it [m]."""

    prev: np.ndarray
    lam: np.ndarray


class Csr(NamedTuple):
    """A CSR candidate graph: ``indptr`` (N+1,); per edge ``col``, ``c`` (cost), ``w``
    (switching-adjusted weight), ``erow`` (row); ``sorted_keys`` (``row * s + col``,
    ascending), each (E,)."""

    indptr: np.ndarray
    col: np.ndarray
    c: np.ndarray
    w: np.ndarray
    erow: np.ndarray
    sorted_keys: np.ndarray


@njit(cache=True)
def _heap_push(hk, hv, size, key, val):
    """Push ``(key, val)`` onto the binary min-heap ``hk``/``hv`` of ``size`` items."""
    i = size
    hk[i] = key
    hv[i] = val
    while i > 0:
        p = (i - 1) >> 1
        if hk[p] < hk[i] or (hk[p] == hk[i] and hv[p] <= hv[i]):
            break
        hk[p], hk[i] = hk[i], hk[p]
        hv[p], hv[i] = hv[i], hv[p]
        i = p
    return size + 1


@njit(cache=True)
def _heap_pop(hk, hv, size):
    """Pop the smallest ``(key, val)`` (ties: smaller val); return it and the new size."""
    key = hk[0]
    val = hv[0]
    size -= 1
    if size > 0:
        hk[0] = hk[size]
        hv[0] = hv[size]
        i = 0
        while True:
            a = 2 * i + 1
            if a >= size:
                break
            b = a + 1
            m = a
            if b < size and (hk[b] < hk[a] or (hk[b] == hk[a] and hv[b] < hv[a])):
                m = b
            if hk[i] < hk[m] or (hk[i] == hk[m] and hv[i] <= hv[m]):
                break
            hk[m], hk[i] = hk[i], hk[m]
            hv[m], hv[i] = hv[i], hv[m]
            i = m
    return key, val, size


@njit(cache=True)
def reverse_adjacency(indptr, col, n_cols):
    """Column-major view of the CSR graph: ``rev_ptr`` (S+1,), ``rev_edge`` (E,), ``erow`` (E,)."""
    n = indptr.shape[0] - 1
    n_edges = col.shape[0]
    erow = np.empty(n_edges, np.int64)
    counts = np.zeros(n_cols + 1, np.int64)
    for i in range(n):
        for e in range(indptr[i], indptr[i + 1]):
            erow[e] = i
            counts[col[e] + 1] += 1
    rev_ptr = np.cumsum(counts)
    fill = rev_ptr[:-1].copy()
    rev_edge = np.empty(n_edges, np.int64)
    for e in range(n_edges):
        j = col[e]
        rev_edge[fill[j]] = e
        fill[j] += 1
    return rev_ptr, rev_edge, erow


@njit(cache=True)
def init_match(indptr, col, w, v, prev, u, row_match, col_match):
    """Row duals ``u[i] = min_e (w[e] - v[col[e]])`` and a greedy tight partial matching.

    Exact ties prefer ``prev[i]`` (the previous slot), then the lower column.
    Rows whose best column is their previous slot claim first, so a warm
    start keeps as many vehicles in place as the prices allow.
    """
    n = u.shape[0]
    best_col = np.full(n, -1, np.int64)
    for i in range(n):
        best = np.inf
        arg = -1
        for e in range(indptr[i], indptr[i + 1]):
            j = col[e]
            r = w[e] - v[j]
            if r < best or (r == best and j == prev[i]):
                best = r
                arg = j
        u[i] = best
        best_col[i] = arg
    for phase in range(2):
        for i in range(n):
            j = best_col[i]
            if row_match[i] >= 0 or j < 0 or col_match[j] >= 0:
                continue
            if phase == 0 and j != prev[i]:
                continue
            row_match[i] = j
            col_match[j] = i


@njit(cache=True)
def seed_match(indptr, col, w, v, seed, u, row_match, col_match):
    """Duals and a full matching from a seed assignment (an auction's), made tight.

    ``u[i] = min_e (w[e] - v[col[e]])``; an eps-optimal seed edge has reduced
    cost ``w - v - u[i]`` in [0, eps], and its column's price is raised by
    that gap, so it is tight.  A raise can make another row's edge into that
    column infeasible: the caller runs :func:`repair` over all rows next,
    which unmatches such rows (few: only those within eps of the column).
    Rows whose seed slot is not among their edges stay unmatched.
    """
    n = u.shape[0]
    for i in range(n):
        best = np.inf
        for e in range(indptr[i], indptr[i + 1]):
            best = min(best, w[e] - v[col[e]])
        u[i] = best
    for i in range(n):
        j = seed[i]
        for e in range(indptr[i], indptr[i + 1]):
            if col[e] == j and col_match[j] < 0:
                v[j] = w[e] - u[i]
                row_match[i] = j
                col_match[j] = i
                break


@njit(cache=True)
def repair(indptr, col, w, rev_ptr, rev_edge, erow, u, v, row_match, col_match, check_rows, rect):
    """Restore the invariants after prices were set from outside or edges were added.

    Rows in ``check_rows`` with an infeasible edge (``w - u - v < 0``) are
    unmatched and get ``u = min_e (w - v)``.  If ``rect`` (N < S), every
    unmatched column with a price below 0 is raised to 0 (a column left free
    at the end must have the largest price); a raise that makes an edge into
    that column infeasible unmatches its row in turn (a cascade that stops
    because every column is raised at most once).  Returns the number of rows
    unmatched.
    """
    n = u.shape[0]
    s = v.shape[0]
    stack = np.empty(s + n + 1, np.int64)
    top = 0
    n_unmatched = 0
    for t in range(check_rows.shape[0]):
        i = check_rows[t]
        bad = False
        for e in range(indptr[i], indptr[i + 1]):
            if w[e] - u[i] - v[col[e]] < 0.0:
                bad = True
                break
        if not bad:
            continue
        m = row_match[i]
        if m >= 0:
            row_match[i] = -1
            col_match[m] = -1
            n_unmatched += 1
        best = np.inf
        for e in range(indptr[i], indptr[i + 1]):
            r = w[e] - v[col[e]]
            if r < best:
                best = r
        u[i] = best
    if not rect:
        return n_unmatched
    for j in range(s):
        if col_match[j] < 0 and v[j] < 0.0:
            stack[top] = j
            top += 1
    while top > 0:
        top -= 1
        j = stack[top]
        if col_match[j] >= 0 or v[j] >= 0.0:
            continue
        v[j] = 0.0
        for t in range(rev_ptr[j], rev_ptr[j + 1]):
            e = rev_edge[t]
            k = erow[e]
            r = w[e] - u[k] - v[j]
            if r < 0.0:
                m = row_match[k]
                if m >= 0:
                    row_match[k] = -1
                    col_match[m] = -1
                    n_unmatched += 1
                    if top >= stack.shape[0]:
                        # cannot happen (each column is pushed when its row is unmatched,
                        # at most n times, plus the s initial pushes); guard anyway
                        return -1
                    stack[top] = m
                    top += 1
                u[k] = w[e] - v[j]
    return n_unmatched


@njit(cache=True)
def augment_all(indptr, col, w, u, v, row_match, col_match, grow):
    """Match every free row by a shortest augmenting path (Dijkstra on reduced costs).

    The Jonker-Volgenant / successive-shortest-path step: from free row i0,
    Dijkstra over alternating paths (forward edges cost ``w - u - v >= 0``,
    matched edges 0) stops at the first free column j*; the duals of the
    scanned tree move by ``delta - d`` so the path becomes tight and every
    edge stays feasible, then the path is flipped.  Free columns are never
    repriced.  A row whose tree reaches no free column is skipped and it and
    every row of its tree are flagged in ``grow`` (the candidate graph needs
    more edges there).  Returns ``(augmentations, failures)``.
    """
    n = u.shape[0]
    s = v.shape[0]
    dist = np.full(s, np.inf)
    pred = np.full(s, -1, np.int64)
    done = np.zeros(s, np.bool_)
    touched = np.empty(s, np.int64)
    scanned = np.empty(s, np.int64)
    cap = col.shape[0] + 1
    hk = np.empty(cap, np.float64)
    hv = np.empty(cap, np.int64)
    n_aug = 0
    n_fail = 0
    for i0 in range(n):
        if row_match[i0] >= 0:
            continue
        nt = 0
        ns = 0
        size = 0
        ui = u[i0]
        for e in range(indptr[i0], indptr[i0 + 1]):
            j = col[e]
            r = w[e] - ui - v[j]
            if r < 0.0:
                r = 0.0
            if r < dist[j]:
                if dist[j] == np.inf:
                    touched[nt] = j
                    nt += 1
                dist[j] = r
                pred[j] = i0
                size = _heap_push(hk, hv, size, r, j)
        jstar = -1
        delta = 0.0
        while size > 0:
            dj, j, size = _heap_pop(hk, hv, size)
            if done[j] or dj > dist[j]:
                continue
            done[j] = True
            scanned[ns] = j
            ns += 1
            i = col_match[j]
            if i < 0:
                jstar = j
                delta = dj
                break
            ui = u[i]
            for e in range(indptr[i], indptr[i + 1]):
                k = col[e]
                if done[k]:
                    continue
                r = w[e] - ui - v[k]
                if r < 0.0:
                    r = 0.0
                nd = dj + r
                if nd < dist[k]:
                    if dist[k] == np.inf:
                        touched[nt] = k
                        nt += 1
                    dist[k] = nd
                    pred[k] = i
                    if size >= cap:  # lazy heap holds at most one entry per relaxation
                        return n_aug, -1
                    size = _heap_push(hk, hv, size, nd, k)
        if jstar < 0:
            n_fail += 1
            grow[i0] = True
            for t in range(ns):
                grow[col_match[scanned[t]]] = True
        else:
            for t in range(ns):
                j = scanned[t]
                dj = dist[j]
                if dj < delta:
                    v[j] -= delta - dj
                    u[col_match[j]] += delta - dj
            u[i0] += delta
            j = jstar
            while True:
                i = pred[j]
                nxt = row_match[i]
                row_match[i] = j
                col_match[j] = i
                if i == i0:
                    break
                j = nxt
            n_aug += 1
        for t in range(nt):
            j = touched[t]
            dist[j] = np.inf
            pred[j] = -1
            done[j] = False
    return n_aug, n_fail


# ---------------------------------------------------------------- uniform grid over slots


def grid_build(y):
    """Cell list over the slot points ``y`` (S, d): about two points per cell.

    Returns ``(lo, h, nc, cell_start, cell_pts)``: the grid origin (d,), cell
    size [m], cells per dimension (d,) (1 along a flat dimension), the CSR
    start of every cell (C+1,) and the slots sorted by cell (S,).
    """
    s, d = y.shape
    lo = y.min(axis=0)
    ext = y.max(axis=0) - lo
    live = ext > 1e-12 * (1.0 + np.abs(lo))
    nd = int(live.sum())
    if nd == 0:
        h = 1.0
    else:
        h = float((np.prod(ext[live]) * 2.0 / s) ** (1.0 / nd))
        h = max(h, float(ext[live].max()) / max(1.0, (4.0 * s) ** (1.0 / nd)))
    nc = np.where(live, np.maximum(1, np.ceil(ext / h).astype(np.int64)), 1).astype(np.int64)
    cell = _cell_of(y, lo, h, nc)
    order = np.argsort(cell, kind="stable").astype(np.int64)
    counts = np.bincount(cell, minlength=int(np.prod(nc)))
    cell_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return lo.astype(np.float64), h, nc, cell_start, order


def _cell_of(p, lo, h, nc):
    idx = np.clip(np.floor((p - lo) / h).astype(np.int64), 0, nc - 1)
    flat = np.zeros(p.shape[0], np.int64)
    for a in range(p.shape[1]):
        flat = flat * nc[a] + idx[:, a]
    return flat


@njit(cache=True)
def _flat(ci, nc):
    f = 0
    for a in range(nc.shape[0]):
        f = f * nc[a] + ci[a]
    return f


@njit(cache=True)
def _scan_cell(q, y, cell_pts, a0, a1, k, best_d, best_j, cnt):
    """Insert the points of one cell into the sorted top-k list; return the new count."""
    d = q.shape[0]
    for t in range(a0, a1):
        j = cell_pts[t]
        s2 = 0.0
        for a in range(d):
            z = q[a] - y[j, a]
            s2 += z * z
        dist = np.sqrt(s2)
        if cnt == k and (dist > best_d[k - 1] or (dist == best_d[k - 1] and j > best_j[k - 1])):
            continue
        pos = cnt if cnt < k else k - 1
        while pos > 0 and (
            best_d[pos - 1] > dist or (best_d[pos - 1] == dist and best_j[pos - 1] > j)
        ):
            if pos < k:
                best_d[pos] = best_d[pos - 1]
                best_j[pos] = best_j[pos - 1]
            pos -= 1
        best_d[pos] = dist
        best_j[pos] = j
        if cnt < k:
            cnt += 1
    return cnt


@njit(cache=True)
def grid_knn(x, y, lo, h, nc, cell_start, cell_pts, k):
    """k nearest slots of every row of ``x`` (ring search over the cell list).

    Returns ``idx`` (N, k) int64 sorted by distance (ties: lower index) and
    ``kth`` (N,) the k-th distance: every slot not returned is at least that far.
    """
    n, d = x.shape
    idx = np.empty((n, k), np.int64)
    kth = np.empty(n)
    best_d = np.empty(k)
    best_j = np.empty(k, np.int64)
    c0 = np.empty(d, np.int64)
    ci = np.empty(d, np.int64)
    lo_c = np.empty(d, np.int64)
    hi_c = np.empty(d, np.int64)
    for i in range(n):
        q = x[i]
        for a in range(d):
            c = int(np.floor((q[a] - lo[a]) / h))
            c0[a] = min(max(c, 0), nc[a] - 1)
        cnt = 0
        m = 0
        while True:
            # visit the cells at Chebyshev index distance exactly m from c0
            for a in range(d):
                lo_c[a] = max(c0[a] - m, 0)
                hi_c[a] = min(c0[a] + m, nc[a] - 1)
                ci[a] = lo_c[a]
            while True:
                on_shell = False
                for a in range(d):
                    if ci[a] == c0[a] - m or ci[a] == c0[a] + m:
                        on_shell = True
                        break
                if on_shell or m == 0:
                    f = _flat(ci, nc)
                    cnt = _scan_cell(
                        q, y, cell_pts, cell_start[f], cell_start[f + 1], k, best_d, best_j, cnt
                    )
                a = d - 1
                while a >= 0:
                    ci[a] += 1
                    if ci[a] <= hi_c[a]:
                        break
                    ci[a] = lo_c[a]
                    a -= 1
                if a < 0:
                    break
            # lower bound on the distance of any cell not visited yet
            lb = np.inf
            for a in range(d):
                if c0[a] - m > 0:
                    lb = min(lb, max(q[a] - (lo[a] + (c0[a] - m) * h), 0.0))
                if c0[a] + m < nc[a] - 1:
                    lb = min(lb, max(lo[a] + (c0[a] + m + 1) * h - q[a], 0.0))
            if cnt == k and best_d[k - 1] <= lb:
                break
            if lb == np.inf:
                break
            m += 1
        for t in range(k):
            idx[i, t] = best_j[t]
        kth[i] = best_d[k - 1]
    return idx, kth


@njit(cache=True)
def grid_ball(x, rows, radius, y, lo, h, nc, cell_start, cell_pts):
    """Pairs (row, slot) with ``|x[row] - y[slot]| <= radius`` (one radius per row)."""
    d = x.shape[1]
    out_r = np.empty(16, np.int64)
    out_c = np.empty(16, np.int64)
    cnt = 0
    ci = np.empty(d, np.int64)
    lo_c = np.empty(d, np.int64)
    hi_c = np.empty(d, np.int64)
    for t in range(rows.shape[0]):
        i = rows[t]
        q = x[i]
        rad = radius[t]
        r2 = rad * rad
        empty = False
        for a in range(d):
            lo_c[a] = max(int(np.floor((q[a] - rad - lo[a]) / h)), 0)
            hi_c[a] = min(int(np.floor((q[a] + rad - lo[a]) / h)), nc[a] - 1)
            if lo_c[a] > hi_c[a]:
                empty = True
            ci[a] = lo_c[a]
        if empty:
            continue
        while True:
            f = _flat(ci, nc)
            for e in range(cell_start[f], cell_start[f + 1]):
                j = cell_pts[e]
                s2 = 0.0
                for a in range(d):
                    z = q[a] - y[j, a]
                    s2 += z * z
                if s2 <= r2:
                    if cnt == out_r.shape[0]:
                        nr = np.empty(2 * cnt, np.int64)
                        nc2 = np.empty(2 * cnt, np.int64)
                        nr[:cnt] = out_r
                        nc2[:cnt] = out_c
                        out_r = nr
                        out_c = nc2
                    out_r[cnt] = i
                    out_c[cnt] = j
                    cnt += 1
            a = d - 1
            while a >= 0:
                ci[a] += 1
                if ci[a] <= hi_c[a]:
                    break
                ci[a] = lo_c[a]
                a -= 1
            if a < 0:
                break
    return out_r[:cnt].copy(), out_c[:cnt].copy()


# ---------------------------------------------------------------- the CSR candidate graph


@njit(cache=True)
def _sort_segment(a, lo, hi):
    """Sort ``a[lo:hi]`` in place (insertion sort for the usual few entries)."""
    if hi - lo > 32:
        a[lo:hi].sort()
        return
    for b in range(lo + 1, hi):
        val = a[b]
        t = b
        while t > lo and a[t - 1] > val:
            a[t] = a[t - 1]
            t -= 1
        a[t] = val


@njit(cache=True, inline="always")
def _weight(cost, i, j, prev, lam):
    """The switching-adjusted weight of edge (i, j): ``cost + lam[i] * [j != prev[i]]``."""
    return cost + lam[i] * (1.0 if j != prev[i] else 0.0)


@njit(cache=True)
def _row_ptr(rows, n):
    """CSR row pointer (N+1,) of the edges' ``rows`` (edges per row, cumulated)."""
    ptr = np.zeros(n + 1, np.int64)
    for t in range(rows.shape[0]):
        ptr[rows[t] + 1] += 1
    for i in range(n):
        ptr[i + 1] += ptr[i]
    return ptr


@njit(cache=True)
def _edge_arrays(e_n):
    """The per-edge arrays of a candidate graph of ``e_n`` edges: column, cost, weight, row."""
    return np.empty(e_n, np.int64), np.empty(e_n), np.empty(e_n), np.empty(e_n, np.int64)


@njit(cache=True)
def csr_build(n, s, edges, switching):
    """:class:`Csr` graph of ``edges`` (:class:`Edges`) over N rows and ``s`` columns,
    weighted by ``switching`` (:class:`Switching`): each row's edges in their given
    order (a stable sort by row, as ``np.argsort(rows, kind="stable")``).
    """
    rows, cols, costs = edges
    prev, lam = switching
    e_n = rows.shape[0]
    indptr = _row_ptr(rows, n)
    fill = indptr[:-1].copy()
    col, c, w, erow = _edge_arrays(e_n)
    for t in range(e_n):
        i = rows[t]
        e = fill[i]
        fill[i] += 1
        col[e] = cols[t]
        c[e] = costs[t]
        w[e] = _weight(costs[t], i, cols[t], prev, lam)
        erow[e] = i
    keys = np.empty(e_n, np.int64)
    for e in range(e_n):
        keys[e] = erow[e] * s + col[e]
    for i in range(n):
        _sort_segment(keys, indptr[i], indptr[i + 1])
    return Csr(indptr, col, c, w, erow, keys)


@njit(cache=True)
def csr_append(graph, s, edges, switching):
    """``graph`` (:class:`Csr`) with new ``edges`` (sorted by row, absent so far) after
    each row's old edges: what :func:`csr_build` gives for the old edges followed by
    the new ones."""
    indptr, col, c, w, sorted_keys = graph.indptr, graph.col, graph.c, graph.w, graph.sorted_keys
    rows, cols, costs = edges
    prev, lam = switching
    n = indptr.shape[0] - 1
    e_old = col.shape[0]
    e_add = rows.shape[0]
    e_n = e_old + e_add
    add_ptr = _row_ptr(rows, n)
    out_ptr = np.empty(n + 1, np.int64)
    for i in range(n + 1):
        out_ptr[i] = indptr[i] + add_ptr[i]
    col2, c2, w2, erow = _edge_arrays(e_n)
    for i in range(n):
        e = out_ptr[i]
        for a in range(indptr[i], indptr[i + 1]):
            col2[e] = col[a]
            c2[e] = c[a]
            w2[e] = w[a]
            erow[e] = i
            e += 1
        for t in range(add_ptr[i], add_ptr[i + 1]):
            col2[e] = cols[t]
            c2[e] = costs[t]
            w2[e] = _weight(costs[t], i, cols[t], prev, lam)
            erow[e] = i
            e += 1
    new_keys = np.empty(e_add, np.int64)
    for t in range(e_add):
        new_keys[t] = rows[t] * s + cols[t]
    new_keys.sort()
    keys = np.empty(e_n, np.int64)
    a = 0
    b = 0
    for e in range(e_n):
        if b >= e_add or (a < e_old and sorted_keys[a] <= new_keys[b]):
            keys[e] = sorted_keys[a]
            a += 1
        else:
            keys[e] = new_keys[b]
            b += 1
    return Csr(out_ptr, col2, c2, w2, erow, keys)
