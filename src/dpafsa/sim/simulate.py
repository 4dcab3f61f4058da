"""Fixed-step closed-loop simulation: controller + double integrator, no I/O."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dpafsa.control import _escape, _step
from dpafsa.control.controller import FormationController
from dpafsa.control.reference import ReferenceController
from dpafsa.formation.leader import leader_states
from dpafsa.sim.problem import Problem
from dpafsa.types import Status, Trajectory


@dataclass(frozen=True)
class SimResult:
    """trajectory; status (OK, or FAILED on a non-finite state); alloc_times_s (K,)
    wall time of each allocation call; alloc_status: counts of allocator statuses;
    escape: counts of escape proposals accepted/rejected; wall_time_s; safety: the
    safety filter's statistics (``FormationController.safety_summary``, {} when off);
    milp: the MILP plans' statistics (``allocation.milp.plan_statistics``, the track
    mode and the tracking error to the plan; {} for other allocators)."""

    trajectory: Trajectory
    status: Status
    message: str
    alloc_times_s: np.ndarray
    alloc_status: dict = field(default_factory=dict)
    escape: dict = field(default_factory=dict)
    wall_time_s: float = 0.0
    safety: dict = field(default_factory=dict)
    milp: dict = field(default_factory=dict)


def simulate(
    problem: Problem,
    *,
    rng: np.random.Generator,
    progress: Callable[[int, int], None] | None = None,
    reference: bool = False,
) -> SimResult:
    """Fly ``problem`` from t = 0 to t_end with step dt.

    Sample k of the trajectory holds the state at t_k = k dt and the input
    applied over [t_k, t_k+1); the final sample's input is zero.  Vehicles
    whose ``fail_time_s`` has passed stop (their state is frozen) and are
    marked dead; the controller reallocates the survivors.

    The closed loop runs in the compiled step (``control/_step.advance``), many
    steps per call; Python is entered at allocation events only (and
    ``progress(k, steps)`` is called there and at the end).  A field without
    compiled parameters runs the NumPy reference controller step by step.

    ``reference=True`` flies the NumPy reference controller
    (``control/reference.py``, the code before the compiled step) step by step
    instead: slow, for differential tests and debugging; the same trajectory
    (see ``tests/test_step_kernel.py`` for the tolerance).
    """
    t_wall = time.perf_counter()
    n, steps, dt = problem.n_vehicles, problem.n_steps, problem.dt_s
    every = max(1, int(problem.record_every))
    rec = np.arange(0, steps + 1, every)
    if rec[-1] != steps:
        rec = np.append(rec, steps)
    n_rec = len(rec)
    out = _Recording(n_rec, n)
    fail_t = problem.fail_time_s if problem.fail_time_s is not None else np.full(n, np.inf)
    fail_t = np.array(fail_t, dtype=np.float64, order="C")
    ctrl = (ReferenceController if reference else FormationController)(problem, rng=rng)
    if getattr(ctrl, "_reference", None) is not None:  # no compiled field: the NumPy path
        ctrl = ctrl._reference
    p = np.array(problem.p0, dtype=np.float64, order="C")
    v = np.array(problem.v0, dtype=np.float64, order="C")
    allocs = _Allocations()
    centralized = getattr(problem, "safety", None) is not None and problem.safety.mode != (
        "decentralized"
    )
    if getattr(ctrl, "compiled", False) and not centralized:
        status, message, j = _fly_compiled(
            problem, ctrl, rng, p, v, fail_t, rec, out, allocs, progress
        )
    else:
        status, message, j = _fly_stepwise(
            problem, ctrl, rng, p, v, fail_t, rec, out, allocs, progress
        )
    traj = Trajectory(
        t=rec[:j] * dt,
        p=out.p[:j],
        v=out.v[:j],
        u=out.u[:j],
        leader_p=out.lp[:j],
        leader_v=out.lv[:j],
        slot_of=out.slot[:j],
        slots=problem.all_slots,
        alive=out.alive[:j],
    )
    plans = allocs.plans
    milp = {}
    if plans:
        from dpafsa.allocation.milp.result import plan_statistics

        milp = {**plan_statistics(plans), "track": getattr(problem.allocator, "track", "slot")}
        milp["tracking_error"] = ctrl.plan_summary() if hasattr(ctrl, "plan_summary") else {}
    esc = {}
    if problem.escape is not None:
        esc = {"accepted": ctrl.escape.n_accepted, "rejected": ctrl.escape.n_rejected}
    return SimResult(
        trajectory=traj,
        status=status,
        message=message,
        alloc_times_s=np.asarray(allocs.times_s),
        alloc_status=allocs.status,
        escape=esc,
        wall_time_s=time.perf_counter() - t_wall,
        safety=ctrl.safety_summary() if hasattr(ctrl, "safety_summary") else {},
        milp=milp,
    )


class _Recording:
    """Preallocated trajectory arrays (n_rec samples of n vehicles)."""

    def __init__(self, n_rec: int, n: int) -> None:
        self.p = np.empty((n_rec, n, 3))
        self.v = np.empty((n_rec, n, 3))
        self.u = np.zeros((n_rec, n, 3))
        self.lp = np.empty((n_rec, 3))
        self.lv = np.empty((n_rec, 3))
        self.slot = np.empty((n_rec, n), dtype=np.int64)
        self.alive = np.empty((n_rec, n), dtype=bool)


class _Allocations:
    """What a run records of its allocation calls: wall times, status counts, MILP plans."""

    def __init__(self) -> None:
        self.times_s: list[float] = []
        self.status: dict[str, int] = {}
        self.plans: list = []  # assignments carrying a MILP plan (plan_statistics)

    def count(self, assignment, elapsed_s: float) -> None:
        self.times_s.append(elapsed_s)
        key = str(assignment.status)
        self.status[key] = self.status.get(key, 0) + 1
        if assignment.info and "plan" in assignment.info:
            self.plans.append(assignment)


def _sensing_args(problem, rng):
    """The sensing arguments of ``_step.advance`` and the held measurement (None: exact)."""
    n = problem.n_vehicles
    sens = getattr(problem, "sensing", None)
    if sens is None:
        return (
            False, np.zeros(0, np.int64), np.zeros((0, n, 6)), np.zeros(1, np.int64),
            np.zeros((n, 6)), False, np.zeros((1, 0, 6)), np.full(1, -1, np.int64),
            np.zeros((0, 0, 6)), np.zeros((0, 0), np.int64), np.array([0, -1], np.int64), 0,
            0.0, np.zeros(n, np.uint64), False,
        ), None  # fmt: skip
    from dpafsa.sensing import draw_sensing, new_state

    d = draw_sensing(sens, rng, n_vehicles=n, dt_s=problem.dt_s, n_steps=problem.n_steps)
    st = new_state(d)
    return (
        True, d.meas_steps, d.errors, st.cursor, st.held, bool(d.exchange), st.ring, st.ring_m,
        st.last_rx, st.rx_step, st.marks, int(d.latency_steps), float(d.loss_p),
        np.ascontiguousarray(d.loss_seeds, dtype=np.uint64), bool(d.compensate),
    ), st.held  # fmt: skip


def _fly_compiled(problem, ctrl, rng, p, v, fail_t, rec, out, allocs, progress):
    steps, dt = problem.n_steps, problem.dt_s
    lp_all, lv_all = leader_states(problem.leader, np.arange(steps + 1) * dt)
    sense, held = _sensing_args(problem, rng)
    k, j, skip, draws = 0, 0, False, _escape.NO_DRAWS
    while True:
        next_event = min(ctrl._next_alloc_s, ctrl.next_change_s())
        k, j, event, n_due = _step.advance(
            k, steps, skip, next_event, p, v, ctrl.slot_of, ctrl.slot_base, fail_t, lp_all,
            lv_all, rec, j, out.p, out.v, out.u, out.lp, out.lv, out.slot, out.alive,
            *ctrl.kernel_args, *ctrl.escape_memory, draws, *ctrl.safety_args, *sense,
            *ctrl.plan_args,
        )  # fmt: skip
        draws = _escape.NO_DRAWS
        if event == _step.EV_DRAWS:
            skip, draws = True, ctrl.escape_draws(n_due)
            continue
        if event == _step.EV_ALLOC:
            t = k * dt
            ctrl.apply_due_changes(t)
            pa, va = (p, v) if held is None else (held[:, :3].copy(), held[:, 3:].copy())
            res = ctrl._allocate(t, pa, va, fail_t > t, lp_all[k], lv_all[k])
            allocs.count(*res)
            skip = True
            if progress is not None:
                progress(k, steps)
            continue
        if progress is not None:
            progress(k if event == _step.EV_NONFINITE else steps, steps)
        if ctrl.safety is not None:
            ctrl.safety_steps = k if event == _step.EV_NONFINITE else steps
        if event == _step.EV_NONFINITE:
            return Status.FAILED, f"non-finite state at t = {k * dt:.3f} s", j
        return Status.OK, "", j


def _fly_stepwise(problem, ctrl, rng, p, v, fail_t, rec, out, allocs, progress):
    """The per-step Python loop, for controllers without the compiled step."""
    n, steps, dt = problem.n_vehicles, problem.n_steps, problem.dt_s
    n_rec = len(rec)
    j = 0
    sensor = None
    if getattr(problem, "sensing", None) is not None:
        from dpafsa.sensing import Sensor

        sensor = Sensor(problem.sensing, rng, n_vehicles=n, dt_s=dt, n_steps=steps)
    for k in range(steps + 1):
        t = k * dt
        alive = fail_t > t
        if k < steps:
            if sensor is None:
                res = ctrl.step(t, p, v, alive)
            else:
                seen = sensor.step(k, p, v)
                kw = {} if seen.neighbours is None else {"neighbours": seen.neighbours}
                res = ctrl.step(t, seen.p, seen.v, alive, **kw)
            if res.reallocated:
                allocs.count(res.assignment, res.alloc_time_s)
            slot_now, u_now = res.slot_of, res.u
        else:
            slot_now, u_now = ctrl.global_slot_of(alive), np.zeros((n, 3))
        recorded = j < n_rec and rec[j] == k
        if recorded:
            lp, lv = problem.leader.state(t)
            out.p[j], out.v[j] = p, v
            out.lp[j], out.lv[j] = lp, lv
            out.slot[j], out.alive[j] = slot_now, alive
            j += 1
        if k == steps:
            break
        p_new, v_new, u_app = problem.dynamics.step(p, v, u_now, dt)
        if recorded:
            out.u[j - 1] = np.where(alive[:, None], u_app, 0.0)
        p[:] = np.where(alive[:, None], p_new, p)
        v[:] = np.where(alive[:, None], v_new, 0.0)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            return Status.FAILED, f"non-finite state at t = {t:.3f} s", j
        if progress is not None:
            progress(k + 1, steps)
    return Status.OK, "", j
