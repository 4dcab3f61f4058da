"""The local-minimum escape inside the compiled control step (private).

The kernels of ``control/escape.py``'s algorithm (stall test, Metropolis
proposal on the fused potential, detour); the random numbers come from the run's
Generator in Python (:func:`draw_escape`), in the reference's order.  Arguments
are the structures of :mod:`dpafsa.control.structures`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dpafsa.control._kernel_base import _norm3, _orthogonal_unit
from dpafsa.fields.kernels import PAR_CONTACT, ROW_OBSTACLE, ROW_UAV, field_value
from dpafsa.numerics.geometry import sdf_one, sum_sq
from dpafsa.numerics.summation import pairwise_sum

ESC_ACCEPTED, ESC_REJECTED = 0, 1
"""Indices of ``EscapeMemory.counts`` (``escape.EscapeState.counts``)."""


@njit(cache=True)
def _repulsive_potential(i, y, p, alive, field):
    """U_rep(y) of vehicle i: the others' and the obstacles' Eq. 6/7 potential at y
    (``fields.point_potential``; inf at contact)."""
    par, geom, ms, mc = field.par, field.geom, field.n_spheres, field.n_cylinders
    n = p.shape[0]
    buf = np.empty(max(n, geom.shape[0]))
    m = 0
    contact = False
    c_uav = par[ROW_UAV, PAR_CONTACT]
    for j in range(n):
        if j == i or not alive[j]:
            continue
        dist = math.sqrt(sum_sq(y[0] - p[j, 0], y[1] - p[j, 1], y[2] - p[j, 2]))
        buf[m] = field_value(dist, par, ROW_UAV)[0]
        m += 1
        if dist <= c_uav:
            contact = True
    u_rep = pairwise_sum(buf, 0, m) if m else 0.0
    if contact:
        u_rep = np.inf
    if geom.shape[0]:
        c_obs = par[ROW_OBSTACLE, PAR_CONTACT]
        contact = False
        for o in range(geom.shape[0]):
            d = sdf_one(y[0], y[1], y[2], geom, o, ms, mc)[0]
            buf[o] = field_value(d, par, ROW_OBSTACLE)[0]
            if d <= c_obs:
                contact = True
        u_rep = u_rep + pairwise_sum(buf, 0, geom.shape[0])
        if contact:
            u_rep = np.inf
    return u_rep


@njit(cache=True)
def _fused_potential(i, y, goal, u_rep, control):
    """Phi_i(y) of the escape's Metropolis test (``control/escape.py``, step 3): the
    attraction to the goal (its saturated form beyond a_max / k1) plus k3 U_rep(y)."""
    k1, k3, a_max = control.k1, control.k3, control.a_max_mps2
    dist = _norm3(y[0] - goal[i, 0], y[1] - goal[i, 1], y[2] - goal[i, 2])
    r_sat = a_max / k1
    if control.saturate and dist > r_sat:
        att = a_max * (dist - 0.5 * r_sat)
    else:
        att = 0.5 * k1 * dist * dist
    return att + k3 * u_rep


@njit(cache=True)
def _line_clear(a, b, geom, ms, mc, clearance):
    """No obstacle within ``clearance`` of 16 samples of the segment a -> b."""
    if geom.shape[0] == 0:
        return True
    step = 1.0 / 15.0
    best = np.inf
    for k in range(16):
        s = 1.0 if k == 15 else k * step
        x = a[0] + s * (b[0] - a[0])
        y = a[1] + s * (b[1] - a[1])
        z = a[2] + s * (b[2] - a[2])
        for o in range(geom.shape[0]):
            d = sdf_one(x, y, z, geom, o, ms, mc)[0]
            if d < best or d != d:
                best = d
    return best > clearance


@njit(cache=True)
def escape_update(t, vehicles, forces, field, control, escape, work):
    """Advance the escape (``escape.EscapeState.update``, module docstring of
    ``control/escape.py``) and write the detour ``work.delta`` (N, 3).

    ``work`` (``structures.StepScratch``): ``goal`` (N, 3) each vehicle's slot position
    and ``pull`` (N, 3) its position terms are read; ``delta`` is written; ``speed``,
    ``err``, ``pull_n``, ``gdir``, ``opposed``, ``g``, ``d``, ``q`` are work arrays.

    Returns ``(n_due, detour)``.  The random numbers of the proposals come from
    the run's Generator in Python, in the reference's order (per due vehicle, in
    index order: ``standard_normal(3)``, ``uniform(0, backward_bias)``,
    ``uniform()``; :func:`draw_escape`): a first call (``escape.n_ready[0]`` 0)
    ends the escapes that are over, advances the stall timers and, when some
    vehicles are due to propose, returns their number ``n_due > 0`` without
    proposing; the caller writes the draws into ``escape.draws``, sets
    ``n_ready[0]`` and calls again, which skips the timers (already advanced)
    and makes the proposals.  With a plug-in field (``field.compiled`` False)
    that second call writes the points whose repulsive potential it needs into
    ``escape.query`` and returns ``-n_due`` (nothing decided); the caller writes
    ``escape.rep_u``, sets ``n_ready[2]`` and calls a third time.  Otherwise
    ``n_due`` is 0 and ``detour`` says whether any vehicle has a detour.
    """
    p, v, alive = vehicles.p, vehicles.v, vehicles.alive
    goal, pull, delta = work.goal, work.pull, work.delta
    obstacle_force = forces.obstacle_force
    geom, ms, mc = field.geom, field.n_spheres, field.n_cylinders
    timer, direction, active = escape.timer_s, escape.direction, escape.active
    active_since, pending, retry_left = escape.active_since_s, escape.pending, escape.retry_left_s
    n_prop, counts, draws = escape.n_proposals, escape.counts, escape.draws
    have_draws = escape.n_ready[0] > 0
    ask = have_draws and not field.compiled and escape.n_ready[2] == 0
    n = p.shape[0]
    dt = control.dt_s
    s_err, s_speed = control.stall_error_m, control.stall_speed_mps
    speed = work.speed
    busy = False
    for i in range(n):
        speed[i] = math.sqrt(sum_sq(v[i, 0], v[i, 1], v[i, 2]))
        if active[i] or pending[i] or timer[i] != 0.0 or not speed[i] >= s_speed:
            busy = True
    delta[:] = 0.0
    if not busy and not have_draws:
        return 0, False
    err, pull_n, gdir, opposed = work.err, work.pull_n, work.gdir, work.opposed
    for i in range(n):
        err[i] = _norm3(p[i, 0] - goal[i, 0], p[i, 1] - goal[i, 1], p[i, 2] - goal[i, 2])
        pull_n[i] = _norm3(pull[i, 0], pull[i, 1], pull[i, 2])
        den = max(pull_n[i], 1e-12)
        for c in range(3):
            gdir[i, c] = pull[i, c] / den
        f = obstacle_force
        opposed[i] = (f[i, 0] * gdir[i, 0] + f[i, 2] * gdir[i, 2]) + f[i, 1] * gdir[i, 1] < 0.0
    if not have_draws:
        clearance = control.clearance_m
        for i in range(n):
            if not active[i]:
                continue
            clear = _line_clear(p[i], goal[i], geom, ms, mc, clearance)
            if not alive[i] or err[i] <= s_err or clear:
                active[i] = False
                pending[i] = False
            elif t - active_since[i] >= control.hold_time_s:
                active[i] = False
                pending[i] = True
        n_due = 0
        for i in range(n):
            pending[i] = pending[i] and alive[i] and err[i] > s_err
            stalled = (
                alive[i]
                and not active[i]
                and err[i] > s_err
                and pull_n[i] > 0
                and speed[i] < s_speed
                and opposed[i]
            )
            timer[i] = timer[i] + dt if stalled else 0.0
            retry_left[i] = max(retry_left[i] - dt, 0.0)
            due = timer[i] >= control.stall_time_s or (pending[i] and retry_left[i] <= 0.0)
            if due and not active[i]:
                n_due += 1
        if n_due:
            return n_due, False
    g, d, q = work.g, work.d, work.q
    look = control.lookahead_m
    m = 0
    for i in range(n):
        if not have_draws:
            break
        due = timer[i] >= control.stall_time_s or (pending[i] and retry_left[i] <= 0.0)
        if not due or active[i]:
            continue
        if pull_n[i] > 0:
            for c in range(3):
                g[c] = gdir[i, c]
        else:
            for c in range(3):
                g[c] = -(p[i, c] - goal[i, c]) / err[i]
        nrm = _orthogonal_unit(draws[m, :3], g)
        beta = draws[m, 3]
        u01 = draws[m, 4]
        m += 1
        for c in range(3):
            d[c] = nrm[c] - beta * g[c]
        dn = _norm3(d[0], d[1], d[2])
        for c in range(3):
            d[c] = d[c] / dn
            q[c] = p[i, c] + look * d[c]
        if ask:
            for c in range(3):
                escape.query[m - 1, 0, c] = q[c]
                escape.query[m - 1, 1, c] = p[i, c]
            escape.query_vehicle[m - 1] = i
            continue
        if field.compiled:
            u_q = _repulsive_potential(i, q, p, alive, field)
            u_p = _repulsive_potential(i, p[i], p, alive, field)
        else:
            u_q, u_p = escape.rep_u[m - 1, 0], escape.rep_u[m - 1, 1]
        phi_q = _fused_potential(i, q, goal, u_q, control)
        d_phi = phi_q - _fused_potential(i, p[i], goal, u_p, control)
        temp = control.t_initial * control.cooling ** float(n_prop[i])
        n_prop[i] += 1
        accept = math.isfinite(d_phi) and (d_phi < 0 or u01 < math.exp(-d_phi / temp))
        if accept:
            active[i] = True
            active_since[i] = t
            for c in range(3):
                direction[i, c] = d[c]
            pending[i] = False
            timer[i] = 0.0
            counts[ESC_ACCEPTED] += 1
        else:
            timer[i] = control.stall_time_s - control.retry_s
            retry_left[i] = control.retry_s
            counts[ESC_REJECTED] += 1
    if ask and m:
        escape.n_ready[1] = m
        return -m, False
    escape.n_ready[0] = 0
    escape.n_ready[1] = 0
    escape.n_ready[2] = 0
    any_active = False
    for i in range(n):
        if not active[i]:
            continue
        any_active = True
        for c in range(3):
            d[c] = direction[i, c]
        f0, f1, f2 = obstacle_force[i, 0], obstacle_force[i, 1], obstacle_force[i, 2]
        fn = _norm3(f0, f1, f2)
        if fn > 0 and (d[0] * f0 + d[1] * f1) + d[2] * f2 < 0:
            g[0], g[1], g[2] = f0 / fn, f1 / fn, f2 / fn
            d = _orthogonal_unit(d, g)
        elif fn == 0 and pull_n[i] > 0:
            if (d[0] * gdir[i, 0] + d[1] * gdir[i, 1]) + d[2] * gdir[i, 2] < 0:
                d = _orthogonal_unit(d, gdir[i])
        for c in range(3):
            delta[i, c] = (p[i, c] + look * d[c]) - goal[i, c]
    return 0, any_active


def draw_escape(rng: np.random.Generator, n_due: int, backward_bias: float) -> np.ndarray:
    """The random numbers of ``n_due`` escape proposals, (n_due, 5), in the reference's order."""
    out = np.empty((n_due, 5))
    for m in range(n_due):
        out[m, :3] = rng.standard_normal(3)
        out[m, 3] = rng.uniform(0.0, backward_bias)
        out[m, 4] = rng.uniform()
    return out
