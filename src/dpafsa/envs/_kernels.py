"""Compiled stages of W worlds stepped together (private to :mod:`dpafsa.envs`).

Each stage loops over the worlds and, inside a world, calls the kernels the
simulator runs (``control/_step.py``: :func:`control_inputs`,
:func:`safety_filter`, :func:`integrate`; ``sensing/kernels.py``:
:func:`measure_state`, :func:`exchange_states`), in the order of
``_step.advance``; there is no second copy of the law here.  What is new is
only what learning needs: the agents' actions enter between the law and the
safety filter, and the observation and reward of every agent are computed.

Arrays carry the world as their leading axis; the structures below group
what travels together (STYLE.md, "Compiled kernels take a few named
structures").  Python is entered between stages only for allocation events
and escape draws, and only for the worlds that have one.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from dpafsa.control._kernel_base import P_A_MAX, P_DT
from dpafsa.control._step import control_inputs, integrate, safety_filter
from dpafsa.fields._kernels import _sdf_one
from dpafsa.sensing.kernels import exchange_states, measure_state

ACTION_RESIDUAL, ACTION_FULL = 0, 1


class Worlds(NamedTuple):
    """Vehicle state of W worlds of N vehicles (all arrays W-leading, updated in place).

    k (W,) int64 control step; p, v (W, N, 3) true position [m] / velocity [m/s];
    alive (W, N) bool; slot_of (W, N) int64 slot in the current set (-1 none);
    fail_t (W, N) failure time [s]; lp, lv (W, K+1, 3) leader states at every step.
    """

    k: np.ndarray
    p: np.ndarray
    v: np.ndarray
    alive: np.ndarray
    slot_of: np.ndarray
    fail_t: np.ndarray
    lp: np.ndarray
    lv: np.ndarray


class Law(NamedTuple):
    """The controller's parameters per world (the arguments of ``_step.control_inputs``).

    slots (W, S, 3) padded, n_slots (W,); receivers, senders (W, E) padded, n_edges (W,);
    pinned (W, S) bool; par (field parameters), prm (``_step`` parameter vector) shared;
    geom (W, M, 6) obstacles, ms, mc their sphere and cylinder counts.
    """

    slots: np.ndarray
    n_slots: np.ndarray
    receivers: np.ndarray
    senders: np.ndarray
    n_edges: np.ndarray
    pinned: np.ndarray
    par: np.ndarray
    geom: np.ndarray
    ms: int
    mc: int
    prm: np.ndarray


class Escape(NamedTuple):
    """The escape memory of every world (``EscapeState``'s arrays, W-leading)."""

    timer: np.ndarray
    direction: np.ndarray
    active: np.ndarray
    active_since: np.ndarray
    pending: np.ndarray
    retry_left: np.ndarray
    n_prop: np.ndarray
    counts: np.ndarray


class Sensing(NamedTuple):
    """What the controllers see (``dpafsa.sensing``), W-leading where per world.

    on: sensing modelled (else the exact state); meas_steps (M,) shared; errors
    (W, M, N, 6); cursor (W, 1); held (W, N, 6); exchange; ring, ring_m, last_rx,
    rx_step, marks per world; latency_steps, loss_p shared; loss_seeds (W, N);
    compensate.
    """

    on: bool
    meas_steps: np.ndarray
    errors: np.ndarray
    cursor: np.ndarray
    held: np.ndarray
    exchange: bool
    ring: np.ndarray
    ring_m: np.ndarray
    last_rx: np.ndarray
    rx_step: np.ndarray
    marks: np.ndarray
    latency_steps: int
    loss_p: float
    loss_seeds: np.ndarray
    compensate: bool


class Safety(NamedTuple):
    """The decentralized safety filter per world: on, geom (W, M', 6), ms, mc, prm, stats (W, .)."""

    on: bool
    geom: np.ndarray
    ms: int
    mc: int
    prm: np.ndarray
    stats: np.ndarray


class Reward(NamedTuple):
    """Reward weights and the separation they are judged on (``scenario.env.reward``).

    w_error [1/(m s)], w_separation [1/(m s)], w_effort [s^3/m^2], w_collision [1];
    d_min_m, contact_uav_m (2 r_o), contact_obs_m (r_o) [m].
    """

    w_error: float
    w_separation: float
    w_effort: float
    w_collision: float
    d_min_m: float
    contact_uav_m: float
    contact_obs_m: float


# ---------------------------------------------------------------------------- stage 1: sense
@njit(cache=True)
def sense_worlds(todo, wo, law, sens, steps, next_event, due):
    """Mark failures, measure, exchange at each world's step k; flag allocations due.

    ``_step.advance``'s head of step k: vehicles whose failure time has passed are
    dead (slot freed); with sensing, the measurement and the neighbour exchange of
    step k; ``due[w]`` is True when an allocation is due (``t + 1e-9 >=
    next_event[w]`` or a vehicle was lost).  At k == steps (the episode's end) only
    the failures are marked.
    """
    n = wo.p.shape[1]
    dt = law.prm[P_DT]
    for w in range(todo.shape[0]):
        due[w] = False
        if not todo[w]:
            continue
        k = wo.k[w]
        t = k * dt
        lost = False
        any_alive = False
        for i in range(n):
            wo.alive[w, i] = wo.fail_t[w, i] > t
            any_alive = any_alive or wo.alive[w, i]
            if not wo.alive[w, i] and wo.slot_of[w, i] >= 0:
                lost = True
        if k >= steps:
            continue
        for i in range(n):
            if not wo.alive[w, i]:
                wo.slot_of[w, i] = -1
        if sens.on:
            m = measure_state(
                k, wo.p[w], wo.v[w], sens.meas_steps, sens.errors[w], sens.cursor[w],
                sens.held[w],
            )  # fmt: skip
            if sens.exchange:
                exchange_states(
                    k, m, sens.held[w], sens.ring[w], sens.ring_m[w], sens.last_rx[w],
                    sens.rx_step[w], sens.marks[w], sens.latency_steps, sens.loss_p,
                    sens.loss_seeds[w],
                )  # fmt: skip
        due[w] = any_alive and (t + 1e-9 >= next_event[w] or lost)


# ---------------------------------------------------------------------------- stage 2: law
@njit(cache=True)
def control_worlds(todo, wo, law, esc, sens, draws, draw_start, draw_count, u_law, n_due):
    """Eq. 8 input of every vehicle of every world in ``todo`` into ``u_law`` (W, N, 3).

    ``_step.control_inputs`` per world (fields, consensus, escape, saturation).
    ``n_due[w] > 0``: world w needs that many escape draws and its ``u_law`` is not
    written; call again for it with its draws in ``draws[draw_start[w]:][:draw_count[w]]``.
    """
    dt = law.prm[P_DT]
    n = wo.p.shape[1]
    no_rx = np.zeros((0, 0), dtype=np.int64)
    no_view = np.zeros((0, 0, 6))
    no_plan = np.zeros((2, n, 3))
    no_planned = np.zeros(n, dtype=np.bool_)
    plan_stats = np.zeros(3)
    use_view = sens.on and sens.exchange
    comp_view = use_view and sens.compensate
    for w in range(todo.shape[0]):
        n_due[w] = 0
        if not todo[w]:
            continue
        k = wo.k[w]
        if sens.on:
            pc = sens.held[w, :, :3].copy()
            vc = sens.held[w, :, 3:].copy()
        else:
            pc = wo.p[w]
            vc = wo.v[w]
        view = sens.last_rx[w] if use_view else no_view
        rx = sens.rx_step[w] if use_view else no_rx
        d0 = draw_start[w]
        dw = draws[d0 : d0 + draw_count[w]]
        ns, ne = law.n_slots[w], law.n_edges[w]
        have_draws = dw.shape[0] > 0
        n_due[w] = control_inputs(
            k * dt, pc, vc, wo.alive[w], wo.slot_of[w], wo.lp[w, k], wo.lv[w, k],
            law.slots[w, :ns], law.receivers[w, :ne], law.senders[w, :ne], law.pinned[w, :ns],
            law.par, law.geom[w], law.ms, law.mc, law.prm,
            esc.timer[w], esc.direction[w], esc.active[w], esc.active_since[w], esc.pending[w],
            esc.retry_left[w], esc.n_prop[w], esc.counts[w], dw, have_draws,
            view, use_view, rx, comp_view,
            False, 0.0, 1.0, no_plan, no_plan, no_plan[:1], no_plan[0, 0], no_planned,
            plan_stats, u_law[w],
        )  # fmt: skip


# ---------------------------------------------------------------------------- stage 3: act
@njit(cache=True)
def act_worlds(todo, wo, law, sens, safe, mode, u_law, action, u_cmd, u_applied, finite):
    """The agents' actions, the safety filter and Eq. 1 for every world in ``todo``.

    ``u_cmd = u_law + action`` (residual) or ``action`` (full), each row longer
    than a_max scaled onto it (rows within a_max are untouched, so a zero residual
    gives the law's input bit for bit); then the decentralized safety filter
    (``_step.safety_filter``, on what the controllers see) when ``safe.on``; then
    the double integrator (``_step.integrate``).  Dead vehicles keep their
    position, their velocity and applied input are zero.  ``k`` advances by one;
    ``finite[w]`` is False when world w's new state is not finite.
    """
    n = wo.p.shape[1]
    a_max = law.prm[P_A_MAX]
    p_next = np.empty((n, 3))
    v_next = np.empty((n, 3))
    for w in range(todo.shape[0]):
        finite[w] = True
        if not todo[w]:
            continue
        u = u_cmd[w]
        for i in range(n):
            if not wo.alive[w, i]:
                u[i, 0] = 0.0
                u[i, 1] = 0.0
                u[i, 2] = 0.0
                continue
            for c in range(3):
                if mode == ACTION_RESIDUAL:
                    u[i, c] = u_law[w, i, c] + action[w, i, c]
                else:
                    u[i, c] = action[w, i, c]
            norm = math.sqrt((u[i, 0] * u[i, 0] + u[i, 1] * u[i, 1]) + u[i, 2] * u[i, 2])
            if norm > a_max:
                s = a_max / norm
                u[i, 0] = u[i, 0] * s
                u[i, 1] = u[i, 1] * s
                u[i, 2] = u[i, 2] * s
        if safe.on:
            if sens.on:
                pc = sens.held[w, :, :3].copy()
                vc = sens.held[w, :, 3:].copy()
            else:
                pc = wo.p[w]
                vc = wo.v[w]
            safety_filter(
                pc, vc, u, wo.alive[w], safe.geom[w], safe.ms, safe.mc, safe.prm, safe.stats[w]
            )
        ua = u_applied[w]
        integrate(wo.p[w], wo.v[w], u, law.prm, p_next, v_next, ua)
        ok = True
        for i in range(n):
            if wo.alive[w, i]:
                for c in range(3):
                    wo.p[w, i, c] = p_next[i, c]
                    wo.v[w, i, c] = v_next[i, c]
            else:
                for c in range(3):
                    wo.v[w, i, c] = 0.0
                    ua[i, c] = 0.0
            for c in range(3):
                ok = ok and math.isfinite(wo.p[w, i, c]) and math.isfinite(wo.v[w, i, c])
        finite[w] = ok
        wo.k[w] += 1


# ---------------------------------------------------------------------------- stage 4: observe
@njit(cache=True)
def _take_nearest(d, count):
    """Index and value of the smallest finite ``d[:count]`` (-1, inf if none); marks it taken."""
    best, val = -1, np.inf
    for j in range(count):
        if d[j] < val:
            best, val = j, d[j]
    if best >= 0:
        d[best] = np.inf
    return best, val


@njit(cache=True)
def observe_worlds(todo, wo, law, rew, n_nb, n_obs_pts, u_applied, obs, reward, contact):
    """Observation (W, N, D) float32, reward (W, N) and contact (W, N) of every agent.

    Layout of one agent's row (``dpafsa.envs.layout``): formation error e_i =
    p_i - (p_leader + c_i) (3) [m]; velocity v_i - v_leader (3) [m/s]; slot c_i (3)
    [m]; the ``n_nb`` nearest alive vehicles, nearest first: p_j - p_i (3), v_j - v_i
    (3), 1 (mask); the ``n_obs_pts`` nearest obstacles, nearest first: the nearest
    surface point minus p_i (3), 1 (mask); absent entries are zeros.  A dead agent's
    row is zeros and its reward 0.  Reward (``EnvRewardConfig``): ``-dt (w_e |e_i|
    + w_s s_i + w_u |u_i|^2) - w_c c_i``; contact: distance < 2 r_o to a vehicle or
    < r_o to an obstacle surface (``metrics.safety``).
    """
    n = wo.p.shape[1]
    n_geo = law.geom.shape[1]
    dt = law.prm[P_DT]
    d_nb = np.empty(n)
    d_ob = np.empty(max(n_geo, 1))
    g_ob = np.empty((max(n_geo, 1), 3))
    for w in range(todo.shape[0]):
        if not todo[w]:
            continue
        k = wo.k[w]
        lp = wo.lp[w, k]
        lv = wo.lv[w, k]
        for i in range(n):
            row = obs[w, i]
            row[:] = 0.0
            reward[w, i] = 0.0
            contact[w, i] = False
            if not wo.alive[w, i]:
                continue
            s = wo.slot_of[w, i]
            e2 = 0.0
            for c in range(3):
                off = law.slots[w, s, c] if s >= 0 else 0.0
                e = wo.p[w, i, c] - (lp[c] + off) if s >= 0 else 0.0
                e2 += e * e
                row[c] = e
                row[3 + c] = wo.v[w, i, c] - lv[c]
                row[6 + c] = off
            shortfall = 0.0
            hit = False
            for j in range(n):
                d_nb[j] = np.inf
                if j == i or not wo.alive[w, j]:
                    continue
                dx = wo.p[w, j, 0] - wo.p[w, i, 0]
                dy = wo.p[w, j, 1] - wo.p[w, i, 1]
                dz = wo.p[w, j, 2] - wo.p[w, i, 2]
                d = math.sqrt((dx * dx + dy * dy) + dz * dz)
                d_nb[j] = d
                shortfall += max(0.0, rew.d_min_m - d)
                hit = hit or d < rew.contact_uav_m
            base = 9
            for q in range(n_nb):
                j, _ = _take_nearest(d_nb, n)
                if j < 0:
                    break
                for c in range(3):
                    row[base + 7 * q + c] = wo.p[w, j, c] - wo.p[w, i, c]
                    row[base + 7 * q + 3 + c] = wo.v[w, j, c] - wo.v[w, i, c]
                row[base + 7 * q + 6] = 1.0
            for m in range(n_geo):
                d, gx, gy, gz = _sdf_one(
                    wo.p[w, i, 0], wo.p[w, i, 1], wo.p[w, i, 2], law.geom[w], m, law.ms, law.mc
                )
                d_ob[m] = d
                g_ob[m, 0], g_ob[m, 1], g_ob[m, 2] = gx, gy, gz
                shortfall += max(0.0, rew.d_min_m - d)
                hit = hit or d < rew.contact_obs_m
            base = 9 + 7 * n_nb
            for q in range(n_obs_pts):
                m, dm = _take_nearest(d_ob, n_geo)
                if m < 0:
                    break
                for c in range(3):
                    row[base + 4 * q + c] = -dm * g_ob[m, c]
                row[base + 4 * q + 3] = 1.0
            u2 = 0.0
            for c in range(3):
                u2 += u_applied[w, i, c] * u_applied[w, i, c]
            r = -dt * (
                rew.w_error * math.sqrt(e2) + rew.w_separation * shortfall + rew.w_effort * u2
            )
            if hit:
                r -= rew.w_collision
            reward[w, i] = r
            contact[w, i] = hit
