"""Shared numeric helpers of the compiled pipeline (private): NumPy-order sums and norms.

Scalar helpers that repeat NumPy's floating-point operations in NumPy's order
(see the :mod:`dpafsa.control.pipeline` module docstring).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# ---------------------------------------------------------------------------- helpers


@njit(cache=True)
def _pairwise_leaf(a, start, n):
    """NumPy's ``pairwise_sum`` of a block of n <= 128 contiguous float64."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[start + i]
        return res
    r0 = a[start]
    r1 = a[start + 1]
    r2 = a[start + 2]
    r3 = a[start + 3]
    r4 = a[start + 4]
    r5 = a[start + 5]
    r6 = a[start + 6]
    r7 = a[start + 7]
    m = n - n % 8
    for i in range(8, m, 8):
        b = start + i
        r0 += a[b]
        r1 += a[b + 1]
        r2 += a[b + 2]
        r3 += a[b + 3]
        r4 += a[b + 4]
        r5 += a[b + 5]
        r6 += a[b + 6]
        r7 += a[b + 7]
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for i in range(m, n):
        res += a[start + i]
    return res


@njit(cache=True)
def _np_sum(a, start, n):
    """``a[start:start + n].sum()`` in NumPy's pairwise order (contiguous float64).

    Blocks above 128 split in two halves (the first a multiple of 8) as NumPy's
    recursion does; the recursion runs on an explicit stack (recursive numba
    functions do not survive ``cache=True``).
    """
    if n <= 128:
        return _pairwise_leaf(a, start, n)
    fs = np.empty(64, dtype=np.int64)
    fn = np.empty(64, dtype=np.int64)
    stage = np.empty(64, dtype=np.int64)
    left = np.empty(64)
    top = 0
    fs[0], fn[0], stage[0] = start, n, 0
    ret = 0.0
    while top >= 0:
        m = fn[top]
        if m <= 128:
            ret = _pairwise_leaf(a, fs[top], m)
            top -= 1
            continue
        half = m // 2
        half -= half % 8
        if stage[top] == 0:
            stage[top] = 1
            top += 1
            fs[top], fn[top], stage[top] = fs[top - 1], half, 0
        elif stage[top] == 1:
            stage[top] = 2
            left[top] = ret
            top += 1
            fs[top], fn[top], stage[top] = fs[top - 1] + half, m - half, 0
        else:
            ret = left[top] + ret
            top -= 1
    return ret


@njit(cache=True)
def _norm3(x, y, z):
    """``np.linalg.norm`` of a 3-vector (components summed in order)."""
    return math.sqrt((x * x + y * y) + z * z)


@njit(cache=True)
def _saturate_rows(x, limit):
    """``dynamics.saturate_norm`` in place: rows longer than ``limit`` scaled onto it."""
    for i in range(x.shape[0]):
        n = _norm3(x[i, 0], x[i, 1], x[i, 2])
        s = min(1.0, limit / max(n, 1e-300))
        x[i, 0] = x[i, 0] * s
        x[i, 1] = x[i, 1] * s
        x[i, 2] = x[i, 2] * s


@njit(cache=True)
def _orthogonal_unit(d, g):
    """``escape._orthogonal_unit``: d without its component along unit g, normalised."""
    dg = (d[0] * g[0] + d[1] * g[1]) + d[2] * g[2]
    o = np.empty(3)
    for c in range(3):
        o[c] = d[c] - dg * g[c]
    n = _norm3(o[0], o[1], o[2])
    if n > 1e-9:
        for c in range(3):
            o[c] = o[c] / n
        return o
    o[0], o[1], o[2] = -g[1], g[0], 0.0
    n = _norm3(o[0], o[1], o[2])
    if n > 1e-9:
        for c in range(3):
            o[c] = o[c] / n
        return o
    o[0], o[1], o[2] = 1.0, 0.0, 0.0
    return o
