"""Compiled kernels over blocks of slots: the auction's bids and the certificate's scan.

:func:`slot_blocks` cuts the slots into blocks with bounding boxes and
:func:`slot_tree` into a k-d tree of boxes; ``dist(x, box)`` minus a box's top
(or plus its lowest) price bounds every slot in it, so the auction's bids
(``auction.py``) skip whole blocks and :func:`tree_violations` (the
certificate of ``sparse_assignment``) whole subtrees.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["box_dist", "slot_blocks", "slot_tree", "tree_violations"]


@njit(cache=True)
def slot_blocks(y, bs):
    """Slots cut into blocks of ~bs: x strips, then y within a strip.

    Returns ``perm`` (slot indices in block order), ``bstart`` (block b holds
    ``perm[bstart[b]:bstart[b + 1]]``) and the blocks' bounding boxes
    ``box_lo``, ``box_hi`` (n_blocks, d).  Used by the auction's bids:
    ``dist(x, box) + min price`` bounds a block.
    """
    s, d = y.shape
    n_blocks = max(1, (s + bs - 1) // bs)
    n_strips = max(1, int(math.sqrt(n_blocks)))
    order = np.argsort(y[:, 0], kind="mergesort")
    per_strip = (s + n_strips - 1) // n_strips
    perm = np.empty(s, np.int64)
    starts = np.empty(s + 1, np.int64)
    starts[0] = 0
    n_b = 0
    pos = 0
    ycol = 1 if d > 1 else 0
    for a in range(n_strips):
        lo = a * per_strip
        hi = min(s, lo + per_strip)
        if lo >= hi:
            break
        idx = order[lo:hi]
        strip = idx[np.argsort(y[idx, ycol], kind="mergesort")]
        m = hi - lo
        nbs = max(1, (m + bs - 1) // bs)
        per_b = (m + nbs - 1) // nbs
        for b in range(nbs):
            l2 = b * per_b
            h2 = min(m, l2 + per_b)
            if l2 >= h2:
                break
            for t in range(l2, h2):
                perm[pos] = strip[t]
                pos += 1
            n_b += 1
            starts[n_b] = pos
    bstart = starts[: n_b + 1].copy()
    box_lo = np.empty((n_b, d))
    box_hi = np.empty((n_b, d))
    for b in range(n_b):
        for k in range(d):
            box_lo[b, k] = np.inf
            box_hi[b, k] = -np.inf
        for t in range(bstart[b], bstart[b + 1]):
            for k in range(d):
                val = y[perm[t], k]
                box_lo[b, k] = min(box_lo[b, k], val)
                box_hi[b, k] = max(box_hi[b, k], val)
    return perm, bstart, box_lo, box_hi


@njit(cache=True, inline="always")
def box_dist(x, i, lo, hi, b):
    """``dist(x[i], box b)`` (0 inside), summed in axis order."""
    acc = 0.0
    for a in range(x.shape[1]):
        xv = x[i, a]
        if xv < lo[b, a]:
            z = lo[b, a] - xv
            acc += z * z
        elif xv > hi[b, a]:
            z = xv - hi[b, a]
            acc += z * z
    return math.sqrt(acc)


@njit(cache=True)
def slot_tree(y, leaf):
    """A balanced k-d tree over the slots ``y`` (S, d): leaves of at most ``leaf`` slots.

    Node k (heap layout: children ``2k + 1``, ``2k + 2``; leaves are the nodes
    ``>= first_leaf``) holds ``perm[start[k]:end[k]]``, split at the median of
    its widest axis; ``lo``, ``hi`` (M, d) are the nodes' bounding boxes (an
    empty leaf, possible for tiny S: ``lo = inf``, ``hi = -inf``).
    Built once per slot set (``SlotGrid.tree``); :func:`tree_violations` scans it.
    Returns ``(perm, start, end, lo, hi, first_leaf)``.
    """
    s, d = y.shape
    depth = 0
    while ((s + (1 << depth) - 1) >> depth) > leaf:  # ceil(s / 2^depth) slots per leaf at most
        depth += 1
    n_nodes = (1 << (depth + 1)) - 1
    first_leaf = (1 << depth) - 1
    perm = np.arange(s)
    start = np.empty(n_nodes, np.int64)
    end = np.empty(n_nodes, np.int64)
    lo = np.empty((n_nodes, d))
    hi = np.empty((n_nodes, d))
    start[0] = 0
    end[0] = s
    for k in range(n_nodes):
        a, b = start[k], end[k]
        for c in range(d):
            lo[k, c] = np.inf
            hi[k, c] = -np.inf
        for t in range(a, b):
            for c in range(d):
                val = y[perm[t], c]
                lo[k, c] = min(lo[k, c], val)
                hi[k, c] = max(hi[k, c], val)
        if k >= first_leaf:
            continue
        axis = 0
        for c in range(1, d):
            if hi[k, c] - lo[k, c] > hi[k, axis] - lo[k, axis]:
                axis = c
        if b - a > 1:
            seg = perm[a:b].copy()
            order = np.argsort(y[seg, axis], kind="mergesort")
            perm[a:b] = seg[order]
        mid = (a + b) // 2
        start[2 * k + 1], end[2 * k + 1] = a, mid
        start[2 * k + 2], end[2 * k + 2] = mid, b
    return perm, start, end, lo, hi, first_leaf


@njit(cache=True)
def tree_violations(x, rows, thresh, prev, v, perm, start, end, lo, hi, first_leaf, y):
    """Pairs (row, slot), slot != prev[row], with ``|x_row - y_slot| - v[slot] < thresh[t]``.

    The certificate's full-problem scan without a dense matrix, pruned over the
    k-d tree of :func:`slot_tree`: a node is opened only if ``dist(x_row, box)
    - max_{j in node} v_j < thresh`` (a lower bound of every slot's term below
    it, also in floating point: a child's box lies inside its parent's).  After
    a shape change the prices span ~300 m, so a ball of radius ``thresh + max
    v`` covers much of the swarm, while only a few leaves pass the bound.  The
    same pairs as a full scan; ``thresh[t]`` belongs to ``rows[t]``.
    """
    d = x.shape[1]
    n_nodes = start.shape[0]
    top = np.full(n_nodes, -np.inf)  # the largest price below each node
    for k in range(first_leaf, n_nodes):
        for t in range(start[k], end[k]):
            top[k] = max(top[k], v[perm[t]])
    for k in range(first_leaf - 1, -1, -1):
        top[k] = max(top[2 * k + 1], top[2 * k + 2])
    stack = np.empty(64, np.int64)
    out_r = np.empty(16, np.int64)
    out_c = np.empty(16, np.int64)
    cnt = 0
    for t in range(rows.shape[0]):
        i = rows[t]
        th = thresh[t]
        stack[0] = 0
        n_st = 1
        while n_st > 0:
            n_st -= 1
            k = stack[n_st]
            if box_dist(x, i, lo, hi, k) - top[k] >= th:
                continue
            if k < first_leaf:
                stack[n_st] = 2 * k + 2
                stack[n_st + 1] = 2 * k + 1
                n_st += 2
                continue
            for e in range(start[k], end[k]):
                j = perm[e]
                if j == prev[i]:
                    continue
                s2 = 0.0
                for a in range(d):
                    z = x[i, a] - y[j, a]
                    s2 += z * z
                if math.sqrt(s2) - v[j] < th:
                    if cnt == out_r.shape[0]:
                        out_r = np.concatenate((out_r, np.empty(cnt, np.int64)))
                        out_c = np.concatenate((out_c, np.empty(cnt, np.int64)))
                    out_r[cnt] = i
                    out_c[cnt] = j
                    cnt += 1
    return out_r[:cnt].copy(), out_c[:cnt].copy()
