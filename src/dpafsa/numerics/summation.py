"""NumPy's pairwise summation in compiled code.

``ndarray.sum`` over a contiguous float64 axis adds blocks of up to 128
elements with eight interleaved accumulators and splits longer runs in two
halves recursively (NumPy's ``pairwise_sum``).  :func:`pairwise_sum` repeats
those operations in that order, so a compiled reduction gives ``a.sum()`` bit
for bit (tests/test_step_kernel.py checks lengths from 1 to 5003 around the block
edges against ``ndarray.sum``).
"""

from __future__ import annotations

import numpy as np
from numba import njit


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
def pairwise_sum(a, start, n):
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
