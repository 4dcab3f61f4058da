"""Fixed-step closed-loop simulation: controller + double integrator, no I/O."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dpafsa.allocation.pcg64 import export_state, import_state
from dpafsa.control import pipeline, structures
from dpafsa.control.controller import FormationController
from dpafsa.control.structures import Clock, KernelCall, Mission, VehicleState
from dpafsa.formation.leader import leader_states
from dpafsa.sim.problem import Problem
from dpafsa.types import Status, Trajectory


@dataclass(frozen=True)
class SimResult:
    """trajectory; status (OK, or FAILED on a non-finite state); alloc_times_s (K,)
    wall time of each allocation call [s], NaN for a call not timed (a built-in
    allocator run inside the compiled loop: there is no clock there; the metrics'
    ``alloc_ms_*`` are then None); alloc_status: counts of allocator statuses;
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
) -> SimResult:
    """Fly ``problem`` from t = 0 to t_end with step dt.

    Sample k of the trajectory holds the state at t_k = k dt and the input
    applied over [t_k, t_k+1); the final sample's input is zero.  Vehicles
    whose ``fail_time_s`` has passed stop (their state is frozen) and are
    marked dead; the controller reallocates the survivors.

    The closed loop runs in the compiled pipeline (``control/pipeline.advance``),
    many steps per call: with a built-in allocator (static, hungarian, sa,
    consistent) the allocation events run there too, so a trial is one kernel
    call; Python is entered for other allocation events (a plug-in allocator, a
    MILP plan, a formation change), escape proposals (their random numbers come
    from ``rng`` in Python) and, with ``progress``, every 1/``PROGRESS_CHUNKS`` of
    the run (``progress(k, steps)`` is called there, at Python allocation events
    and at the end).  A plug-in field
    (no compiled parameters) or the centralized safety filter (a QP per step)
    flies step by step: ``FormationController.step`` (the compiled law and
    safety stages around the field's Python force stage), ``sensing.Sensor``
    and the vehicles' dynamics.
    """
    t_wall = time.perf_counter()
    n, dt = problem.n_vehicles, problem.dt_s
    tracked = problem.metrics_reference == "tracked"
    out = structures.recording(problem.n_steps, problem.record_every, n, tracked=tracked)
    fail_t = problem.fail_time_s if problem.fail_time_s is not None else np.full(n, np.inf)
    fail_t = np.array(fail_t, dtype=np.float64, order="C")
    ctrl = FormationController(problem, rng=rng)
    p = np.array(problem.p0, dtype=np.float64, order="C")
    v = np.array(problem.v0, dtype=np.float64, order="C")
    allocs = _Allocations()
    centralized = ctrl.safety is not None and not ctrl.filter.on
    if ctrl.field.compiled and not centralized:
        status, message, j = _fly_compiled(problem, ctrl, rng, p, v, fail_t, out, allocs, progress)
    else:
        status, message, j = _fly_stepwise(problem, ctrl, rng, p, v, fail_t, out, allocs, progress)
    traj = Trajectory(
        t=out.steps[:j] * dt,
        p=out.p[:j],
        v=out.v[:j],
        u=out.u[:j],
        leader_p=out.leader_p[:j],
        leader_v=out.leader_v[:j],
        slot_of=out.slot_of[:j],
        slots=problem.all_slots,
        alive=out.alive[:j],
    )
    plans = allocs.plans
    milp = {}
    if plans:
        from dpafsa.allocation.milp.result import plan_statistics

        milp = {**plan_statistics(plans), "track": getattr(problem.allocator, "track", "slot")}
        milp["tracking_error"] = ctrl.plan_summary()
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
        safety=ctrl.safety_summary(),
        milp=milp,
    )


class _Allocations:
    """What a run records of its allocation calls: wall times, status counts, MILP plans."""

    def __init__(self) -> None:
        self.times_s: list[float] = []
        self.status: dict[str, int] = {}
        self.plans: list = []  # assignments carrying a MILP plan (plan_statistics)

    def count_in_kernel(self, n_events: int) -> None:
        """``n_events`` allocations the compiled loop ran (status OK, not timed)."""
        self.times_s.extend([np.nan] * n_events)
        self.status["ok"] = self.status.get("ok", 0) + n_events

    def count(self, assignment, elapsed_s: float) -> None:
        self.times_s.append(elapsed_s)
        key = str(assignment.status)
        self.status[key] = self.status.get(key, 0) + 1
        if assignment.info and "plan" in assignment.info:
            self.plans.append(assignment)


_ADVANCE = KernelCall(pipeline.advance)


