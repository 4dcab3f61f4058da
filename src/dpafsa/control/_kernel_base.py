"""Numeric helpers of the compiled control step (private to :mod:`dpafsa.control`).

3-vector norms in ``np.linalg.norm``'s order, the saturation of Eq. 1 and the
escape's orthogonal direction, repeating NumPy's floating-point operations in
NumPy's order (see the :mod:`dpafsa.control.pipeline` module docstring).  The
primitives shared with other packages are in :mod:`dpafsa.numerics`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# ---------------------------------------------------------------------------- helpers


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
