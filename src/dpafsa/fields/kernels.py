"""Compiled (numba) kernels of the repulsive fields, Eq. 6 and Eq. 7, and their forces.

One kernel call per query replaces the dozens of small NumPy calls of the
reference implementation (``forces._repulsive_force_numpy``), whose per-call
overhead dominates at swarm sizes of a few vehicles.  Each kernel repeats the
reference's floating-point operations in the same order (no fast-math, no
fused multiply-add; norms and obstacle distances from
:mod:`dpafsa.numerics.geometry`), so forces agree to rounding of the summation
order.  :mod:`dpafsa.fields` calls them, and the compiled control step
(:mod:`dpafsa.control`) builds its force stage and the escape's potential from
:func:`field_value`, :func:`add_pair`, :func:`add_obstacles` and
:func:`dense_pair_forces`.

Data layouts shared with the callers:

- obstacle geometry ``geom`` (M, 6) float64 with the counts ``ms`` and ``mc``
  of spheres and cylinders (:func:`dpafsa.numerics.geometry.pack_geometry`);
- field parameters ``par`` (2, 6) float64, row ``ROW_UAV`` for UAV pairs and
  row ``ROW_OBSTACLE`` for obstacles, columns ``PAR_*`` (see
  ``ClassicField._kernel_params``).

All arrays passed in are C-contiguous float64 (``alive`` bool, indices int64);
:func:`as_kernel_array` normalises inputs so that each kernel is compiled for
one signature only.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dpafsa.numerics.geometry import sdf_at_least, sdf_one, sum_sq
from dpafsa.numerics.scalar import maximum, minimum

KIND_CLASSIC = 0.0
"""``par[:, PAR_KIND]`` of Eq. 6 (:class:`~dpafsa.fields.ClassicField`)."""
KIND_COTANGENT = 1.0
"""``par[:, PAR_KIND]`` of Eq. 7 (:class:`~dpafsa.fields.CotangentField`)."""

PAR_KIND, PAR_K, PAR_CONTACT, PAR_WIDTH, PAR_CUTOFF, PAR_RHO_MIN = range(6)
"""Columns of a field parameter row: kind code, gain, contact c [m], band width w [m],
cutoff [m], lower clamp of rho [m]."""
N_PAR = 6
ROW_UAV, ROW_OBSTACLE = 0, 1
"""Rows of ``par``: UAV pairs, obstacles."""


def as_kernel_array(a: np.ndarray) -> np.ndarray:
    """``a`` itself if C-contiguous and writeable, else a C-contiguous copy.

    Read-only or strided arrays would make numba compile another
    specialisation of every kernel; copying a small input is cheaper.
    """
    if a.flags.c_contiguous and a.flags.writeable:
        return a
    return np.array(a, order="C")


# ---------------------------------------------------------------------------- fields


@njit(cache=True)
def field_value(rho, par, row):
    """``(U, dU/drho)`` of Eq. 6 or Eq. 7 at separation ``rho`` for parameter row ``row``.

    Same clamps and operation order as ``ClassicField``/``CotangentField``:
    ``rho`` is clipped to ``[rho_min, cutoff]``, and both values are exactly 0
    unless ``rho < cutoff``.
    """
    cut = par[row, PAR_CUTOFF]
    if not rho < cut:
        return 0.0, 0.0
    k = par[row, PAR_K]
    r = minimum(maximum(rho, par[row, PAR_RHO_MIN]), cut)
    if par[row, PAR_KIND] == KIND_CLASSIC:
        t = 1.0 / r - 1.0 / cut
        return 0.5 * k * (t * t), -k * t / (r * r)
    c = par[row, PAR_CONTACT]
    w = par[row, PAR_WIDTH]
    x = (0.5 * math.pi / w) * (r - c)
    s = math.sin(x)
    return k * math.cos(x) / s, -k * (0.5 * math.pi / w) / (s * s)


# ---------------------------------------------------------------------------- forces


@njit(cache=True)
def add_pair(p, i, j, par, force, potential):
    """Add the Eq. 6/7 terms of UAV pair (i, j) to both members; coincident: +x for i."""
    dx = p[i, 0] - p[j, 0]
    dy = p[i, 1] - p[j, 1]
    dz = p[i, 2] - p[j, 2]
    dist = math.sqrt(sum_sq(dx, dy, dz))
    if dist > 0.0:
        ux, uy, uz = dx / dist, dy / dist, dz / dist
    else:
        ux, uy, uz = 1.0, 0.0, 0.0
    u, du = field_value(dist, par, ROW_UAV)
    fx, fy, fz = -du * ux, -du * uy, -du * uz
    force[i, 0] += fx
    force[i, 1] += fy
    force[i, 2] += fz
    force[j, 0] -= fx
    force[j, 1] -= fy
    force[j, 2] -= fz
    potential[i] += u
    potential[j] += u


@njit(cache=True, inline="always")
def add_obstacles(p, alive, geom, ms, mc, par, force, potential, obstacle_force):
    """Add the obstacle terms of every alive vehicle; return the close (UAV, obstacle) pairs."""
    cut = par[ROW_OBSTACLE, PAR_CUTOFF]
    n_close = 0
    for i in range(p.shape[0]):
        if not alive[i]:
            continue
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        u_sum, sx, sy, sz = 0.0, 0.0, 0.0, 0.0
        for m in range(geom.shape[0]):
            if sdf_at_least(px, py, pz, geom, m, ms, mc, cut):
                continue  # d >= cut for sure: skipped below too (a bound, no gradient)
            d, gx, gy, gz = sdf_one(px, py, pz, geom, m, ms, mc)
            if d < cut:  # beyond the cutoff U = dU/drho = 0 exactly
                n_close += 1
                u, du = field_value(d, par, ROW_OBSTACLE)
                u_sum += u
                sx += du * gx
                sy += du * gy
                sz += du * gz
        potential[i] += u_sum
        obstacle_force[i, 0] = -sx
        obstacle_force[i, 1] = -sy
        obstacle_force[i, 2] = -sz
        force[i, 0] += -sx
        force[i, 1] += -sy
        force[i, 2] += -sz
    return n_close


@njit(cache=True)
def all_alive_finite(p, alive):
    """True if every alive row of ``p`` is finite."""
    for i in range(p.shape[0]):
        if alive[i] and not (
            math.isfinite(p[i, 0]) and math.isfinite(p[i, 1]) and math.isfinite(p[i, 2])
        ):
            return False
    return True


@njit(cache=True, inline="always")
def dense_pair_forces(p, alive, par, force, potential):
    """UAV-pair terms of every alive pair within the UAV cutoff, testing all pairs.

    A pair counts when ``|p_i - p_j|^2 <= cutoff^2``, the test of
    ``cKDTree.query_pairs``; pairs are added i ascending, then j ascending.
    Returns the number of pairs.
    """
    n = p.shape[0]
    cut = par[ROW_UAV, PAR_CUTOFF]
    cut2 = cut * cut
    n_pairs = 0
    for i in range(n):
        if not alive[i]:
            continue
        for j in range(i + 1, n):
            if not alive[j]:
                continue
            dx = p[i, 0] - p[j, 0]
            dy = p[i, 1] - p[j, 1]
            dz = p[i, 2] - p[j, 2]
            # Summed in axis order as in cKDTree's leaf loop, so the same pairs count.
            if dx * dx + dy * dy + dz * dz <= cut2:
                n_pairs += 1
                add_pair(p, i, j, par, force, potential)
    return n_pairs


@njit(cache=True)
def dense_forces(p, alive, geom, ms, mc, par, force, potential, obstacle_force):
    """All-pairs forces (:func:`dense_pair_forces`), then obstacles.

    Outputs (zero-initialised, full N) are accumulated in place; returns
    ``(n_pairs, n_obstacle_pairs)``.
    """
    n_pairs = dense_pair_forces(p, alive, par, force, potential)
    n_obs = add_obstacles(p, alive, geom, ms, mc, par, force, potential, obstacle_force)
    return n_pairs, n_obs


@njit(cache=True)
def listed_forces(p, alive, idx, pairs, geom, ms, mc, par, force, potential, obstacle_force):
    """Forces of given pairs (rows of ``pairs`` index ``idx``, e.g. from a KD-tree), then obstacles.

    Returns the number of close (UAV, obstacle) pairs.
    """
    for k in range(pairs.shape[0]):
        add_pair(p, idx[pairs[k, 0]], idx[pairs[k, 1]], par, force, potential)
    return add_obstacles(p, alive, geom, ms, mc, par, force, potential, obstacle_force)
