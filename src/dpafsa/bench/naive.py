"""The yardstick of ``dpafsa bench``: a naive NumPy loop of the same law on the same scenario.

What a user would write without dpafsa: one Python iteration per control step,
vectorised NumPy inside the step (all-pairs UAV distances, the obstacles' NumPy
signed distances, Eq. 8 through the slot topology with ``np.add.at``, the two
saturations, Eq. 1), ``scipy.optimize.linear_sum_assignment`` on the Eq. 4 cost
at every allocation period, no compilation.  It flies a :class:`Problem` built
by dpafsa (so the scenario is the same to the last digit) with a memoryless
Hungarian or a static allocation and no escape; benchmarks compare dpafsa's
wall time with it on the same machine in the same run, so the ratio is
comparable across machines.  ``tests/test_bench_naive.py`` checks that it flies
the same trajectory as :func:`dpafsa.sim.simulate` (to 1e-6 m over 20 s), so the
yardstick is honest: the same work, not a cheaper approximation.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["naive_run"]


def _sat(x: np.ndarray, limit: float) -> np.ndarray:
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    return x * np.minimum(1.0, limit / np.maximum(n, 1e-300))


def naive_run(problem, *, allocation: str = "hungarian", t_end_s: float | None = None) -> dict:
    """Fly ``problem`` with the naive loop; return ``{"p": (T+1, N, 3), "wall_s", "steps"}``.

    allocation : ``"hungarian"`` (scipy on Eq. 4 every ``alloc_period_s``) or
        ``"static"`` (UAV i -> slot i).  Vehicle failures and the escape are not
        modelled (compare with scenarios and methods that have neither), nor the
        dynamic virtual centre in the law (``control.virtual_centre_weight`` must
        be 0; ``control.k_u0`` is).
    """
    t0 = time.perf_counter()
    prob = problem
    if prob.virtual_centre_weight != 0:
        raise ValueError(
            "control.virtual_centre_weight: the naive loop flies the leader; allowed: 0, got "
            f"{prob.virtual_centre_weight}"
        )
    n, dt = prob.n_vehicles, prob.dt_s
    steps = prob.n_steps if t_end_s is None else int(round(t_end_s / dt))
    field, obs, topo, g = prob.field, prob.obstacles, prob.topology, prob.gains
    a_max, v_max = prob.dynamics.a_max_mps2, prob.dynamics.v_max_mps
    slots = np.asarray(prob.slots, dtype=float)
    has_obs = obs is not None and len(obs) > 0
    cut_uav = field.cutoff("uav")
    iu, ju = np.triu_indices(n, k=1)
    p = np.array(prob.p0, dtype=float)
    v = np.array(prob.v0, dtype=float)
    slot_of = np.arange(n)
    next_alloc = -np.inf
    out = np.empty((steps + 1, n, 3))
    for k in range(steps + 1):
        out[k] = p
        if k == steps:
            break
        t = k * dt
        lp, lv = prob.leader.state(t)
        if allocation == "hungarian" and t + 1e-9 >= next_alloc:
            # the Problem's reference (allocation.centre / the preset's reading)
            c = p.mean(axis=0) if prob.centre == "centroid" else lp
            diff = (p - c)[:, None, :] - slots[None, :, :]
            cost = np.sqrt(np.einsum("isk,isk->is", diff, diff))
            rows, cols = linear_sum_assignment(cost)
            slot_of = np.empty(n, dtype=np.int64)
            slot_of[rows] = cols
            next_alloc = t + prob.alloc_period_s
        # repulsive forces: all UAV pairs within the cutoff, then every obstacle
        force = np.zeros((n, 3))
        d = p[iu] - p[ju]
        dist = np.sqrt(np.einsum("kj,kj->k", d, d))
        close = dist <= cut_uav
        unit = d[close] / np.where(dist[close] > 0, dist[close], 1.0)[:, None]
        f = -field.dpotential(dist[close], pair="uav")[:, None] * unit
        np.add.at(force, iu[close], f)
        np.add.at(force, ju[close], -f)
        if has_obs:
            sd, grad = obs._distance_and_gradient_numpy(p)
            force -= np.einsum("nm,nmk->nk", field.dpotential(sd, pair="obstacle"), grad)
        # Eq. 8 through the slot topology
        offsets = slots[slot_of]
        x = p - offsets - lp
        inv = np.full(topo.n_slots, -1)
        inv[slot_of] = np.arange(n)
        vr, vs = inv[topo.receivers], inv[topo.senders]
        ok = (vr >= 0) & (vs >= 0)
        acc = np.zeros((n, 3))
        np.add.at(acc, vr[ok], x[vr[ok]] - x[vs[ok]])
        has_sender = np.zeros(n, dtype=bool)
        has_sender[vr[ok]] = True
        pinned = topo.pinned[slot_of] | ~has_sender
        pos = -g.k_u1 * acc - g.k_pin * pinned[:, None] * x
        if g.saturate_consensus:
            pos = _sat(pos, a_max)
        u = _sat(pos - g.k_u2 * (v - lv) + g.k_u3 * force, a_max)
        # Eq. 1: exact ZOH, |v| clipped onto v_max with the applied input recomputed
        v_try = v + u * dt
        v_new = _sat(v_try, v_max)
        over = np.any(v_new != v_try, axis=1)
        u[over] = (v_new[over] - v[over]) / dt
        p = p + v * dt + 0.5 * u * dt * dt
        v = v_new
    return {"p": out, "wall_s": time.perf_counter() - t0, "steps": steps}
