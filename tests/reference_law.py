"""The NumPy oracle of the compiled pipeline (allocation, field, escape, Eq. 8, safety, sensing).

This is the controller as it was before the compiled step: dozens of small
NumPy calls per step, kept here (not importable from production code) as the
reference of the differential tests (``tests/test_step_kernel.py``).  On top
of the original law it covers what the compiled pipeline does around it, in
NumPy: the neighbour states of the consensus terms (``dpafsa.sensing.Sensor``
gives them), MILP plan tracking (``allocation.milp.plan_reference``, the
tracking error accumulated once per step), the safety filter (the public
``SafetyFilter.filter``, whose own oracles are in ``tests/test_safety.py``) and the
reading options of docs/MODEL.md sec. 18: the reference moved towards the dynamic
virtual centre (:func:`tracked_reference`, ``Problem.virtual_centre_weight``) and the
pinning gain k_u0 (``ConsensusGains.k_pin``).
:func:`fly_reference` flies a problem with it step by step.
"""

from __future__ import annotations

import numpy as np

from dpafsa.allocation.milp.result import plan_reference
from dpafsa.control.allocation_step import AllocationMemory, ControlOutput
from dpafsa.control.consensus import consensus_input, position_terms, vehicle_of_slot
from dpafsa.control.escape import EscapeState
from dpafsa.fields import point_potential, repulsive_force
from dpafsa.types import Status


def tracked_reference(p, v, alive, leader_p, leader_v, w):
    """The reference Eq. 8 tracks (``pipeline.tracked_reference``), in NumPy: (r, v_r).

    r = p_0 + w (mean p - p_0), v_r = v_0 + w (mean v - v_0) in x and y over the
    alive vehicles; z the leader's.  w = 0 or nobody alive: the leader itself.
    """
    leader_p = np.asarray(leader_p, dtype=np.float64)
    leader_v = np.asarray(leader_v, dtype=np.float64)
    alive = np.asarray(alive, dtype=bool)
    if w == 0 or not alive.any():
        return leader_p, leader_v
    cbar = np.mean(p[alive], axis=0)
    vbar = np.mean(v[alive], axis=0)
    r, v_r = leader_p.copy(), leader_v.copy()
    r[:2] = leader_p[:2] + w * (cbar[:2] - leader_p[:2])
    v_r[:2] = leader_v[:2] + w * (vbar[:2] - leader_v[:2])
    return r, v_r


def position_terms_seen(p, offsets, slot_of, leader_p, topology, k_u1, neighbours, k_u0):
    """``consensus.position_terms`` with sender j's position as receiver i last received
    it, ``neighbours[i, j, :3]`` (N, N, >= 3), instead of ``p[j]``; k_u0 the pinning
    term's gain."""
    n = p.shape[0]
    alive = slot_of >= 0
    x = p - offsets - leader_p
    inv = vehicle_of_slot(slot_of, topology.n_slots)
    vr, vs = inv[topology.receivers], inv[topology.senders]
    ok = (vr >= 0) & (vs >= 0)
    vr, vs = vr[ok], vs[ok]
    x_s = neighbours[vr, vs, :3] - offsets[vs] - leader_p
    acc = np.zeros((n, 3))
    np.add.at(acc, vr, x[vr] - x_s)
    has_sender = np.zeros(n, dtype=bool)
    has_sender[vr] = True
    pinned = np.zeros(n, dtype=bool)
    pinned[alive] = topology.pinned[slot_of[alive]]
    pinned |= alive & ~has_sender
    u_pos = -k_u1 * acc - k_u0 * pinned[:, None] * x
    u_pos[~alive] = 0.0
    return u_pos


