"""Compiled stages of W worlds stepped together (private to :mod:`dpafsa.envs`).

Each function loops over the worlds and, inside a world, calls the stages of
the control pipeline the simulator runs (:mod:`dpafsa.control.pipeline`:
``sense``, ``forces``, ``law``, ``safety``, ``integrate``) on that world's
structures (:mod:`dpafsa.control.structures`), in the order of
``pipeline.advance``; there is no second copy of the law here.  What is new is
only what learning needs: the agents' actions enter between the law and the
safety stage, and every agent's observation and reward are computed.

World w's structures are the ones its ``FormationController`` owns (its
formation, field, escape memory, filter, plan) plus its sensing, vehicles and
mission, held in numba typed lists of one :class:`Worlds` structure; Python
replaces a list item at an event (a new slot set, a new plan, a reset) and is
entered between stages only for allocation events and escape draws, and only
for the worlds that have one.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from dpafsa.control import pipeline
from dpafsa.control.structures import Forces, Leader
from dpafsa.numerics.geometry import bound_clears, sdf_lower_bound, sdf_one

ACTION_RESIDUAL, ACTION_FULL = 0, 1


class Worlds(NamedTuple):
    """W worlds of one scenario (typed lists of per-world structures, length W).

    k (W,) int64 control step of each world; p, v (W, N, 3), alive (W, N): the
    vehicles' true state, which ``vehicles[w]`` (``VehicleState``) views;
    missions (``Mission``: steps, failure times, leader at every step),
    formations, allocations (``AllocationState``: a built-in allocator runs in the
    kernel on the world's PCG64 stream), fields, escapes, filters, plans (the
    controllers' structures), sensings (``Sensing``).
    """

    k: np.ndarray
    p: np.ndarray
    v: np.ndarray
    alive: np.ndarray
    vehicles: object
    missions: object
    formations: object
    allocations: object
    fields: object
    escapes: object
    filters: object
    sensings: object
    plans: object


class Reward(NamedTuple):
    """Reward weights and the separations they are judged on (``scenario.env.reward``).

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


class Spec(NamedTuple):
    """What a step does with the agents: ``mode`` (ACTION_RESIDUAL, ACTION_FULL), the
    observation sizes ``n_neighbours`` and ``n_obstacle_points``, the ``reward``, and
    whether a contact ends the episode (``terminate_on_collision``)."""

    mode: int
    n_neighbours: int
    n_obstacle_points: int
    reward: Reward
    terminate_on_collision: bool


class Buffers(NamedTuple):
    """Per-world outputs and flags of a step (W-leading, rewritten by every step).

    u_law, u_cmd, u_applied (W, N, 3): the method's input, the input after the actions
    and the safety filter, the input Eq. 1 applied [m/s^2]; obs (W, N, D) float32;
    reward (W, N); contact (W, N); finite (W,): the state is finite; next_change_s (W,):
    time of the next formation change [s]; due (W,): an allocation event is due now
    that the kernel could not run (Python runs it); n_due (W,): escape proposals that
    need random numbers; terminated (W,): a contact (with ``terminate_on_collision``),
    a non-finite state or no vehicle alive; truncated (W,): t_end reached without that.
    """

    u_law: np.ndarray
    u_cmd: np.ndarray
    u_applied: np.ndarray
    obs: np.ndarray
    reward: np.ndarray
    contact: np.ndarray
    finite: np.ndarray
    next_change_s: np.ndarray
    due: np.ndarray
    n_due: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray


# ---------------------------------------------------------------------------- the drivers
# A world's structures are read from the typed lists once per world and step and passed
# to the stages: each read of a list item copies the structure and takes a reference to
# every array in it (~0.2 us for a structure of eight arrays), which, repeated in every
# stage, was half of a world's step.  The work arrays (``Scratch``) are made once, in
# Python, by ``WorldBatch`` (sized to every world's slots and obstacles), and passed in.


class Scratch(NamedTuple):
    """Work arrays of the drivers, shared by the worlds (made by :func:`scratch`).

    rep : the force stage's output; p_next, v_next (N, 3) Eq. 1's new state; d_pair
    (N, N) the distances between alive vehicles (inf: none); d_ob (G,) and g_ob (G, 3)
    one agent's obstacle distances and gradients, lb_ob (G,) their lower bounds;
    near_d, near_j (K,) the nearest ones of the observation, nearest first (K = max(k,
    m, 1)); work : the stages' work arrays (``structures.StepScratch``).  G and the
    slots of ``work`` are capacities.
    """

    rep: Forces
    p_next: np.ndarray
    v_next: np.ndarray
    d_pair: np.ndarray
    d_ob: np.ndarray
    g_ob: np.ndarray
    lb_ob: np.ndarray
    near_d: np.ndarray
    near_j: np.ndarray
    work: object


@njit(cache=True)
def scratch(n, n_slots, n_geo, n_near):
    """The :class:`Scratch` of N vehicles, up to ``n_slots`` slots and ``n_geo`` obstacles,
    observations of up to ``n_near`` nearest neighbours or obstacles."""
    g, q = max(n_geo, 1), max(n_near, 1)
    return Scratch(
        Forces(np.empty((n, 3)), np.empty(n), np.empty((n, 3))), np.empty((n, 3)),
        np.empty((n, 3)), np.empty((n, n)), np.empty(g), np.empty((g, 3)), np.empty(g),
        np.empty(q), np.empty(q, np.int64), pipeline.step_scratch(n, max(n_slots, 1)),
    )  # fmt: skip


@njit(cache=True)
def prepare_worlds(todo, worlds, control, spec, buf, scratch):
    """The head of each world's step k (:func:`_sense`), then its observation when no
    allocation is due (else ``buf.due[w]``: allocate in Python, then :func:`observe_worlds`)."""
    for w in range(todo.shape[0]):
        if todo[w]:
            veh, mis, form = worlds.vehicles[w], worlds.missions[w], worlds.formations[w]
            sens, alloc = worlds.sensings[w], worlds.allocations[w]
            _sense(w, worlds.k[w], veh, mis, form, sens, alloc, control, buf)
            if not buf.due[w]:
                _observe(w, worlds, mis, form, worlds.fields[w], control, spec, buf, scratch)


@njit(cache=True)
def step_worlds(todo, worlds, control, spec, action, buf, scratch):
    """One control step of every world in ``todo``: law, actions, safety, Eq. 1, then the
    next step's head and observation (:func:`prepare_worlds`).

    A world whose escape needs random numbers stops before its actions
    (``buf.n_due[w] > 0``): draw them into its escape memory
    (``FormationController.escape_draws``) and call again for it.  Returns the
    number of such worlds.
    """
    pending = 0
    for w in range(todo.shape[0]):
        if not todo[w]:
            continue
        veh, mis, form = worlds.vehicles[w], worlds.missions[w], worlds.formations[w]
        sens, fld = worlds.sensings[w], worlds.fields[w]
        buf.n_due[w] = _law(
            worlds.k[w], veh, mis, form, sens, fld, worlds.plans[w], worlds.escapes[w],
            control, scratch, buf.u_law[w],
        )  # fmt: skip
        if buf.n_due[w] > 0:
            pending += 1
            continue
        _act(w, worlds, veh, sens, worlds.filters[w], control, spec.mode, action[w], scratch, buf)
        _sense(w, worlds.k[w], veh, mis, form, sens, worlds.allocations[w], control, buf)
        if not buf.due[w]:
            _observe(w, worlds, mis, form, fld, control, spec, buf, scratch)
    return pending


@njit(cache=True)
def observe_worlds(todo, worlds, control, spec, buf, scratch):
    """:func:`_observe` of every world in ``todo`` (after its allocation)."""
    for w in range(todo.shape[0]):
        if todo[w]:
            _observe(
                w, worlds, worlds.missions[w], worlds.formations[w], worlds.fields[w], control,
                spec, buf, scratch,
            )  # fmt: skip


# ---------------------------------------------------------------------------- stage: sense
@njit(cache=True, inline="always")
def _sense(w, k, veh, mis, form, sens, alloc, control, buf):
    """``pipeline.advance``'s head of world w's step k: failures, sensing, allocation.

    Vehicles whose failure time has passed are dead (their slot freed); the sense
    stage takes the measurement and the neighbour exchange of step k; an
    allocation is due at the allocation time, after a loss or at a formation
    change; the allocate stage runs it when it can (a built-in allocator, no
    formation change), else ``buf.due[w]`` hands it to Python.  At k == n_steps
    (the episode's end) only the failures are marked.  ``veh``, ``mis``, ``form``,
    ``sens``, ``alloc``: world w's structures.
    """
    buf.due[w] = False
    slot_of = form.slot_of
    t = k * control.dt_s
    lost = False
    any_alive = False
    for i in range(veh.alive.shape[0]):
        veh.alive[i] = mis.fail_t_s[i] > t
        any_alive = any_alive or veh.alive[i]
        if not veh.alive[i] and slot_of[i] >= 0:
            lost = True
    if k >= mis.n_steps:
        return
    for i in range(veh.alive.shape[0]):
        if not veh.alive[i]:
            slot_of[i] = -1
    seen = pipeline.sense(k, veh, sens)
    change = t + 1e-9 >= buf.next_change_s[w]
    if any_alive and (t + 1e-9 >= alloc.next_alloc_s[0] or lost or change):
        leader = Leader(mis.leader_p[k], mis.leader_v[k])
        if change or not alloc.on or not pipeline.allocate(t, seen, leader, form, alloc):
            buf.due[w] = True


# ---------------------------------------------------------------------------- stage: law
@njit(cache=True, inline="always")
def _law(k, veh, mis, form, sens, fld, plan, esc, control, scratch, u):
    """The force and law stages of a world at step k: the method's input ``u`` (N, 3);
    returns the number of escape proposals that need random numbers (then ``u`` is not
    written)."""
    seen = pipeline.sense(k, veh, sens)  # idempotent within a step
    leader = Leader(mis.leader_p[k], mis.leader_v[k])
    rep = scratch.rep
    pipeline.forces(seen, fld, control, rep)
    return pipeline.law(
        k * control.dt_s, seen, leader, form, sens.neighbours, plan, rep, control, fld, esc,
        scratch.work, u,
    )  # fmt: skip


# ---------------------------------------------------------------------------- stage: act
@njit(cache=True, inline="always")
def _act(w, worlds, veh, sens, flt, control, mode, action, scratch, buf):
    """The agents' actions ``action`` (N, 3), the safety stage and Eq. 1 for world w.

    ``u_cmd = u_law + action`` (residual) or ``action`` (full), each row longer
    than a_max scaled onto it (rows within a_max untouched, so a zero residual
    gives the law's input bit for bit); then the safety stage on what the
    controllers see (when the world's filter is on), then the integrate stage.
    Dead vehicles keep their position; their velocity and applied input are zero.
    ``k`` advances by one; ``buf.finite[w]`` is False when the new state is not finite.
    """
    n = worlds.p.shape[1]
    a_max = control.a_max_mps2
    alive = veh.alive
    u = buf.u_cmd[w]
    u_law = buf.u_law[w]
    for i in range(n):
        if not alive[i]:
            u[i, 0] = 0.0
            u[i, 1] = 0.0
            u[i, 2] = 0.0
            continue
        for c in range(3):
            if mode == ACTION_RESIDUAL:
                u[i, c] = u_law[i, c] + action[i, c]
            else:
                u[i, c] = action[i, c]
        norm = math.sqrt((u[i, 0] * u[i, 0] + u[i, 1] * u[i, 1]) + u[i, 2] * u[i, 2])
        if norm > a_max:
            s = a_max / norm
            u[i, 0] = u[i, 0] * s
            u[i, 1] = u[i, 1] * s
            u[i, 2] = u[i, 2] * s
    if flt.on:
        seen = pipeline.sense(worlds.k[w], veh, sens)
        pipeline.safety(seen, u, flt, scratch.work)
    ua = buf.u_applied[w]
    p_next = scratch.p_next
    v_next = scratch.v_next
    pipeline.integrate(veh, u, control, p_next, v_next, ua)
    ok = True
    for i in range(n):
        if alive[i]:
            for c in range(3):
                veh.p[i, c] = p_next[i, c]
                veh.v[i, c] = v_next[i, c]
        else:
            for c in range(3):
                veh.v[i, c] = 0.0
                ua[i, c] = 0.0
        for c in range(3):
            ok = ok and math.isfinite(veh.p[i, c]) and math.isfinite(veh.v[i, c])
    buf.finite[w] = ok
    worlds.k[w] += 1


# ---------------------------------------------------------------------------- stage: observe
@njit(cache=True, inline="always")
def _pair_distances(p, alive, d):
    """``d[i, j]`` = |p_j - p_i| for alive i != j, inf otherwise (each pair computed once:
    the squares of p_j - p_i and p_i - p_j are the same numbers)."""
    n = p.shape[0]
    for i in range(n):
        d[i, i] = np.inf
        for j in range(i + 1, n):
            dij = np.inf
            if alive[i] and alive[j]:
                dx = p[j, 0] - p[i, 0]
                dy = p[j, 1] - p[i, 1]
                dz = p[j, 2] - p[i, 2]
                dij = math.sqrt((dx * dx + dy * dy) + dz * dz)
            d[i, j] = dij
            d[j, i] = dij


@njit(cache=True, inline="always")
def _nearest(d, count, q, near_d, near_j):
    """The ``q`` smallest of ``d[:count]`` into ``near_j`` / ``near_d``, nearest first, ties
    by index (as ``argsort(kind="stable")``); inf and NaN are never taken.  Returns how
    many were found (<= q)."""
    found = 0
    if q <= 0:
        return 0
    for j in range(count):
        x = d[j]
        if not x < np.inf:
            continue
        if found < q:
            pos = found
            found += 1
        elif x < near_d[q - 1]:
            pos = q - 1
        else:
            continue
        while pos > 0 and x < near_d[pos - 1]:
            near_d[pos] = near_d[pos - 1]
            near_j[pos] = near_j[pos - 1]
            pos -= 1
        near_d[pos] = x
        near_j[pos] = j
    return found


@njit(cache=True, inline="always")
def _observe(w, worlds, mis, form, fld, control, spec, buf, scratch):
    """Observation ``buf.obs[w]`` (N, D) float32, reward and contact of every agent of world w.

    Layout of one agent's row (``dpafsa.envs.layout``): formation error e_i =
    p_i - (p_leader + c_i) (3) [m]; velocity v_i - v_leader (3) [m/s]; slot c_i (3)
    [m]; the ``n_nb`` nearest alive vehicles, nearest first: p_j - p_i (3), v_j - v_i
    (3), 1 (mask); the ``n_obs_pts`` nearest obstacles, nearest first: the nearest
    surface point minus p_i (3), 1 (mask); absent entries are zeros.  A dead agent's
    row is zeros and its reward 0.  Reward (``EnvRewardConfig``): ``-dt (w_e |e_i|
    + w_s s_i + w_u |u_i|^2) - w_c c_i``; contact: distance < 2 r_o to a vehicle or
    < r_o to an obstacle surface (``metrics.safety``).  True states, not the sensed ones.
    """
    n = worlds.p.shape[1]
    dt = control.dt_s
    rew, n_nb, n_obs_pts = spec.reward, spec.n_neighbours, spec.n_obstacle_points
    obs, reward, contact, u_applied = buf.obs, buf.reward, buf.contact, buf.u_applied
    k = worlds.k[w]
    lp = mis.leader_p[k]
    lv = mis.leader_v[k]
    n_geo = fld.geom.shape[0]
    any_contact, any_alive = False, False
    d_ob, g_ob = scratch.d_ob, scratch.g_ob
    near_d, near_j = scratch.near_d, scratch.near_j
    d_pair = scratch.d_pair
    lim = max(rew.d_min_m, rew.contact_obs_m)
    geom, ms, mc, lb_ob = fld.geom, fld.n_spheres, fld.n_cylinders, scratch.lb_ob
    p, v, alive = worlds.p[w], worlds.v[w], worlds.alive[w]
    _pair_distances(p, alive, d_pair)
    for i in range(n):
        row = obs[w, i]
        row[:] = 0.0
        reward[w, i] = 0.0
        contact[w, i] = False
        if not alive[i]:
            continue
        s = form.slot_of[i]
        e2 = 0.0
        for c in range(3):
            off = form.slots[s, c] if s >= 0 else 0.0
            e = p[i, c] - (lp[c] + off) if s >= 0 else 0.0
            e2 += e * e
            row[c] = e
            row[3 + c] = v[i, c] - lv[c]
            row[6 + c] = off
        shortfall = 0.0
        hit = False
        d_i = d_pair[i]
        for j in range(n):
            if j == i or not alive[j]:
                continue
            d = d_i[j]
            shortfall += max(0.0, rew.d_min_m - d)
            hit = hit or d < rew.contact_uav_m
        base = 9
        for q in range(_nearest(d_i, n, n_nb, near_d, near_j)):
            j = near_j[q]
            for c in range(3):
                row[base + 7 * q + c] = p[j, c] - p[i, c]
                row[base + 7 * q + 3 + c] = v[j, c] - v[i, c]
            row[base + 7 * q + 6] = 1.0
        # Obstacles: the distance (sdf_one) only where it can matter.  One is skipped
        # (d_ob inf) when its lower bound (sdf_lower_bound, the rounding margin in
        # bound_clears) shows it farther than the reward's separations and than the
        # n_obs_pts nearest by bound, evaluated first: it then adds exactly 0 to the
        # shortfall, is no contact and is not among the nearest, which are the same
        # obstacles, ties included, as with every distance evaluated.
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        for m in range(n_geo):
            lb_ob[m] = sdf_lower_bound(px, py, pz, geom, m, ms, mc)
            d_ob[m] = np.inf
        first = _nearest(lb_ob, n_geo, n_obs_pts, near_d, near_j)
        cut = lim if first == n_obs_pts else np.nan  # fewer bounds than points: all
        for a in range(first):
            m = near_j[a]
            d, gx, gy, gz = sdf_one(px, py, pz, geom, m, ms, mc)
            d_ob[m] = d
            g_ob[m, 0], g_ob[m, 1], g_ob[m, 2] = gx, gy, gz
            cut = max(cut, d) if d == d and cut == cut else np.nan
        for m in range(n_geo):
            if d_ob[m] != np.inf or bound_clears(lb_ob[m], cut):
                continue  # evaluated above (an infinite distance is evaluated again), or far
            d, gx, gy, gz = sdf_one(px, py, pz, geom, m, ms, mc)
            d_ob[m] = d
            g_ob[m, 0], g_ob[m, 1], g_ob[m, 2] = gx, gy, gz
        for m in range(n_geo):
            d = d_ob[m]  # inf where skipped: adds exactly nothing (as its distance would)
            shortfall += max(0.0, rew.d_min_m - d)
            hit = hit or d < rew.contact_obs_m
        base = 9 + 7 * n_nb
        for q in range(_nearest(d_ob, n_geo, n_obs_pts, near_d, near_j)):
            m, dm = near_j[q], near_d[q]
            for c in range(3):
                row[base + 4 * q + c] = -dm * g_ob[m, c]
            row[base + 4 * q + 3] = 1.0
        u2 = 0.0
        for c in range(3):
            u2 += u_applied[w, i, c] * u_applied[w, i, c]
        r = -dt * (rew.w_error * math.sqrt(e2) + rew.w_separation * shortfall + rew.w_effort * u2)
        if hit:
            r -= rew.w_collision
        reward[w, i] = r
        contact[w, i] = hit
        any_contact = any_contact or hit
        any_alive = True
    end = (spec.terminate_on_collision and any_contact) or not buf.finite[w] or not any_alive
    buf.terminated[w] = end
    buf.truncated[w] = not end and k >= mis.n_steps
