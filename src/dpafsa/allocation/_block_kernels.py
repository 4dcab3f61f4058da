"""Compiled kernels over blocks of slots: the auction's bids and the certificate's scan.

:func:`slot_blocks` cuts the slots into blocks with bounding boxes;
``dist(x, box)`` minus a block's top (or plus its lowest) price bounds every
slot in it, so :func:`block_violations` (the certificate of
``sparse_assignment``) and the auction's bids (``auction.py``) skip whole blocks.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["block_violations", "slot_blocks"]


@njit(cache=True)
def slot_blocks(y, bs):
    """Slots cut into blocks of ~bs: x strips, then y within a strip.

    Returns ``perm`` (slot indices in block order), ``bstart`` (block b holds
    ``perm[bstart[b]:bstart[b + 1]]``) and the blocks' bounding boxes
    ``box_lo``, ``box_hi`` (n_blocks, d).  Used by the auction's bids and the
    certificate's block scan: ``dist(x, box) - max price`` bounds a block.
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


@njit(cache=True)
def block_violations(x, rows, thresh, prev, v, perm, bstart, box_lo, box_hi, y):
    """Pairs (row, slot), slot != prev[row], with ``|x_row - y_slot| - v[slot] < thresh[t]``.

    The certificate's full-problem scan without a dense matrix, pruned per
    block of :func:`slot_blocks`: a block is scanned only if ``dist(x_row,
    box) - max_{j in block} v_j < thresh``.  After a shape change the prices
    span ~100 m, so a ball of radius ``thresh + max v`` (the cell-list scan
    this replaces) covers much of the swarm, while only a few blocks pass the
    bound (measured: 0.2-0.3 s instead of 1.2-2.3 s per warm 10,000-vehicle
    call during the swarm-10k reshuffle).  Same pairs as a full scan.
    ``thresh[t]`` belongs to ``rows[t]``.
    """
    d = x.shape[1]
    n_b = bstart.shape[0] - 1
    bmax = np.full(n_b, -np.inf)
    for b in range(n_b):
        for t in range(bstart[b], bstart[b + 1]):
            bmax[b] = max(bmax[b], v[perm[t]])
    out_r = np.empty(16, np.int64)
    out_c = np.empty(16, np.int64)
    cnt = 0
    for t in range(rows.shape[0]):
        i = rows[t]
        th = thresh[t]
        for b in range(n_b):
            acc = 0.0
            for a in range(d):
                xv = x[i, a]
                if xv < box_lo[b, a]:
                    z = box_lo[b, a] - xv
                    acc += z * z
                elif xv > box_hi[b, a]:
                    z = xv - box_hi[b, a]
                    acc += z * z
            if math.sqrt(acc) - bmax[b] >= th:
                continue
            for e in range(bstart[b], bstart[b + 1]):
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
