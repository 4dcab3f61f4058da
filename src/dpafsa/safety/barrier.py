"""Braking-distance control barrier functions and the decentralized filter kernel (numba).

Not in the DPAF-SA paper.  The barrier is the one of Wang, Ames and Egerstedt
("Safety barrier certificates for heterogeneous multi-robot systems", ACC
2016; IEEE T-RO 33(3), 2017) for double integrators p' = v, v' = u with
|u| <= a_max (Eq. 1 of the paper).

Pair (i, j), separation d = |p_i - p_j|, e = d - D_s, unit normal
n = (p_i - p_j)/d, rate d' = s = n . (v_i - v_j).  If both vehicles can brake
along n at a_b each (A = 2 a_b; A = a_b when j is a lost vehicle, which
stands still), the pair can stop before d = D_s from any state with
s >= -f(e), f the braking curve.  So

    h = f(e) + s,                           safe set  {h >= 0},
    f(e) = sqrt(2 A (e - e0))   for e >= 2 e0,
    f(e) = k e,  k = sqrt(A / (2 e0))   for e < 2 e0.

Wang et al. use f = sqrt(2 A e); its slope is infinite at e = 0, so a
vehicle held on the boundary by the filter reached D_s in finite time and
every rounding error then asked for unbounded braking.  Our f is that curve
shifted by e0 and continued below 2 e0 by its tangent (C1, f(0) = 0): the
approach to D_s becomes exponential, and the guarantee is unchanged, since
f f' <= A everywhere.  With

    h' = f'(e) s + (|v_i - v_j|^2 - s^2) / d + n . (u_i - u_j)

the barrier condition h' >= -gamma h is the linear constraint

    -n . (u_i - u_j) <= b_ij = gamma h + f'(e) s + (|dv|^2 - s^2) / d.

It is always satisfiable with |u| <= a_b per vehicle: braking, n . (u_i - u_j)
= A, gives h' = f' h + (A - f f') + (|dv|^2 - s^2) / d >= 0 when h >= 0.
The decentralized form gives each vehicle half of the pair's budget (Wang et
al.'s split for equal vehicles): vehicle i enforces -n . u_i <= b_ij / 2 and
vehicle j enforces n . u_j <= b_ij / 2, which add up to the pair constraint.
A lost neighbour (stopped, u_j = 0) leaves i the whole budget: -n . u_i <= b_ij.

Obstacle m, signed surface distance d_m(p) with unit gradient g (from
:func:`dpafsa.numerics.geometry.sdf_one`), A = a_b, e = d_m - D_s:

    h = f(e) + g . v,     constraint  -g . u <= gamma h + f'(e) (g . v).

The exact h' has the extra term v^T (Hessian of d_m) v, which is >= 0 for
the convex obstacles of dpafsa (sphere, capped cylinder, box; 0 on flat
faces); it is dropped, which only tightens the constraint.

A vehicle with some e < -slack (inside the margin), or whose constraints and
|u| <= a_max have no common point (several threats, a neighbour breaking the
rules), takes the fallback: u = a_max times the unit gradient of its most
critical barrier (smallest h), i.e. full braking away from the worst threat.

Discrete time.  The filter enforces the continuous-time condition at each
sample and the input is held for one step (zero-order hold).  Braking at
constant deceleration is integrated exactly by the ZOH, on the linear part
of f the second derivative of h along a held input has the safe sign, and
gamma dt <= 1 keeps h' = -gamma h from overshooting; so h stays >= 0 over a
step up to rounding (tests/test_safety.py checks h_{k+1} >= -1e-9 m/s by
hypothesis, the measured worst being -4e-15).  The margin between D_s and
d_min is left for what the model does not see (lost vehicles that still
move, obstacles outside the obstacle set).

Parameters ``prm`` (:class:`BarrierParams`); statistics
accumulator ``stats`` (float64, ``N_STATS``), columns ``STAT_*``; per-vehicle
``flags`` (int64) ``FLAG_*``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from dpafsa.numerics.geometry import sdf_one
from dpafsa.safety._qp import QP_OK, project_polyhedron_ball


class BarrierParams(NamedTuple):
    """Parameters of the barrier kernels, declared once and typed (numba reads the fields).

    a_max_mps2, v_max_mps : input and speed limits; ds_uav_m : D_s between UAV centres;
    ds_obs_m : D_s from a UAV centre to an obstacle surface; gamma_per_s : class-K gain;
    range_uav_m, range_obs_m : neighbour and obstacle ranges; a_brake_mps2 : braking
    deceleration a_b per vehicle; all_pairs : test every pair (ignore ``pairs``);
    tol_mps2 : feasibility tolerance of the QP; slack_m : slack below D_s tolerated before a
    vehicle counts as inside the margin; e0_m : half-width of the barrier's linear zone.
    """

    a_max_mps2: float
    v_max_mps: float
    ds_uav_m: float
    ds_obs_m: float
    gamma_per_s: float
    range_uav_m: float
    range_obs_m: float
    a_brake_mps2: float
    all_pairs: bool
    tol_mps2: float
    slack_m: float
    e0_m: float


STAT_MODIFIED, STAT_FALLBACK, STAT_SUM_CHANGE, STAT_MAX_CHANGE, STAT_INSIDE, STAT_ROWS = range(6)
"""Columns of ``stats`` (accumulated, never reset by the kernel): vehicles whose input was
changed (fallbacks included), vehicles that took the fallback, sum and max of |u - u_nom|
[m/s^2], vehicles inside a margin (d <= D_s), constraint rows built."""
N_STATS = 6

FLAG_UNCHANGED, FLAG_MODIFIED, FLAG_FALLBACK, FLAG_LOST = 0, 1, 2, 3
"""``flags[i]``: nominal input kept bit for bit, changed by the QP, fallback braking, not alive."""


@njit(cache=True)
def barrier_row(e, s, tang, a_cap, gamma, e0):
    """``(h, b)`` of one braking-distance barrier with a linear cap.

    Parameters
    ----------
    e : float, d - D_s [m].
    s : float, d' [m/s].
    tang : float, (|dv|^2 - s^2) / d [m/s^2] for a pair, 0 for an obstacle.
    a_cap : float, braking deceleration A of the pair (or vehicle) [m/s^2].
    gamma : float, class-K gain [1/s].
    e0 : float, half-width of the linear zone [m] (> 0).

    Returns
    -------
    h : float, f(e) + s [m/s], f(e) = sqrt(2 A (e - e0)) for e >= 2 e0, else k e with
        k = sqrt(A / (2 e0)) (the C1 continuation).
    b : float, right-hand side of -n . du <= b [m/s^2]: gamma h + f'(e) s + tang.
    """
    if e >= 2.0 * e0:
        f = math.sqrt(2.0 * a_cap * (e - e0))
        df = a_cap / f
    else:
        df = math.sqrt(a_cap / (2.0 * e0))
        f = df * e
    h = f + s
    return h, gamma * h + df * s + tang


@njit(cache=True)
def pair_barrier(p, v, i, j, alive_j, prm):
    """Pair barrier of vehicle i against neighbour j.

    Returns
    -------
    (nx, ny, nz, e, h, b, share) : unit normal from j to i, d - D_s [m], h [m/s], the full
    right-hand side b_ij [m/s^2] and the share of it vehicle i owns (0.5 for an alive
    neighbour, 1 for a lost one).  ``d > range`` gives e = inf.
    """
    dx = p[i, 0] - p[j, 0]
    dy = p[i, 1] - p[j, 1]
    dz = p[i, 2] - p[j, 2]
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    if d > prm.range_uav_m:
        return 0.0, 0.0, 0.0, math.inf, math.inf, math.inf, 0.0
    if d > 0.0:
        nx, ny, nz = dx / d, dy / d, dz / d
    else:  # coincident: any direction; +x like the SDF kernels
        nx, ny, nz = 1.0, 0.0, 0.0
    wx = v[i, 0] - v[j, 0]
    wy = v[i, 1] - v[j, 1]
    wz = v[i, 2] - v[j, 2]
    s = nx * wx + ny * wy + nz * wz
    a_b = prm.a_brake_mps2
    a_cap = 2.0 * a_b if alive_j else a_b
    share = 0.5 if alive_j else 1.0
    e = d - prm.ds_uav_m
    tang = (wx * wx + wy * wy + wz * wz - s * s) / d if d > 0.0 else 0.0
    h, b = barrier_row(e, s, _maximum0(tang), a_cap, prm.gamma_per_s, prm.e0_m)
    return nx, ny, nz, e, h, b, share


@njit(cache=True)
def _maximum0(x):
    return x if x > 0.0 else 0.0  # |dv|^2 - s^2 >= 0 up to rounding


@njit(cache=True)
def obstacle_barrier(p, v, i, geom, m, ms, mc, prm):
    """Obstacle barrier of vehicle i against obstacle m.

    Returns ``(gx, gy, gz, e, h, b)`` as :func:`pair_barrier` (normal = SDF gradient);
    e = inf when the surface is farther than the obstacle range.
    """
    d, gx, gy, gz = sdf_one(p[i, 0], p[i, 1], p[i, 2], geom, m, ms, mc)
    if d > prm.range_obs_m:
        return 0.0, 0.0, 0.0, math.inf, math.inf, math.inf
    s = gx * v[i, 0] + gy * v[i, 1] + gz * v[i, 2]
    a_b = prm.a_brake_mps2
    e = d - prm.ds_obs_m
    h, b = barrier_row(e, s, 0.0, a_b, prm.gamma_per_s, prm.e0_m)
    return gx, gy, gz, e, h, b


@njit(cache=True)
def bounding_spheres(geom, ms, mc):
    """Centre (M, 3) and radius (M,) of a sphere enclosing each obstacle row of ``geom``.

    Used to skip the exact SDF for obstacles that cannot be within range.
    """
    m_tot = geom.shape[0]
    c = np.empty((m_tot, 3))
    r = np.empty(m_tot)
    for m in range(m_tot):
        if m < ms:
            c[m, 0], c[m, 1], c[m, 2] = geom[m, 0], geom[m, 1], geom[m, 2]
            r[m] = geom[m, 3]
        elif m < ms + mc:
            c[m, 0], c[m, 1], c[m, 2] = geom[m, 0], geom[m, 1], geom[m, 3]
            r[m] = math.sqrt(geom[m, 2] * geom[m, 2] + geom[m, 4] * geom[m, 4])
        else:
            c[m, 0], c[m, 1], c[m, 2] = geom[m, 0], geom[m, 1], geom[m, 2]
            r[m] = math.sqrt(geom[m, 3] ** 2 + geom[m, 4] ** 2 + geom[m, 5] ** 2)
    return c, r


@njit(cache=True)
def neighbour_lists(n, pairs):
    """CSR neighbour lists ``(start (n+1,), nbr (2P,))`` of an undirected pair list (P, 2)."""
    cnt = np.zeros(n + 1, dtype=np.int64)
    for k in range(pairs.shape[0]):
        cnt[pairs[k, 0] + 1] += 1
        cnt[pairs[k, 1] + 1] += 1
    for i in range(n):
        cnt[i + 1] += cnt[i]
    nbr = np.empty(cnt[n], dtype=np.int64)
    fill = cnt[:n].copy()
    for k in range(pairs.shape[0]):
        a, b = pairs[k, 0], pairs[k, 1]
        nbr[fill[a]] = b
        fill[a] += 1
        nbr[fill[b]] = a
        fill[b] += 1
    return cnt, nbr


@njit(cache=True)
def _sat_norm(ux, uy, uz, limit):
    """Row of ``dynamics.saturate_norm``: same operations, so the safe-nominal test sees the
    input the dynamics will apply."""
    norm = math.sqrt(ux * ux + uy * uy + uz * uz)
    scale = min(1.0, limit / max(norm, 1e-300))
    return ux * scale, uy * scale, uz * scale


@njit(cache=True)
def filter_vehicle(rows, b, hs, k, inside, u_nom_i, prm, u_i):
    """Filter one vehicle's input given its constraint rows; returns its ``FLAG_*``.

    rows (>= k, 3), b (>= k,), hs (>= k,): constraint ``rows[c] . u <= b[c]`` with barrier
    value ``hs[c]``; ``inside``: some barrier has d <= D_s.  ``u_i`` (3,) is written.
    """
    a_max = prm.a_max_mps2
    if not inside:
        sx, sy, sz = _sat_norm(u_nom_i[0], u_nom_i[1], u_nom_i[2], a_max)
        ok = True
        for c in range(k):
            if rows[c, 0] * sx + rows[c, 1] * sy + rows[c, 2] * sz > b[c]:
                ok = False
                break
        if ok:
            u_i[0], u_i[1], u_i[2] = u_nom_i[0], u_nom_i[1], u_nom_i[2]
            return FLAG_UNCHANGED
        st = project_polyhedron_ball(u_nom_i, rows, b, k, a_max, prm.tol_mps2, u_i)
        if st == QP_OK:
            return FLAG_MODIFIED
    # fallback: full braking along the gradient of the most critical barrier
    c_star = 0
    for c in range(1, k):
        if hs[c] < hs[c_star]:
            c_star = c
    u_i[0] = -a_max * rows[c_star, 0]
    u_i[1] = -a_max * rows[c_star, 1]
    u_i[2] = -a_max * rows[c_star, 2]
    return FLAG_FALLBACK


@njit(cache=True)
def filter_decentralized(p, v, u_nom, alive, geom, ms, mc, prm, pairs, u_out, flags, stats):
    """Decentralized safety filter for one control step (each vehicle solves its own QP).

    Vehicle i minimises |u_i - u_nom_i|^2 subject to -n_ij . u_i <= share_ij b_ij for each
    neighbour j in range, -g_im . u_i <= b_im for each obstacle m in range and
    |u_i| <= a_max (see the module docstring).  A nominal input whose saturation
    (``dynamics.saturate_norm``) already satisfies every constraint is returned bit for bit.

    Parameters
    ----------
    p, v, u_nom : (N, 3) float64, positions [m], velocities [m/s], nominal inputs [m/s^2]
        (e.g. Eq. 8 of the DPAF-SA paper, before or after saturation).
    alive : (N,) bool; lost vehicles keep ``u_nom`` (flag ``FLAG_LOST``) and count as
        standing neighbours for the others.
    geom, ms, mc : obstacle rows and sphere/cylinder counts (``ObstacleSet._geometry``,
        ``_n_spheres``, ``_n_cylinders``); (0, 6) for none.
    prm : BarrierParams.
    pairs : (P, 2) int64 candidate neighbour pairs (each unordered pair once, e.g.
        ``cKDTree.query_pairs(range)``), ignored when ``prm.all_pairs > 0``.
    u_out : (N, 3) float64, written: filtered inputs [m/s^2] (|u| <= a_max unless unchanged).
    flags : (N,) int64, written: ``FLAG_*`` per vehicle.
    stats : (N_STATS,) float64, accumulated: see ``STAT_*``.
    """
    n = p.shape[0]
    n_obs = geom.shape[0]
    all_pairs = prm.all_pairs
    if all_pairs:
        start = np.zeros(1, dtype=np.int64)
        nbr = np.zeros(0, dtype=np.int64)
        max_nbr = n - 1
    else:
        start, nbr = neighbour_lists(n, pairs)
        max_nbr = 0
        for i in range(n):
            max_nbr = max(max_nbr, start[i + 1] - start[i])
    cap = max(max_nbr + n_obs, 1)
    rows = np.empty((cap, 3))
    b = np.empty(cap)
    hs = np.empty(cap)
    u_i = np.empty(3)
    bc, br = bounding_spheres(geom, ms, mc)
    r_obs = prm.range_obs_m
    r_uav2 = prm.range_uav_m * prm.range_uav_m * (1.0 + 1e-12)
    for i in range(n):
        if not alive[i]:
            u_out[i, 0], u_out[i, 1], u_out[i, 2] = u_nom[i, 0], u_nom[i, 1], u_nom[i, 2]
            flags[i] = FLAG_LOST
            continue
        k = 0
        inside = False
        cnt = n if all_pairs else start[i + 1] - start[i]
        for q in range(cnt):
            j = q if all_pairs else nbr[start[i] + q]
            if j == i:
                continue
            qx = p[i, 0] - p[j, 0]
            qy = p[i, 1] - p[j, 1]
            qz = p[i, 2] - p[j, 2]
            if qx * qx + qy * qy + qz * qz > r_uav2:
                continue  # cheap pre-check; pair_barrier decides exactly at the range
            nx, ny, nz, e, h, bij, share = pair_barrier(p, v, i, j, alive[j], prm)
            if e == math.inf:
                continue
            rows[k, 0], rows[k, 1], rows[k, 2] = -nx, -ny, -nz
            b[k] = share * bij
            hs[k] = h
            inside = inside or e < -prm.slack_m
            k += 1
        for m in range(n_obs):
            qx = p[i, 0] - bc[m, 0]
            qy = p[i, 1] - bc[m, 1]
            qz = p[i, 2] - bc[m, 2]
            reach = r_obs + br[m]
            if qx * qx + qy * qy + qz * qz > reach * reach * (1.0 + 1e-12):
                continue  # the surface is farther than the range (inside the bounding sphere)
            gx, gy, gz, e, h, bm = obstacle_barrier(p, v, i, geom, m, ms, mc, prm)
            if e == math.inf:
                continue
            rows[k, 0], rows[k, 1], rows[k, 2] = -gx, -gy, -gz
            b[k] = bm
            hs[k] = h
            inside = inside or e < -prm.slack_m
            k += 1
        stats[STAT_ROWS] += k
        if inside:
            stats[STAT_INSIDE] += 1.0
        flag = filter_vehicle(rows, b, hs, k, inside, u_nom[i], prm, u_i)
        flags[i] = flag
        u_out[i, 0], u_out[i, 1], u_out[i, 2] = u_i[0], u_i[1], u_i[2]
        if flag != FLAG_UNCHANGED:
            dx = u_i[0] - u_nom[i, 0]
            dy = u_i[1] - u_nom[i, 1]
            dz = u_i[2] - u_nom[i, 2]
            ch = math.sqrt(dx * dx + dy * dy + dz * dz)
            stats[STAT_MODIFIED] += 1.0
            stats[STAT_SUM_CHANGE] += ch
            if ch > stats[STAT_MAX_CHANGE]:
                stats[STAT_MAX_CHANGE] = ch
            if flag == FLAG_FALLBACK:
                stats[STAT_FALLBACK] += 1.0
