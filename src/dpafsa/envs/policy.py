"""A learnt policy as a method: ``--methods dpaf-sa,policy:FILE`` (``dpafsa run``/``compare``).

The file format and the ``policy:FILE`` names are :mod:`dpafsa.policies`.
A trial of ``policy:FILE`` is the scenario's trial with the file's method,
observation sizes and action mode (the ``env`` section of the scenario is
overridden by the file's), flown to t_end whatever happens (a contact does not
end it), and measured by the same metrics as every other method; so a compare
gives the same statistics and paired tests.  The path is read in each worker
(relative paths from the working directory); a changed file is not noticed
when a compare is resumed: write a new file.
"""

from __future__ import annotations

import time

import numpy as np

from dpafsa.policies import LinearPolicy

__all__ = ["fly_policy"]


def fly_policy(cfg, policy: LinearPolicy, *, seed: int, trial: int | None):
    """Fly one trial of ``cfg`` with ``policy``: ``(problem, SimResult)`` as ``simulate``.

    ``trial`` None flies the nominal scenario (``dpafsa run`` without ``--trial``).
    The trajectory is recorded as ``simulate`` records it (every
    ``sim.record_every``-th step and the last), to t_end unless the state stops
    being finite (status FAILED).
    """
    from dpafsa.envs._config import scenario_config
    from dpafsa.envs.batch import WorldBatch
    from dpafsa.sim import SimResult
    from dpafsa.types import Status, Trajectory

    t_wall = time.perf_counter()
    cfg = scenario_config(cfg, policy.overrides())
    batch = WorldBatch(cfg, n_worlds=1, method=policy.method, seed=seed)
    one = np.zeros(1, np.int64)
    res = batch.reset_nominal(0) if trial is None else batch.reset(one, np.array([trial]))
    problem, ctrl = batch.problems[0], batch.controllers[0]
    steps, every = batch.n_steps, max(1, int(problem.record_every))
    rec = [k for k in range(0, steps + 1, every)]
    if rec[-1] != steps:
        rec.append(steps)
    n, n_rec = batch.n_vehicles, len(rec)
    p, v = np.empty((n_rec, n, 3)), np.empty((n_rec, n, 3))
    u = np.zeros((n_rec, n, 3))
    lp, lv = np.empty((n_rec, 3)), np.empty((n_rec, 3))
    slot, alive = np.empty((n_rec, n), np.int64), np.empty((n_rec, n), np.bool_)
    mission = batch.missions[0]
    wo = batch.worlds
    status, message, j = Status.OK, "", 0
    for k in range(steps + 1):
        recorded = j < n_rec and rec[j] == k
        if recorded:
            p[j], v[j] = wo.p[0], wo.v[0]
            lp[j], lv[j] = ctrl.recorded_leader(  # metrics.reference: the leader or tracked
                mission.leader_p[k], mission.leader_v[k], *batch.seen_state(0), wo.alive[0]
            )
            slot[j], alive[j] = batch.slot_numbers(0), wo.alive[0]
            j += 1
        if k == steps:
            break
        res = batch.step(policy.act(res.obs[0])[None] * batch.a_max_mps2)
        if recorded:
            u[j - 1] = batch.u_applied[0]
        if not batch.finite[0]:
            status, message = Status.FAILED, f"non-finite state at t = {k * batch.dt_s:.3f} s"
            break
    ctrl.safety_steps = k
    traj = Trajectory(
        t=np.asarray(rec[:j]) * batch.dt_s, p=p[:j], v=v[:j], u=u[:j], leader_p=lp[:j],
        leader_v=lv[:j], slot_of=slot[:j], slots=problem.all_slots, alive=alive[:j],
    )  # fmt: skip
    times, status_counts = batch.allocation_counts(0)
    esc = {}
    if problem.escape is not None:
        esc = {"accepted": ctrl.escape.n_accepted, "rejected": ctrl.escape.n_rejected}
    result = SimResult(
        trajectory=traj,
        status=status,
        message=message,
        alloc_times_s=times,
        alloc_status=status_counts,
        escape=esc,
        wall_time_s=time.perf_counter() - t_wall,
        safety=ctrl.safety_summary(),
    )
    return problem, result
