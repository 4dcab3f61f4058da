"""Norms and obstacle signed distances in compiled code, in the NumPy reference's order.

:func:`sum_sq` is the squared norm of a 3-vector associated as NumPy's ``einsum``
reduces it; :func:`sdf_one` is the signed distance and unit gradient of a point
to one obstacle row, :func:`sdf` the same over points x obstacles;
:func:`sdf_at_least` is a cheap test that the distance is at least a limit (the
field forces skip the obstacles beyond their cutoff with it).  They repeat
the floating-point operations of ``ObstacleSet._distance_and_gradient_numpy``
(:mod:`dpafsa.fields.obstacles`) in the same order (no fast-math, no fused
multiply-add), so signed distances and tie-breaks agree bit for bit (norms
follow ``einsum``'s association, see :func:`sum_sq`; where that differs by
platform, by one rounding).  Used by the field forces (:mod:`dpafsa.fields`),
the escape (:mod:`dpafsa.control`), the safety barriers (:mod:`dpafsa.safety`),
the separation metrics (:mod:`dpafsa.metrics`) and the learning environments
(:mod:`dpafsa.envs`).

Obstacle geometry ``geom`` is (M, 6) float64, C-contiguous, rows in the order
spheres, cylinders, boxes (see :func:`pack_geometry`), with the counts ``ms``
and ``mc`` of spheres and cylinders.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dpafsa.numerics.scalar import maximum, minimum

NO_GEOMETRY = np.zeros((0, 6))
"""Obstacle rows of an empty obstacle set (read-only)."""
NO_GEOMETRY.setflags(write=False)
NO_GRADIENT = np.zeros((0, 0, 3))
"""The ``g`` argument of :func:`sdf` when no gradient is wanted."""


def pack_geometry(
    spheres_c: np.ndarray,
    spheres_r: np.ndarray,
    cyl_c: np.ndarray,
    cyl_r: np.ndarray,
    cyl_z0: np.ndarray,
    cyl_z1: np.ndarray,
    box_lo: np.ndarray,
    box_hi: np.ndarray,
) -> np.ndarray:
    """Obstacle rows for the kernels, (M, 6) float64, read-only.

    Sphere ``(cx, cy, cz, r, 0, 0)``; cylinder ``(cx, cy, r, z_mid, half, 0)``;
    box ``(mx, my, mz, hx, hy, hz)`` (centre and half-extent).  Mid-points and
    half-extents are computed exactly as the NumPy reference does.
    """
    ms, mc, mb = spheres_r.shape[0], cyl_r.shape[0], box_lo.shape[0]
    geom = np.zeros((ms + mc + mb, 6))
    geom[:ms, :3] = spheres_c
    geom[:ms, 3] = spheres_r
    cyl = geom[ms : ms + mc]
    cyl[:, :2] = cyl_c
    cyl[:, 2] = cyl_r
    cyl[:, 3] = 0.5 * (cyl_z0 + cyl_z1)
    cyl[:, 4] = 0.5 * (cyl_z1 - cyl_z0)
    geom[ms + mc :, :3] = 0.5 * (box_lo + box_hi)
    geom[ms + mc :, 3:] = 0.5 * (box_hi - box_lo)
    geom.setflags(write=False)
    return geom


# ---------------------------------------------------------------------------- norms


@njit(cache=True)
def sum_sq(x, y, z):
    """``x^2 + y^2 + z^2`` associated as ``(x^2 + z^2) + y^2``.

    That is how NumPy's ``einsum`` reduces three components with 4-lane SIMD
    (AVX2 and wider), so norms match the NumPy reference bit for bit there;
    elsewhere they differ by at most one rounding.
    """
    return (x * x + z * z) + y * y


# ---------------------------------------------------------------------------- obstacle SDFs


@njit(cache=True)
def _sign_pos(x):
    """Sign with 0 -> +1 (the ``+`` tie-break at mid-planes)."""
    return -1.0 if x < 0.0 else 1.0


@njit(cache=True)
def _sphere(px, py, pz, geom, m):
    vx = px - geom[m, 0]
    vy = py - geom[m, 1]
    vz = pz - geom[m, 2]
    n = math.sqrt(sum_sq(vx, vy, vz))
    d = n - geom[m, 3]
    if n > 0.0:
        return d, vx / n, vy / n, vz / n
    return d, 1.0, 0.0, 0.0  # centre: +x


@njit(cache=True)
def _cylinder(px, py, pz, geom, m):
    vx = px - geom[m, 0]
    vy = py - geom[m, 1]
    rho = math.sqrt(vx * vx + vy * vy)
    if rho > 0.0:
        ex, ey = vx / rho, vy / rho
    else:
        ex, ey = 1.0, 0.0  # axis: +x
    dz = pz - geom[m, 3]
    q_r = rho - geom[m, 2]
    q_z = abs(dz) - geom[m, 4]
    a_r = maximum(q_r, 0.0)
    a_z = maximum(q_z, 0.0)
    outside_len = math.hypot(a_r, a_z)
    d = minimum(maximum(q_r, q_z), 0.0) + outside_len
    if outside_len > 0.0:
        w_r = a_r / outside_len
        w_z = a_z / outside_len
    else:  # inside: the nearer of side and cap, the side on ties
        w_r = 1.0 if q_r >= q_z else 0.0
        w_z = 1.0 if q_r < q_z else 0.0
    return d, ex * w_r, ey * w_r, _sign_pos(dz) * w_z


@njit(cache=True)
def _box(px, py, pz, geom, m):
    rx = px - geom[m, 0]
    ry = py - geom[m, 1]
    rz = pz - geom[m, 2]
    qx = abs(rx) - geom[m, 3]
    qy = abs(ry) - geom[m, 4]
    qz = abs(rz) - geom[m, 5]
    ax = maximum(qx, 0.0)
    ay = maximum(qy, 0.0)
    az = maximum(qz, 0.0)
    outside_len = math.sqrt(sum_sq(ax, ay, az))
    d = outside_len + minimum(maximum(maximum(qx, qy), qz), 0.0)
    sx, sy, sz = _sign_pos(rx), _sign_pos(ry), _sign_pos(rz)
    if outside_len > 0.0:
        return d, sx * ax / outside_len, sy * ay / outside_len, sz * az / outside_len
    # Inside: face of the largest q, the first axis on ties (np.argmax; NaN wins).
    k = 0
    best = qx
    if best == best and (qy > best or qy != qy):
        k = 1
        best = qy
    if best == best and (qz > best or qz != qz):
        k = 2
    return (
        d,
        sx * (1.0 if k == 0 else 0.0),
        sy * (1.0 if k == 1 else 0.0),
        sz * (1.0 if k == 2 else 0.0),
    )


@njit(cache=True)
def sdf_one(px, py, pz, geom, m, ms, mc):
    """Signed distance and unit gradient ``(d, gx, gy, gz)`` of point p to obstacle m."""
    if m < ms:
        return _sphere(px, py, pz, geom, m)
    if m < ms + mc:
        return _cylinder(px, py, pz, geom, m)
    return _box(px, py, pz, geom, m)


SDF_BOUND_TOL = 1e-9
"""Relative and absolute margin of :func:`sdf_at_least` (the bounds below are within a
few roundings, ~1e-16 relative, of the distance :func:`sdf_one` computes; 1e-9 is ample)."""


@njit(cache=True, inline="always")
def sdf_lower_bound(px, py, pz, geom, m, ms, mc):
    """A cheap lower bound of ``sdf_one(px, py, pz, geom, m, ms, mc)[0]`` where it is
    positive (NaN when the distance is NaN).

    From the same intermediate values :func:`sdf_one` computes (no division, no
    gradient): a sphere's distance itself, a cylinder's radial excess ``rho - r``, a
    box's largest axis excess ``|r_k| - h_k`` (each is <= the distance when positive).
    Use it through :func:`bound_clears`, which adds the rounding margin.
    """
    if m < ms:
        return math.sqrt(sum_sq(px - geom[m, 0], py - geom[m, 1], pz - geom[m, 2])) - geom[m, 3]
    if m < ms + mc:
        vx = px - geom[m, 0]
        vy = py - geom[m, 1]
        q_z = abs(pz - geom[m, 3]) - geom[m, 4]
        if q_z != q_z:  # the distance is NaN
            return np.nan
        return math.sqrt(vx * vx + vy * vy) - geom[m, 2]
    qx = abs(px - geom[m, 0]) - geom[m, 3]
    qy = abs(py - geom[m, 1]) - geom[m, 4]
    qz = abs(pz - geom[m, 2]) - geom[m, 5]
    return maximum(maximum(qx, qy), qz)


@njit(cache=True, inline="always")
def bound_clears(lb, limit):
    """True only if a distance whose :func:`sdf_lower_bound` is ``lb`` is > ``limit``
    (``limit >= 0``): ``lb`` clears it by :data:`SDF_BOUND_TOL` (relative and absolute),
    so the answer never depends on the last bits.  False whenever in doubt (``lb`` or
    ``limit`` NaN, ``limit`` < 0)."""
    if not limit >= 0.0:
        return False
    return lb >= limit + SDF_BOUND_TOL * (1.0 + limit)


@njit(cache=True, inline="always")
def sdf_at_least(px, py, pz, geom, m, ms, mc, limit):
    """True only if ``sdf_one(px, py, pz, geom, m, ms, mc)[0] >= limit`` (``limit >= 0``).

    :func:`sdf_lower_bound` tested by :func:`bound_clears`; False whenever in doubt
    (a NaN anywhere, ``limit`` < 0 or NaN): the caller then evaluates :func:`sdf_one`.
    """
    return bound_clears(sdf_lower_bound(px, py, pz, geom, m, ms, mc), limit)


@njit(cache=True)
def sdf(p, geom, ms, mc, d, g, want_grad):
    """Fill ``d`` (N, M) and, if ``want_grad``, ``g`` (N, M, 3) for points ``p`` (N, 3)."""
    n_obs = geom.shape[0]
    for i in range(p.shape[0]):
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        for m in range(n_obs):
            dm, gx, gy, gz = sdf_one(px, py, pz, geom, m, ms, mc)
            d[i, m] = dm
            if want_grad:
                g[i, m, 0] = gx
                g[i, m, 1] = gy
                g[i, m, 2] = gz
