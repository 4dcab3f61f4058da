"""The compiled control step (private): Eq. 8, the repulsive fields, the escape, Eq. 1.

One implementation of the per-step pipeline, in numba, over structure-of-arrays
state.  :class:`dpafsa.control.controller.FormationController` calls
:func:`control_inputs` once per control cycle (the HIL companion does that);
:func:`advance` runs many steps of the closed loop (control + double
integrator + recording) per call and returns to Python only when an
allocation is due, the run ends or the state became non-finite.

Every kernel repeats the floating-point operations of the NumPy code it
replaced (``control/reference.py`` keeps that code as the reference of the
differential tests) in the same order where NumPy's order is known: row norms
of ``np.linalg.norm(x, axis=-1)`` sum x, y, z in order, ``np.einsum`` norms
associate ``(x^2 + z^2) + y^2`` (``fields._kernels._sum_sq``), reductions
along a contiguous axis use NumPy's pairwise summation (:func:`_np_sum`).
Known differences, at the level of the last bits: 3-vector dot products (NumPy
calls BLAS ``ddot``, which may fuse multiply-adds), scalar ``exp``/``sin``/
``cos`` (libm here, NumPy's SIMD loops there), and above
``forces.DENSE_FORCE_LIMIT`` vehicles the order in which UAV pairs are summed
(here always i ascending, then j ascending, from a cell list; there the
KD-tree's order).

Parameter vector ``prm`` (float64), indices ``P_*`` below.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dpafsa.allocation.milp.result import plan_state_into
from dpafsa.control._escape import escape_update
from dpafsa.control._kernel_base import (
    P_A_MAX,
    P_DENSE_LIMIT,
    P_DT,
    P_ESCAPE,
    P_K1,
    P_K2,
    P_K3,
    P_SATURATE,
    P_V_MAX,
    _norm3,
    _saturate_rows,
)
from dpafsa.control._neighbours import cell_pairs, repulsion
from dpafsa.safety.barrier import PRM_ALL_PAIRS, PRM_RANGE_UAV, filter_decentralized
from dpafsa.sensing.kernels import exchange_states, measure_state

EV_DONE, EV_ALLOC, EV_NONFINITE, EV_DRAWS = 0, 1, 2, 3
"""Why :func:`advance` returned: run finished, allocation due, non-finite state,
escape proposals need random numbers."""


# ---------------------------------------------------------------------------- Eq. 8


@njit(cache=True)
def position_terms(
    p, offsets, slot_of, leader_p, receivers, senders, pinned_slot, k1, inv, view, use_view,
    rx_step, compensate, dt, out,
):  # fmt: skip
    """The two k_u1 terms of Eq. 8 (``consensus.position_terms``) into ``out`` (N, 3).

    ``inv`` (S,) int64 scratch receives the vehicle of each slot (-1 empty).  With
    ``use_view`` the sender's position on edge (receiver i, sender j) is
    ``view[i, j, :3]``, the state i last received from j (``dpafsa.sensing``: latency
    and loss), instead of ``p[j]``; with ``compensate`` too it is predicted at the
    received velocity over its age, ``view[i, j, :3] + view[i, j, 3:] * age`` with
    ``age = (rx_step[i, i] - rx_step[i, j]) * dt`` [s] (``neighbour_compensation =
    "extrapolate"``; ``rx_step`` (N, N) int64 the measurement steps).
    """
    n = p.shape[0]
    inv[:] = -1
    for i in range(n):
        if slot_of[i] >= 0:
            inv[slot_of[i]] = i
    x = np.empty((n, 3))
    acc = np.zeros((n, 3))
    has_sender = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        for c in range(3):
            x[i, c] = (p[i, c] - offsets[i, c]) - leader_p[c]
    for e in range(receivers.shape[0]):
        vr = inv[receivers[e]]
        vs = inv[senders[e]]
        if vr >= 0 and vs >= 0:
            if use_view and compensate:
                age = (rx_step[vr, vr] - rx_step[vr, vs]) * dt
                for c in range(3):
                    p_s = view[vr, vs, c] + view[vr, vs, 3 + c] * age
                    x_s = (p_s - offsets[vs, c]) - leader_p[c]
                    acc[vr, c] += x[vr, c] - x_s
            elif use_view:
                for c in range(3):
                    x_s = (view[vr, vs, c] - offsets[vs, c]) - leader_p[c]
                    acc[vr, c] += x[vr, c] - x_s
            else:
                for c in range(3):
                    acc[vr, c] += x[vr, c] - x[vs, c]
            has_sender[vr] = True
    for i in range(n):
        if slot_of[i] < 0:
            out[i, 0] = 0.0
            out[i, 1] = 0.0
            out[i, 2] = 0.0
            continue
        pin = 1.0 if (pinned_slot[slot_of[i]] or not has_sender[i]) else 0.0
        for c in range(3):
            out[i, c] = (-k1) * acc[i, c] - (k1 * pin) * x[i, c]


@njit(cache=True)
def consensus(pull, v, slot_of, v_ref, force, prm, u):
    """Eq. 8 and its saturation (``consensus.consensus_input``) into ``u`` (N, 3).

    ``v_ref`` (N, 3): the velocity each vehicle's damping term tracks (the
    leader's, or a MILP plan's).
    """
    a_max = prm[P_A_MAX]
    k2 = prm[P_K2]
    k3 = prm[P_K3]
    saturate = prm[P_SATURATE] != 0.0
    for i in range(u.shape[0]):
        px, py, pz = pull[i, 0], pull[i, 1], pull[i, 2]
        if saturate:
            n = _norm3(px, py, pz)
            s = min(1.0, a_max / max(n, 1e-300))
            px, py, pz = px * s, py * s, pz * s
        if slot_of[i] < 0:
            u[i, 0] = 0.0
            u[i, 1] = 0.0
            u[i, 2] = 0.0
            continue
        u[i, 0] = (px - k2 * (v[i, 0] - v_ref[i, 0])) + k3 * force[i, 0]
        u[i, 1] = (py - k2 * (v[i, 1] - v_ref[i, 1])) + k3 * force[i, 1]
        u[i, 2] = (pz - k2 * (v[i, 2] - v_ref[i, 2])) + k3 * force[i, 2]
    _saturate_rows(u, a_max)


# ---------------------------------------------------------------------------- one control step


@njit(cache=True)
def control_inputs(
    t, p, v, alive, slot_of, leader_p, leader_v, slots, receivers, senders, pinned_slot,
    par, geom, ms, mc, prm,
    timer, direction, active, active_since, pending, retry_left, n_prop, counts, draws,
    have_draws, view, use_view, rx_step, compensate,
    ref_on, ref_t0, ref_dt, ref_p, ref_v, ref_u, ref_lv, planned, ref_stats, u,
):  # fmt: skip
    """Eq. 8 input of every vehicle at time t (the controller's step after allocation).

    Repulsive fields, consensus terms through the slot topology, the escape's
    stall test, proposal and detour, saturation.  Writes ``u`` (N, 3) [m/s^2]
    and returns 0; or, when escape proposals are due and ``have_draws`` is
    False, returns their number without writing ``u``: call again with
    ``draw_escape(rng, n_due, ...)`` (see :func:`escape_update`).  The escape
    arrays are the controller's memory, updated in place (unused when
    ``prm[P_ESCAPE]`` is 0).  With ``ref_on`` the planned vehicles track a
    MILP plan (``allocation.milp``: knots ``ref_p``, ``ref_v``, ``ref_u`` from
    ``ref_t0`` every ``ref_dt``): offset ``p_ref - p_0`` and damping towards
    ``v_ref`` (``plan_state_into``); ``ref_stats`` accumulates the tracking error
    (sum of squares, samples, max).  ``view``, ``use_view``, ``rx_step``,
    ``compensate``: the neighbour states of the consensus terms
    (:func:`position_terms`).
    """
    n = p.shape[0]
    force = np.empty((n, 3))
    potential = np.empty(n)
    obstacle_force = np.empty((n, 3))
    repulsion(
        p, alive, par, geom, ms, mc, int(prm[P_DENSE_LIMIT]), force, potential, obstacle_force
    )
    offsets = np.zeros((n, 3))
    for i in range(n):
        if alive[i]:
            for c in range(3):
                offsets[i, c] = slots[slot_of[i], c]
    v_ref = np.empty((n, 3))
    for i in range(n):
        for c in range(3):
            v_ref[i, c] = leader_v[c]
    if ref_on:
        p_ref = np.empty((n, 3))
        plan_state_into(t, ref_t0, ref_dt, ref_p, ref_v, ref_u, ref_lv, planned, p_ref, v_ref)
        for i in range(n):
            if planned[i] and alive[i]:
                e2 = 0.0
                for c in range(3):
                    offsets[i, c] = p_ref[i, c] - leader_p[c]
                    e2 += (p[i, c] - p_ref[i, c]) ** 2
                ref_stats[0] += e2
                ref_stats[1] += 1.0
                ref_stats[2] = max(ref_stats[2], math.sqrt(e2))
    inv = np.empty(slots.shape[0], dtype=np.int64)
    pull = np.empty((n, 3))
    k1 = prm[P_K1]
    dt = prm[P_DT]
    position_terms(
        p, offsets, slot_of, leader_p, receivers, senders, pinned_slot, k1, inv, view, use_view,
        rx_step, compensate, dt, pull,
    )  # fmt: skip
    if prm[P_ESCAPE] != 0.0:
        goal = np.empty((n, 3))
        for i in range(n):
            for c in range(3):
                goal[i, c] = leader_p[c] + offsets[i, c]
        delta = np.empty((n, 3))
        n_due, detour = escape_update(
            t, p, v, goal, pull, obstacle_force, alive, par, geom, ms, mc, prm,
            timer, direction, active, active_since, pending, retry_left, n_prop, counts, draws,
            have_draws, delta,
        )  # fmt: skip
        if n_due:
            return n_due
        if detour:
            for i in range(n):
                for c in range(3):
                    offsets[i, c] = offsets[i, c] + delta[i, c]
            position_terms(
                p, offsets, slot_of, leader_p, receivers, senders, pinned_slot, k1, inv, view,
                use_view, rx_step, compensate, dt, pull,
            )  # fmt: skip
    consensus(pull, v, slot_of, v_ref, force, prm, u)
    return 0


@njit(cache=True)
def safety_filter(p, v, u, alive, s_geom, s_ms, s_mc, s_prm, s_stats):
    """The decentralized safety filter (``dpafsa.safety``) applied to ``u`` in place."""
    n = p.shape[0]
    if s_prm[PRM_ALL_PAIRS] > 0.0:
        pairs = np.zeros((0, 2), dtype=np.int64)
    else:
        pairs = cell_pairs(p, np.ones(n, dtype=np.bool_), s_prm[PRM_RANGE_UAV])
    u_out = np.empty((n, 3))
    flags = np.empty(n, dtype=np.int64)
    filter_decentralized(p, v, u, alive, s_geom, s_ms, s_mc, s_prm, pairs, u_out, flags, s_stats)
    u[:] = u_out


# ---------------------------------------------------------------------------- Eq. 1


@njit(cache=True)
def integrate(p, v, u, prm, p_next, v_next, u_applied):
    """``DoubleIntegrator.step``: exact ZOH of the saturated input, |v| clipped to v_max."""
    dt, a_max, v_max = prm[P_DT], prm[P_A_MAX], prm[P_V_MAX]
    for i in range(p.shape[0]):
        ux, uy, uz = u[i, 0], u[i, 1], u[i, 2]
        s = min(1.0, a_max / max(_norm3(ux, uy, uz), 1e-300))
        ux, uy, uz = ux * s, uy * s, uz * s
        tx, ty, tz = v[i, 0] + ux * dt, v[i, 1] + uy * dt, v[i, 2] + uz * dt
        s = min(1.0, v_max / max(_norm3(tx, ty, tz), 1e-300))
        nx, ny, nz = tx * s, ty * s, tz * s
        if nx != tx or ny != ty or nz != tz:
            ux = (nx - v[i, 0]) / dt
            uy = (ny - v[i, 1]) / dt
            uz = (nz - v[i, 2]) / dt
        v_next[i, 0], v_next[i, 1], v_next[i, 2] = nx, ny, nz
        u_applied[i, 0], u_applied[i, 1], u_applied[i, 2] = ux, uy, uz
        p_next[i, 0] = (p[i, 0] + v[i, 0] * dt) + ((0.5 * ux) * dt) * dt
        p_next[i, 1] = (p[i, 1] + v[i, 1] * dt) + ((0.5 * uy) * dt) * dt
        p_next[i, 2] = (p[i, 2] + v[i, 2] * dt) + ((0.5 * uz) * dt) * dt


# ---------------------------------------------------------------------------- the loop


@njit(cache=True)
def advance(
    k, steps, skip_alloc, next_alloc_s, p, v, slot_of, slot_base, fail_t, lp_all, lv_all, rec, j,
    p_out, v_out, u_out, lp_out, lv_out, slot_out, alive_out,
    slots, receivers, senders, pinned_slot, par, geom, ms, mc, prm,
    timer, direction, active, active_since, pending, retry_left, n_prop, counts, draws,
    safe_on, s_geom, s_ms, s_mc, s_prm, s_stats,
    sense_on, meas_steps, errors, cursor, held, exchange, ring, ring_m, last_rx, rx_step, marks,
    latency_steps, loss_p, loss_seeds, compensate,
    ref_on, ref_t0, ref_dt, ref_p, ref_v, ref_u, ref_lv, planned, ref_stats,
):  # fmt: skip
    """Fly steps k, k+1, ... of the closed loop until an event; return ``(k, j, event, n_due)``.

    Step k: vehicles whose failure time has passed are marked dead (their slot
    freed, state frozen, velocity zeroed); if an allocation is due (``t + 1e-9 >=
    next_alloc_s``, or a vehicle was lost since the last step) and ``skip_alloc``
    is False, return ``EV_ALLOC`` at k before touching the state, else compute the
    input (:func:`control_inputs`), record sample ``j`` when ``rec[j] == k``,
    integrate (:func:`integrate`).  ``EV_DONE`` after the last sample (k ==
    steps), ``EV_NONFINITE`` when the new state is not finite (k is that step),
    ``EV_DRAWS`` when escape proposals are due at step k: call again at k with
    ``skip_alloc`` True and ``draws = draw_escape(rng, n_due, ...)`` (a non-empty
    ``draws`` is used for step k only).  ``p`` and ``v`` are updated in place.
    """
    n = p.shape[0]
    dt = prm[P_DT]
    alive = np.empty(n, dtype=np.bool_)
    u = np.zeros((n, 3))
    p_next = np.empty((n, 3))
    v_next = np.empty((n, 3))
    u_app = np.empty((n, 3))
    slot_now = np.empty(n, dtype=np.int64)
    n_rec = rec.shape[0]
    have_draws = draws.shape[0] > 0
    use_view = sense_on and exchange
    comp_view = use_view and compensate
    while True:
        t = k * dt
        lost = False
        any_alive = False
        for i in range(n):
            alive[i] = fail_t[i] > t
            any_alive = any_alive or alive[i]
            if not alive[i] and slot_of[i] >= 0:
                lost = True
        if k < steps:
            for i in range(n):
                if not alive[i]:
                    slot_of[i] = -1
            pc, vc = p, v
            if sense_on:  # idempotent within a step (re-entry after an event)
                m = measure_state(k, p, v, meas_steps, errors, cursor, held)
                if exchange:
                    exchange_states(
                        k, m, held, ring, ring_m, last_rx, rx_step, marks, latency_steps,
                        loss_p, loss_seeds,
                    )  # fmt: skip
                pc = held[:, :3].copy()
                vc = held[:, 3:].copy()
            if not skip_alloc and any_alive and (t + 1e-9 >= next_alloc_s or lost):
                return k, j, EV_ALLOC, 0
            skip_alloc = False
            n_due = control_inputs(
                t, pc, vc, alive, slot_of, lp_all[k], lv_all[k], slots, receivers, senders,
                pinned_slot, par, geom, ms, mc, prm,
                timer, direction, active, active_since, pending, retry_left, n_prop, counts,
                draws, have_draws, last_rx, use_view, rx_step, comp_view,
                ref_on, ref_t0, ref_dt, ref_p, ref_v, ref_u, ref_lv, planned, ref_stats, u,
            )  # fmt: skip
            have_draws = False
            if n_due:
                return k, j, EV_DRAWS, n_due
            if safe_on:
                safety_filter(pc, vc, u, alive, s_geom, s_ms, s_mc, s_prm, s_stats)
            for i in range(n):
                slot_now[i] = slot_of[i] + slot_base if slot_of[i] >= 0 else -1
        else:
            for i in range(n):
                slot_now[i] = slot_of[i] + slot_base if (alive[i] and slot_of[i] >= 0) else -1
            u[:] = 0.0
        recorded = j < n_rec and rec[j] == k
        if recorded:
            p_out[j] = p
            v_out[j] = v
            lp_out[j] = lp_all[k]
            lv_out[j] = lv_all[k]
            slot_out[j] = slot_now
            alive_out[j] = alive
            j += 1
        if k == steps:
            return k, j, EV_DONE, 0
        integrate(p, v, u, prm, p_next, v_next, u_app)
        finite = True
        for i in range(n):
            if alive[i]:
                for c in range(3):
                    p[i, c] = p_next[i, c]
                    v[i, c] = v_next[i, c]
                    if recorded:
                        u_out[j - 1, i, c] = u_app[i, c]
            else:
                for c in range(3):
                    v[i, c] = 0.0
                    if recorded:
                        u_out[j - 1, i, c] = 0.0
            for c in range(3):
                finite = finite and math.isfinite(p[i, c]) and math.isfinite(v[i, c])
        if not finite:
            return k, j, EV_NONFINITE, 0
        k += 1
