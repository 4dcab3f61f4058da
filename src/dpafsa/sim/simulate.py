"""Fixed-step closed-loop simulation: controller + double integrator, no I/O."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dpafsa.control.controller import FormationController
from dpafsa.sim.problem import Problem
from dpafsa.types import Status, Trajectory


@dataclass(frozen=True)
class SimResult:
    """trajectory; status (OK, or FAILED on a non-finite state); alloc_times_s (K,)
    wall time of each allocation call; alloc_status: counts of allocator statuses;
    escape: counts of escape proposals accepted/rejected; wall_time_s."""

    trajectory: Trajectory
    status: Status
    message: str
    alloc_times_s: np.ndarray
    alloc_status: dict = field(default_factory=dict)
    escape: dict = field(default_factory=dict)
    wall_time_s: float = 0.0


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
    """
    t_wall = time.perf_counter()
    n, steps, dt = problem.n_vehicles, problem.n_steps, problem.dt_s
    every = max(1, int(problem.record_every))
    rec = np.arange(0, steps + 1, every)
    if rec[-1] != steps:
        rec = np.append(rec, steps)
    n_rec = len(rec)
    t_out = rec * dt
    p_out = np.empty((n_rec, n, 3))
    v_out = np.empty((n_rec, n, 3))
    u_out = np.zeros((n_rec, n, 3))
    lp_out = np.empty((n_rec, 3))
    lv_out = np.empty((n_rec, 3))
    slot_out = np.empty((n_rec, n), dtype=np.int64)
    alive_out = np.empty((n_rec, n), dtype=bool)
    fail_t = problem.fail_time_s if problem.fail_time_s is not None else np.full(n, np.inf)

    ctrl = FormationController(problem, rng=rng)
    p = np.array(problem.p0, dtype=np.float64)
    v = np.array(problem.v0, dtype=np.float64)
    alloc_times: list[float] = []
    alloc_status: dict[str, int] = {}
    status, message = Status.OK, ""
    j = 0
    for k in range(steps + 1):
        t = k * dt
        alive = fail_t > t
        if k < steps:
            out = ctrl.step(t, p, v, alive)
            if out.reallocated:
                alloc_times.append(out.alloc_time_s)
                key = str(out.assignment.status)
                alloc_status[key] = alloc_status.get(key, 0) + 1
            slot_now, u_now = out.slot_of, out.u
        else:
            slot_now, u_now = ctrl.slot_of.copy(), np.zeros((n, 3))
            slot_now[~alive] = -1
        if j < n_rec and rec[j] == k:
            lp, lv = problem.leader.state(t)
            p_out[j], v_out[j] = p, v
            lp_out[j], lv_out[j] = lp, lv
            slot_out[j], alive_out[j] = slot_now, alive
            j += 1
            recorded = True
        else:
            recorded = False
        if k == steps:
            break
        p_new, v_new, u_app = problem.dynamics.step(p, v, u_now, dt)
        if recorded:
            u_out[j - 1] = np.where(alive[:, None], u_app, 0.0)
        p = np.where(alive[:, None], p_new, p)
        v = np.where(alive[:, None], v_new, 0.0)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            status, message = Status.FAILED, f"non-finite state at t = {t:.3f} s"
            break
        if progress is not None:
            progress(k + 1, steps)
    traj = Trajectory(
        t=t_out[:j],
        p=p_out[:j],
        v=v_out[:j],
        u=u_out[:j],
        leader_p=lp_out[:j],
        leader_v=lv_out[:j],
        slot_of=slot_out[:j],
        slots=np.array(problem.slots),
        alive=alive_out[:j],
    )
    esc = {}
    if ctrl.escape is not None:
        esc = {"accepted": ctrl.escape.n_accepted, "rejected": ctrl.escape.n_rejected}
    return SimResult(
        trajectory=traj,
        status=status,
        message=message,
        alloc_times_s=np.asarray(alloc_times),
        alloc_status=alloc_status,
        escape=esc,
        wall_time_s=time.perf_counter() - t_wall,
    )