class ReferenceController(AllocationMemory):
    """NumPy reference controller for one run (allocation memory, escape memory, rng)."""

    def __init__(self, problem, *, rng: np.random.Generator) -> None:
        super().__init__(problem, rng=rng)
        n = problem.n_vehicles
        self.escape = EscapeState(problem.escape, n) if problem.escape is not None else None
        self.plan_now = None  # the MILP plan of the latest allocation (track = "plan")
        self.safety_counts = {"modified": 0, "fallbacks": 0, "inside_margin": 0}
        self.reference_now = None  # (r, v_r) the law tracked at the latest step

    def _allocate(self, t_s, p, v, alive, leader_p, leader_v):
        res, elapsed = super()._allocate(t_s, p, v, alive, leader_p, leader_v)
        if getattr(self.problem.allocator, "track", "slot") == "plan":
            pl = res.info.get("plan") if res.info else None
            self.plan_now = pl if pl is not None and pl.has_trajectory else None
        return res, elapsed

    def _fused_potential(self, i: int, y: np.ndarray, p, alive, goal) -> float:
        """Phi_i(y) of the escape's Metropolis test (control/escape.py, step 3)."""
        prob = self.problem
        k1, k3, a_max = prob.gains.k_u1, prob.gains.k_u3, prob.dynamics.a_max_mps2
        others = p[alive & (np.arange(len(p)) != i)]
        u_rep = point_potential(y[None, :], prob.field, prob.obstacles, others)[0]
        dist = float(np.linalg.norm(y - goal[i]))
        r_sat = a_max / k1  # where the saturated pull stops growing
        if prob.gains.saturate_consensus and dist > r_sat:
            att = a_max * (dist - 0.5 * r_sat)  # potential of the saturated pull
        else:
            att = 0.5 * k1 * dist * dist
        return att + k3 * float(u_rep)

    def _line_clear(self, a: np.ndarray, b: np.ndarray) -> bool:
        """No obstacle within the escape's clearance along the segment a -> b (16 samples)."""
        obstacles = self.problem.obstacles
        if len(obstacles) == 0:
            return True
        seg = a + np.linspace(0.0, 1.0, 16)[:, None] * (b - a)
        return bool(np.min(obstacles.distance(seg)) > self.problem.escape.clearance_m)

    def step(self, t_s, p, v, alive, *, neighbours=None) -> ControlOutput:
        """Compute the input for every vehicle at time ``t_s`` (the safety filter included).

        p, v : (N, 3) ENU [m], [m/s]; alive : (N,) bool; neighbours : (N, N, >= 3) or None.
        """
        prob = self.problem
        alive = np.asarray(alive, dtype=bool)
        leader_p, leader_v = prob.leader.state(t_s)
        reallocated, elapsed, res = False, 0.0, None
        if self.allocation_due(t_s, alive):
            res, elapsed = self._allocate(t_s, p, v, alive, leader_p, leader_v)
            reallocated = True
        rep = repulsive_force(p, prob.field, prob.obstacles, alive=alive)
        # from here on the law reads the tracked reference as p_0, v_0 (the allocation
        # above kept the leader: allocation.centre decides its reference)
        leader_p, leader_v = tracked_reference(
            p, v, alive, leader_p, leader_v, prob.virtual_centre_weight
        )
        self.reference_now = (leader_p, leader_v)
        offsets = np.zeros_like(p)
        offsets[alive] = self._slots[self.slot_of[alive]]
        v_ref = np.broadcast_to(leader_v, p.shape).copy()
        planned = np.zeros(len(p), dtype=bool)
        if self.plan_now is not None:
            p_ref, v_ref = plan_reference(self.plan_now, t_s, self.slot_of, leader_p=leader_p,
                                          leader_v=leader_v, offsets=self._slots)  # fmt: skip
            planned = (self.slot_of >= 0) & alive
            offsets[planned] = p_ref[planned] - leader_p
        k1, k0 = prob.gains.k_u1, prob.gains.k_pin

        def pull_of(off):
            if neighbours is None:
                return position_terms(p, off, self.slot_of, leader_p, self.topology, k1,
                                      k_u0=k0)  # fmt: skip
            return position_terms_seen(p, off, self.slot_of, leader_p, self.topology, k1,
                                       neighbours, k0)  # fmt: skip

        pull = pull_of(offsets)
        escaping = np.zeros(len(p), dtype=bool)
        if self.escape is not None:
            goal = leader_p + offsets
            delta = self.escape.update(
                t_s,
                prob.dt_s,
                p,
                v,
                goal,
                leader_v,
                pull,
                rep.obstacle_force,
                alive,
                lambda i, y: self._fused_potential(i, y, p, alive, goal),
                self.rng,
                line_clear=self._line_clear,
            )
            escaping = self.escape.active.copy()
            if escaping.any():  # the detour changes what the vehicles track
                offsets = offsets + delta
                pull = pull_of(offsets)
        if planned.any():  # the tracking error, once per step
            e2 = np.sum((p[planned] - p_ref[planned]) ** 2, axis=1)
            self.plan_stats[0] += float(np.sum(e2))
            self.plan_stats[1] += len(e2)
            self.plan_stats[2] = max(self.plan_stats[2], float(np.sqrt(e2.max())))
        u = consensus_input(
            p,
            v,
            offsets,
            self.slot_of,
            leader_p,
            v_ref,
            self.topology,
            prob.gains,
            rep.force,
            prob.dynamics.a_max_mps2,
            position=pull,
        )
        if getattr(prob, "safety", None) is not None:
            out = prob.safety.filter(p, v, u, alive)
            u = out.u
            self.safety_counts["modified"] += out.n_modified
            self.safety_counts["fallbacks"] += out.n_fallback
            self.safety_counts["inside_margin"] += out.n_inside
        return ControlOutput(u, self.global_slot_of(), reallocated, elapsed, res, escaping)


