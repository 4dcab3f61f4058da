"""The compiled control pipeline: named stages, one compiled function each.

One implementation of the closed loop, in numba, over structure-of-arrays
state; every stage takes a few structures of :mod:`dpafsa.control.structures`
(nothing is passed by position in a tuple or by index in a vector):

- :func:`sense` -- the sensing model and the neighbour exchange (``dpafsa.sensing``);
- :func:`allocate` -- at an allocation event, Eq. 4's cost and a built-in allocator
  (static, hungarian, sa, consistent, sa-penalised: ``allocation.event_kernels``);
- :func:`forces` -- the repulsive field, Eq. 6/7 (a plug-in field's forces come from
  Python instead, ``FormationController``);
- :func:`law` -- Eq. 8 with its saturation, the slot topology (Eq. 3, 9), MILP plan
  tracking and the local-minimum escape, around the reference of
  :func:`tracked_reference` (the virtual leader, or moved towards the dynamic
  virtual centre);
- :func:`safety` -- the decentralized safety filter (``dpafsa.safety``; not in the paper);
- :func:`integrate` -- Eq. 1, the double integrator with |u| <= a_max, |v| <= v_max;
- :func:`record` -- one sample of the trajectory;
- :func:`advance` -- the loop: many steps of sense, allocate, forces, law, safety,
  integrate and record per call, back in Python only when an allocation needs Python
  (a plug-in allocator, a MILP plan, a formation change), escape proposals need the
  run's Generator, progress is due, the run ends or the state became non-finite.

:class:`dpafsa.control.controller.FormationController` calls the same stages
once per control cycle (the HIL companion does that).

Every kernel repeats the floating-point operations of the NumPy code it
replaced (``tests/reference_law.py`` keeps that code as the oracle of the
differential tests) in the same order where NumPy's order is known: row norms
of ``np.linalg.norm(x, axis=-1)`` sum x, y, z in order, ``np.einsum`` norms
associate ``(x^2 + z^2) + y^2`` (``numerics.geometry.sum_sq``), reductions
along a contiguous axis use NumPy's pairwise summation (``numerics.summation.pairwise_sum``).
Known differences, at the level of the last bits: 3-vector dot products (NumPy
calls BLAS ``ddot``, which may fuse multiply-adds), scalar ``exp``/``sin``/
``cos`` (libm here, NumPy's SIMD loops there), and above
``forces.DENSE_FORCE_LIMIT`` vehicles the order in which UAV pairs are summed
(here always i ascending, then j ascending, from a cell list; there the
KD-tree's order).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dpafsa.allocation.event_kernels import EVENT_OK, allocate_event, eq4_cost, previous_of
from dpafsa.allocation.milp.result import plan_state_into
from dpafsa.control._escape import escape_update
from dpafsa.control._kernel_base import _norm3, _saturate_rows
from dpafsa.control._neighbours import cell_pairs, repulsion
from dpafsa.control.structures import Forces, Leader, StepScratch, VehicleState
from dpafsa.safety.barrier import filter_decentralized
from dpafsa.sensing.kernels import exchange_states, measure_state

EV_DONE, EV_ALLOC, EV_NONFINITE, EV_DRAWS, EV_PAUSE = 0, 1, 2, 3, 4
"""Why :func:`advance` returned: run finished, an allocation due that Python runs,
non-finite state, escape proposals need random numbers, ``clock.stop_k`` reached."""


# ---------------------------------------------------------------------------- Eq. 8


@njit(cache=True, inline="always")
def tracked_reference(vehicles, leader, control):
    """The reference Eq. 8 tracks at this step, a :class:`Leader` (MODEL.md sec. 18; not in
    the paper: a reading option, ``control.virtual_centre_weight``).

    With w = ``control.virtual_centre_weight``, cbar and vbar the mean position and
    velocity of the alive ``vehicles`` (the sensing stage's output: what the
    controller sees):

        r   = p_0 + w (cbar - p_0),   v_r = v_0 + w (vbar - v_0)   in x and y,
        r_z = p_0,z,                  v_r,z = v_0,z

    (Eq. 4's centre is (x_c, y_c); the altitude stays the leader's).  w = 0 (the
    default), or no vehicle alive, returns ``leader`` itself: today's arithmetic, bit
    for bit.  :func:`law` tracks it; :func:`advance` records it as the leader when
    ``Recording.tracked`` (``metrics.reference: tracked``).
    """
    w = control.virtual_centre_weight
    if w == 0.0:
        return leader
    p, v, alive = vehicles.p, vehicles.v, vehicles.alive
    m = 0
    sx, sy, svx, svy = 0.0, 0.0, 0.0, 0.0
    for i in range(p.shape[0]):
        if alive[i]:
            sx += p[i, 0]
            sy += p[i, 1]
            svx += v[i, 0]
            svy += v[i, 1]
            m += 1
    if m == 0:
        return leader
    lp, lv = leader.p, leader.v
    r = lp.copy()
    vr = lv.copy()
    r[0] = lp[0] + w * (sx / m - lp[0])
    r[1] = lp[1] + w * (sy / m - lp[1])
    vr[0] = lv[0] + w * (svx / m - lv[0])
    vr[1] = lv[1] + w * (svy / m - lv[1])
    return Leader(r, vr)


@njit(cache=True)
def step_scratch(n, n_slots):
    """The :class:`StepScratch` of n vehicles flying up to ``n_slots`` slots (callable from
    Python too: the controller keeps one)."""
    return StepScratch(
        np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3)),
        np.empty((n, 3)), np.empty((n, 3)), np.empty(n, dtype=np.bool_),
        np.empty(n_slots, dtype=np.int64), np.empty((n, 3)), np.empty((n, 3)), np.empty(n),
        np.empty(n), np.empty(n), np.empty((n, 3)), np.empty(n, dtype=np.bool_),
        np.empty(3), np.empty(3), np.empty(3), np.empty((n, 3)),
        np.empty(n, dtype=np.int64), np.ones(n, dtype=np.bool_),
        np.zeros((0, 2), dtype=np.int64),
    )  # fmt: skip


@njit(cache=True, inline="always")
def position_terms(p, offsets, formation, leader_p, view, k1, k0, dt, work, out):
    """The two position terms of Eq. 8 (``consensus.position_terms``) into ``out`` (N, 3).

    Consensus over the slot topology's edges (Eq. 3, 9), gain k1 = k_u1, plus the
    pinned slots' leader term, gain k0 (``ConsensusGains.k_pin``: k_u0, or k_u1 as in
    Eq. 8).  ``leader_p`` is the reference tracked (:func:`tracked_reference`).
    ``work`` (:class:`StepScratch`): ``inv`` receives the vehicle of each slot
    (-1 empty), ``x``, ``acc``, ``has_sender`` the terms' work.  With ``view.on`` the
    sender's position on edge (receiver i, sender j) is ``view.states[i, j, :3]``, the
    state i last received from j (``dpafsa.sensing``: latency and loss), instead of
    ``p[j]``; with
    ``view.compensate`` too it is predicted at the received velocity over its age,
    ``states[i, j, :3] + states[i, j, 3:] * age`` with ``age = (rx_step[i, i] -
    rx_step[i, j]) * dt`` [s] (``neighbour_compensation = "extrapolate"``).
    """
    slot_of, receivers, senders = formation.slot_of, formation.receivers, formation.senders
    pinned_slot = formation.pinned
    use_view, compensate = view.on, view.on and view.compensate
    states, rx_step = view.states, view.rx_step
    n = p.shape[0]
    inv, x, acc, has_sender = work.inv, work.x, work.acc, work.has_sender
    inv[:] = -1
    for i in range(n):
        if slot_of[i] >= 0:
            inv[slot_of[i]] = i
    for i in range(n):
        has_sender[i] = False
        for c in range(3):
            x[i, c] = (p[i, c] - offsets[i, c]) - leader_p[c]
            acc[i, c] = 0.0
    for e in range(receivers.shape[0]):
        vr = inv[receivers[e]]
        vs = inv[senders[e]]
        if vr >= 0 and vs >= 0:
            if compensate:
                age = (rx_step[vr, vr] - rx_step[vr, vs]) * dt
                for c in range(3):
                    p_s = states[vr, vs, c] + states[vr, vs, 3 + c] * age
                    x_s = (p_s - offsets[vs, c]) - leader_p[c]
                    acc[vr, c] += x[vr, c] - x_s
            elif use_view:
                for c in range(3):
                    x_s = (states[vr, vs, c] - offsets[vs, c]) - leader_p[c]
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
            out[i, c] = (-k1) * acc[i, c] - (k0 * pin) * x[i, c]


@njit(cache=True, inline="always")
def consensus(pull, v, slot_of, v_ref, force, control, u):
    """Eq. 8 and its saturation (``consensus.consensus_input``) into ``u`` (N, 3).

    ``v_ref`` (N, 3): the velocity each vehicle's damping term tracks (the
    leader's, or a MILP plan's).
    """
    a_max = control.a_max_mps2
    k2 = control.k2
    k3 = control.k3
    saturate = control.saturate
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


# ---------------------------------------------------------------------------- the stages


@njit(cache=True, inline="always")
def sense(k, vehicles, sensing):
    """Sensing stage: what the controller sees at control step k (``dpafsa.sensing``; not
    in the paper, whose Eq. 8 reads the exact state).

    Takes the measurement due at k (noise, bias, held samples) and runs the
    neighbour exchange (latency, loss) into ``sensing.neighbours``; returns the measured
    :class:`VehicleState` (copies), or ``vehicles`` itself when sensing is off.
    Idempotent within a step (the loop re-enters a step after an event).
    """
    if not sensing.on:
        return vehicles
    m = measure_state(k, vehicles.p, vehicles.v, sensing.meas_steps, sensing.errors,
                      sensing.cursor, sensing.held)  # fmt: skip
    if sensing.exchange:
        view = sensing.neighbours
        exchange_states(
            k, m, sensing.held, sensing.ring, sensing.ring_m, view.states, view.rx_step,
            sensing.marks, sensing.latency_steps, sensing.loss_p, sensing.loss_seeds,
        )  # fmt: skip
    return held_state(vehicles, sensing)


@njit(cache=True, inline="always")
def held_state(vehicles, sensing):
    """What the controller last saw, without a new measurement: the held measurement
    (copies) with ``vehicles.alive``, or ``vehicles`` itself when sensing is off."""
    if not sensing.on:
        return vehicles
    held = sensing.held
    return VehicleState(held[:, :3].copy(), held[:, 3:].copy(), vehicles.alive)


@njit(cache=True)
def allocate(t, vehicles, leader, formation, alloc):
    """Allocation stage: the Eq. 4 cost of the alive vehicles and a built-in allocator
    (static, Hungarian, the Eq. 5 simulated annealing, consistent, sa-penalised).

    What ``AllocationMemory._allocate`` does for a built-in allocator, compiled: the
    warm start (the alive vehicles' slots, if all have one), the Eq. 4 matrix
    (``event_kernels.eq4_cost``, bit for bit ``swarm_cost``), the allocation event
    (``allocate_event``: the same slots, cost and generator draws as the Python
    allocator, from ``alloc.rng_state``), then ``formation.slot_of`` and the time of
    the next allocation.  Returns False, changing nothing and drawing nothing, where
    the Python path would raise (a non-finite cost, ...): the loop then hands the
    event to Python, which reports it as before.
    """
    alive = vehicles.alive
    idx = np.flatnonzero(alive)
    slot_of = formation.slot_of
    previous = previous_of(slot_of, idx, alloc.has_allocated[0])
    ok, cost, _ = eq4_cost(vehicles.p, idx, alloc.geometry, leader.p)
    if not ok:
        return False
    res = allocate_event(cost, previous, alloc.rng_state, alloc.params)
    if res.status != EVENT_OK:
        return False
    slot_of[:] = -1
    for a in range(idx.shape[0]):
        slot_of[idx[a]] = res.slot_of[a]
    alloc.has_allocated[0] = True
    alloc.next_alloc_s[0] = t + alloc.period_s
    alloc.n_events[0] += 1
    return True


@njit(cache=True, inline="always")
def forces(vehicles, field, control, out):
    """Force stage: Eq. 6/7 forces of UAV pairs and obstacles (``fields.repulsive_force``)
    into ``out`` (:class:`Forces`); returns ``(n_pairs, n_obstacle_pairs)``."""
    return repulsion(
        vehicles.p, vehicles.alive, field.par, field.geom, field.n_spheres, field.n_cylinders,
        control.dense_limit, out.force, out.potential, out.obstacle_force,
    )  # fmt: skip


@njit(cache=True, inline="always")
def law(t, vehicles, leader, formation, view, plan, rep, control, field, escape, work, u):
    """Law stage: the Eq. 8 input of every vehicle at time t into ``u`` (N, 3) [m/s^2].

    Everything below reads the reference of :func:`tracked_reference` (the leader
    ``leader`` unless ``control.virtual_centre_weight`` > 0) as p_0, v_0.
    Consensus terms through the slot topology (:func:`position_terms`), damping
    towards the reference's velocity, k_u3 times the force stage's output ``rep``,
    saturation at a_max (:func:`consensus`); with ``plan.on`` the planned vehicles
    track a MILP plan (offset ``p_ref - p_0`` and damping towards ``v_ref``,
    ``plan_state_into``; ``plan.stats`` accumulates the tracking error, once per
    step); with ``control.escape_on`` the local-minimum escape's stall test,
    proposal and detour (:func:`~dpafsa.control._escape.escape_update`).  ``work``
    (:class:`StepScratch`) holds the work arrays.

    Returns 0 when ``u`` is written; ``n > 0`` when n escape proposals need random
    numbers (``u`` not written: write ``escape.draws``, set ``escape.n_ready[0]``
    and call again); ``-n`` when a plug-in field must give the repulsive potential
    of n proposals (``escape.query`` -> ``escape.rep_u``, ``escape.n_ready[2]``).
    """
    p, v, alive, slot_of = vehicles.p, vehicles.v, vehicles.alive, formation.slot_of
    if control.virtual_centre_weight != 0.0:
        leader = tracked_reference(vehicles, leader, control)
    slots, leader_p, leader_v = formation.slots, leader.p, leader.v
    n = p.shape[0]
    offsets, v_ref, p_ref, pull = work.offsets, work.v_ref, work.p_ref, work.pull
    for i in range(n):
        if alive[i]:
            for c in range(3):
                offsets[i, c] = slots[slot_of[i], c]
                v_ref[i, c] = leader_v[c]
        else:
            for c in range(3):
                offsets[i, c] = 0.0
                v_ref[i, c] = leader_v[c]
    if plan.on:
        plan_state_into(t, plan.t0_s, plan.dt_s, plan.p, plan.v, plan.u, plan.leader_v,
                        plan.planned, p_ref, v_ref)  # fmt: skip
        for i in range(n):
            if plan.planned[i] and alive[i]:
                for c in range(3):
                    offsets[i, c] = p_ref[i, c] - leader_p[c]
    k1, k0, dt = control.k1, control.k0, control.dt_s
    position_terms(p, offsets, formation, leader_p, view, k1, k0, dt, work, pull)
    if control.escape_on:
        goal, delta = work.goal, work.delta
        for i in range(n):
            for c in range(3):
                goal[i, c] = leader_p[c] + offsets[i, c]
        n_due, detour = escape_update(t, vehicles, rep, field, control, escape, work)
        if n_due:
            return n_due
        if detour:
            for i in range(n):
                for c in range(3):
                    offsets[i, c] = offsets[i, c] + delta[i, c]
            position_terms(p, offsets, formation, leader_p, view, k1, k0, dt, work, pull)
    if plan.on:  # after the escape's re-entry: once per step
        st = plan.stats
        for i in range(n):
            if plan.planned[i] and alive[i]:
                e2 = 0.0
                for c in range(3):
                    e2 += (p[i, c] - p_ref[i, c]) ** 2
                st[0] += e2
                st[1] += 1.0
                st[2] = max(st[2], math.sqrt(e2))
    consensus(pull, v, slot_of, v_ref, rep.force, control, u)
    return 0


@njit(cache=True, inline="always")
def safety(vehicles, u, flt, work):
    """Safety stage: the decentralized braking-distance barrier filter (``dpafsa.safety``;
    not in the paper) applied to ``u`` in place; statistics into ``flt.stats``; ``work``
    (:class:`StepScratch`) holds its output and masks."""
    p = vehicles.p
    if flt.barrier.all_pairs:
        pairs = work.no_pairs
    else:
        pairs = cell_pairs(p, work.everyone, flt.barrier.range_uav_m)
    u_out = work.u_out
    filter_decentralized(
        p, vehicles.v, u, vehicles.alive, flt.geom, flt.n_spheres, flt.n_cylinders, flt.barrier,
        pairs, u_out, work.flags, flt.stats,
    )  # fmt: skip
    u[:] = u_out


@njit(cache=True)
def law_once(t, vehicles, leader, formation, view, plan, rep, control, field, escape, u):
    """:func:`law` with work arrays of its own: one control cycle called from Python
    (``FormationController``; unboxing a scratch there costs more than allocating it)."""
    work = step_scratch(vehicles.p.shape[0], formation.slots.shape[0])
    return law(t, vehicles, leader, formation, view, plan, rep, control, field, escape, work, u)


@njit(cache=True)
def safety_once(vehicles, u, flt):
    """:func:`safety` with work arrays of its own (``FormationController``)."""
    safety(vehicles, u, flt, step_scratch(vehicles.p.shape[0], 0))


@njit(cache=True, inline="always")
def integrate(vehicles, u, control, p_next, v_next, u_applied):
    """Dynamics stage, Eq. 1 (``DoubleIntegrator.step``): exact zero-order hold of the
    input saturated at a_max, |v| clipped to v_max (the applied input recomputed)."""
    p, v = vehicles.p, vehicles.v
    dt, a_max, v_max = control.dt_s, control.a_max_mps2, control.v_max_mps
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


@njit(cache=True, inline="always")
def record(j, vehicles, leader, slot_of, recording):
    """Record stage: sample j of the trajectory (state, leader, global slots, alive mask);
    the input of the sample is written by the loop after :func:`integrate`."""
    p, v, alive = vehicles.p, vehicles.v, vehicles.alive
    rp, rv, rs, ra = recording.p, recording.v, recording.slot_of, recording.alive
    for i in range(p.shape[0]):
        for c in range(3):
            rp[j, i, c] = p[i, c]
            rv[j, i, c] = v[i, c]
        rs[j, i] = slot_of[i]
        ra[j, i] = alive[i]
    for c in range(3):
        recording.leader_p[j, c] = leader.p[c]
        recording.leader_v[j, c] = leader.v[c]


# ---------------------------------------------------------------------------- the loop


@njit(cache=True)
def advance(clock, vehicles, mission, formation, alloc, field, control, escape, flt, sensing,
            plan):  # fmt: skip
    """Fly steps k, k+1, ... of the closed loop until an event; return ``(k, j, event, n_due)``.

    Step k (``clock.k``): vehicles whose failure time has passed are marked dead
    (their slot freed, state frozen, velocity zeroed); the sensing stage runs; if
    an allocation is due (``t + 1e-9 >= alloc.next_alloc_s[0]``, a vehicle was lost
    since the last step, or a formation change is due, ``t + 1e-9 >=
    clock.next_change_s``) and ``clock.skip_alloc`` is False, the allocation stage
    runs it (``alloc.on``, no formation change) or the loop returns ``EV_ALLOC`` at k
    before touching the state; then the force, law and safety stages give the
    input, sample ``j`` is recorded when ``recording.steps[j] == k`` (its leader
    state: the virtual leader's, or with ``recording.tracked`` the
    :func:`tracked_reference` of what the controller saw at k, at the last sample of
    what it last saw, :func:`held_state`), and Eq. 1 integrates.  ``EV_DONE`` after
    the last sample (k == n_steps), ``EV_NONFINITE`` when the new state is not finite
    (k is that step), ``EV_DRAWS`` when escape proposals are due at step k: fill
    ``escape.draws`` and call again at k with ``skip_alloc`` True; ``EV_PAUSE`` at
    k == ``clock.stop_k`` (nothing done at k yet).  ``vehicles`` is updated in place
    (``alive`` from the failure times).
    """
    k, j, skip_alloc, next_change_s = clock.k, clock.j, clock.skip_alloc, clock.next_change_s
    p, v = vehicles.p, vehicles.v
    slot_of, slot_base = formation.slot_of, formation.slot_base
    fail_t, steps = mission.fail_t_s, mission.n_steps
    n = p.shape[0]
    dt = control.dt_s
    alive = vehicles.alive  # written from mission.fail_t_s at every step
    state = vehicles
    u = np.zeros((n, 3))
    p_next = np.empty((n, 3))
    v_next = np.empty((n, 3))
    u_app = np.empty((n, 3))
    rep = Forces(np.empty((n, 3)), np.empty(n), np.empty((n, 3)))
    work = step_scratch(n, formation.slots.shape[0])
    slot_now = np.empty(n, dtype=np.int64)
    recording = mission.recording
    rec_steps, rec_u = recording.steps, recording.u
    n_rec = rec_steps.shape[0]
    view = sensing.neighbours
    leader_p, leader_v = mission.leader_p, mission.leader_v
    leader = Leader(np.empty(3), np.empty(3))  # the leader at step k, rewritten every step
    while True:
        if k == clock.stop_k and k != clock.k:
            return k, j, EV_PAUSE, 0
        t = k * dt
        for c in range(3):
            leader.p[c] = leader_p[k, c]
            leader.v[c] = leader_v[k, c]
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
            seen = sense(k, state, sensing) if sensing.on else state
            change = t + 1e-9 >= next_change_s
            if (
                not skip_alloc
                and any_alive
                and (t + 1e-9 >= alloc.next_alloc_s[0] or lost or change)
            ):
                if change or not alloc.on or not allocate(t, seen, leader, formation, alloc):
                    return k, j, EV_ALLOC, 0
            skip_alloc = False
            forces(seen, field, control, rep)
            n_due = law(t, seen, leader, formation, view, plan, rep, control, field, escape, work,
                        u)  # fmt: skip
            if n_due:
                return k, j, EV_DRAWS, n_due
            if flt.on:
                safety(seen, u, flt, work)
            for i in range(n):
                slot_now[i] = slot_of[i] + slot_base if slot_of[i] >= 0 else -1
        else:
            seen = held_state(state, sensing)
            for i in range(n):
                slot_now[i] = slot_of[i] + slot_base if (alive[i] and slot_of[i] >= 0) else -1
            u[:] = 0.0
        recorded = j < n_rec and rec_steps[j] == k
        if recorded:
            if recording.tracked:
                record(j, state, tracked_reference(seen, leader, control), slot_now, recording)
            else:
                record(j, state, leader, slot_now, recording)
            j += 1
        if k == steps:
            return k, j, EV_DONE, 0
        integrate(state, u, control, p_next, v_next, u_app)
        finite = True
        for i in range(n):
            if alive[i]:
                for c in range(3):
                    p[i, c] = p_next[i, c]
                    v[i, c] = v_next[i, c]
                    if recorded:
                        rec_u[j - 1, i, c] = u_app[i, c]
            else:
                for c in range(3):
                    v[i, c] = 0.0
                    if recorded:
                        rec_u[j - 1, i, c] = 0.0
            for c in range(3):
                finite = finite and math.isfinite(p[i, c]) and math.isfinite(v[i, c])
        if not finite:
            return k, j, EV_NONFINITE, 0
        k += 1
