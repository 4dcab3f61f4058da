"""``np.maximum`` and ``np.minimum`` for scalars in compiled code: NaN propagates.

Python's and numba's ``max`` / ``min`` return the other argument when one is
NaN (depending on the argument order); NumPy's elementwise functions return
NaN.  The kernels that repeat a NumPy reference use these two.  Values agree
with NumPy's everywhere; on a tie of -0.0 and 0.0 these return the first
argument, NumPy (2.4, measured) the second, so only the sign of a zero
result can differ.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True)
def maximum(a, b):
    """``np.maximum`` for scalars: NaN propagates."""
    return a if (a >= b or a != a) else b


@njit(cache=True)
def minimum(a, b):
    """``np.minimum`` for scalars: NaN propagates."""
    return a if (a <= b or a != a) else b