PROGRESS_CHUNKS = 100
"""With a ``progress`` callback the compiled loop returns this many times over a run
(our default: a percent per call, ~20 us each) besides its events."""


def _fly_compiled(problem, ctrl, rng, p, v, fail_t, out, allocs, progress):
    steps, dt = problem.n_steps, problem.dt_s
    lp_all, lv_all = leader_states(problem.leader, np.arange(steps + 1) * dt)
    mission = Mission(
        steps, fail_t, np.ascontiguousarray(lp_all), np.ascontiguousarray(lv_all), out
    )
    sense = structures.sensing(problem, rng)
    vehicles = VehicleState(p, v, np.ones(len(p), dtype=np.bool_))
    chunk = max(1, steps // PROGRESS_CHUNKS) if progress is not None else 0
    k, j, skip = 0, 0, False
    while True:
        alloc = ctrl.allocation  # a new one after a formation change
        alloc.next_alloc_s[0] = ctrl._next_alloc_s
        alloc.has_allocated[0] = ctrl._has_allocated
        if alloc.on:  # the kernel draws from the run's stream (SA seeds)
            alloc.rng_state[:] = export_state(rng)
        stop = min(k + chunk, steps) if chunk else -1
        clock = Clock(int(k), int(j), skip, float(ctrl.next_change_s()), int(stop))
        k, j, event, n_due = _ADVANCE(
            clock, vehicles, mission, ctrl.formation, alloc, ctrl.field, ctrl.control,
            ctrl.escape_memory, ctrl.filter, sense, ctrl.plan,
        )  # fmt: skip
        if alloc.on:
            import_state(rng, alloc.rng_state)
        ctrl._next_alloc_s = float(alloc.next_alloc_s[0])
        ctrl._has_allocated = bool(alloc.has_allocated[0])
        if alloc.n_events[0]:
            allocs.count_in_kernel(int(alloc.n_events[0]))
            alloc.n_events[0] = 0
        if event == pipeline.EV_PAUSE:
            progress(k, steps)
            continue
        if event == pipeline.EV_DRAWS:
            skip = True
            ctrl.escape_draws(n_due)
            continue
        if event == pipeline.EV_ALLOC:
            t = k * dt
            ctrl.apply_due_changes(t)
            held = sense.held
            pa, va = (p, v) if not sense.on else (held[:, :3].copy(), held[:, 3:].copy())
            res = ctrl._allocate(t, pa, va, fail_t > t, lp_all[k], lv_all[k])
            allocs.count(*res)
            skip = True
            if progress is not None:
                progress(k, steps)
            continue
        if progress is not None:
            progress(k if event == pipeline.EV_NONFINITE else steps, steps)
        if ctrl.safety is not None:
            ctrl.safety_steps = k if event == pipeline.EV_NONFINITE else steps
        if event == pipeline.EV_NONFINITE:
            return Status.FAILED, f"non-finite state at t = {k * dt:.3f} s", j
        return Status.OK, "", j


def _fly_stepwise(problem, ctrl, rng, p, v, fail_t, out, allocs, progress):
    """The per-step Python loop: a plug-in field's force stage, the centralized filter."""
    n, steps, dt = problem.n_vehicles, problem.n_steps, problem.dt_s
    rec = out.steps
    n_rec = len(rec)
    j = 0
    sensor = None
    if getattr(problem, "sensing", None) is not None:
        from dpafsa.sensing import Sensor

        sensor = Sensor(problem.sensing, rng, n_vehicles=n, dt_s=dt, n_steps=steps)
    seen_p, seen_v = p, v  # what the controller sees (the last measurement at t_end)
    for k in range(steps + 1):
        t = k * dt
        alive = fail_t > t
        if k < steps:
            if sensor is None:
                res = ctrl.step(t, p, v, alive)
            else:
                seen = sensor.step(k, p, v)
                seen_p, seen_v = seen.p, seen.v
                kw = {} if seen.neighbours is None else {"neighbours": seen.neighbours}
                res = ctrl.step(t, seen.p, seen.v, alive, **kw)
            if res.reallocated:
                allocs.count(res.assignment, res.alloc_time_s)
            slot_now, u_now = res.slot_of, res.u
        else:
            slot_now, u_now = ctrl.global_slot_of(alive), np.zeros((n, 3))
        recorded = j < n_rec and rec[j] == k
        if recorded:
            lp, lv = ctrl.recorded_leader(*problem.leader.state(t), seen_p, seen_v, alive)
            out.p[j], out.v[j] = p, v
            out.leader_p[j], out.leader_v[j] = lp, lv
            out.slot_of[j], out.alive[j] = slot_now, alive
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