def fly_reference(problem, *, rng: np.random.Generator) -> dict:
    """Fly ``problem`` with :class:`ReferenceController` step by step (NumPy throughout).

    Returns a dict: ``p``, ``v``, ``u`` (R, N, 3), ``slot_of``, ``alive`` (R, N),
    ``leader_p``, ``leader_v`` (R, 3) (the leader, or with ``metrics_reference`` tracked
    the reference the law tracked; at the last sample :func:`tracked_reference` of the
    last state seen) at the recorded steps (``problem.record_every``, and the last),
    ``status``, ``escape`` (accepted, rejected), ``alloc_status``, ``safety`` (counts),
    ``plan_stats`` (3,).
    """
    from dpafsa.sensing import Sensor

    n, steps, dt = problem.n_vehicles, problem.n_steps, problem.dt_s
    every = max(1, int(problem.record_every))
    fail_t = problem.fail_time_s if problem.fail_time_s is not None else np.full(n, np.inf)
    ctrl = ReferenceController(problem, rng=rng)
    sensor = None
    if getattr(problem, "sensing", None) is not None:
        sensor = Sensor(problem.sensing, rng, n_vehicles=n, dt_s=dt, n_steps=steps)
    p = np.array(problem.p0, dtype=np.float64)
    v = np.array(problem.v0, dtype=np.float64)
    rec = {k: [] for k in ("p", "v", "u", "slot_of", "alive", "leader_p", "leader_v")}
    tracked = problem.metrics_reference == "tracked"
    seen_p, seen_v = p, v
    alloc_status: dict[str, int] = {}
    status = Status.OK
    for k in range(steps + 1):
        t = k * dt
        alive = fail_t > t
        if k < steps:
            if sensor is None:
                seen_p, seen_v = p, v
                out = ctrl.step(t, p, v, alive)
            else:
                seen = sensor.step(k, p, v)
                seen_p, seen_v = seen.p, seen.v
                out = ctrl.step(t, seen.p, seen.v, alive, neighbours=seen.neighbours)
            if out.reallocated:
                key = str(out.assignment.status)
                alloc_status[key] = alloc_status.get(key, 0) + 1
            slot_now, u_now = out.slot_of, out.u
        else:
            slot_now, u_now = ctrl.global_slot_of(alive), np.zeros((n, 3))
        recorded = k % every == 0 or k == steps
        if recorded:
            lp, lv = problem.leader.state(t)
            if tracked and k < steps:
                lp, lv = ctrl.reference_now
            elif tracked:
                sp = p if sensor is None else seen_p
                sv = v if sensor is None else seen_v
                lp, lv = tracked_reference(sp, sv, alive, lp, lv, problem.virtual_centre_weight)
            rec["leader_p"].append(np.array(lp, dtype=np.float64))
            rec["leader_v"].append(np.array(lv, dtype=np.float64))
            rec["p"].append(p.copy())
            rec["v"].append(v.copy())
            rec["slot_of"].append(np.asarray(slot_now).copy())
            rec["alive"].append(alive.copy())
        if k == steps:
            rec["u"].append(np.zeros((n, 3)))
            break
        p_new, v_new, u_app = problem.dynamics.step(p, v, u_now, dt)
        if recorded:
            rec["u"].append(np.where(alive[:, None], u_app, 0.0))
        p = np.where(alive[:, None], p_new, p)
        v = np.where(alive[:, None], v_new, 0.0)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            status = Status.FAILED
            break
    res = {key: np.array(val) for key, val in rec.items()}
    esc = {}
    if problem.escape is not None:
        esc = {"accepted": ctrl.escape.n_accepted, "rejected": ctrl.escape.n_rejected}
    res.update(status=status, escape=esc, alloc_status=alloc_status,
               safety=dict(ctrl.safety_counts), plan_stats=ctrl.plan_stats.copy())  # fmt: skip
    return res
