"""One control step of DPAF-SA and its baselines: allocation, field, escape, Eq. 8.

``FormationController`` is what both ``sim.simulate`` and the HIL companion
run; it sees only positions, velocities and an alive mask, never the simulator.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from dpafsa.allocation.cost import cost_matrix
from dpafsa.control.consensus import consensus_input, position_terms
from dpafsa.control.escape import EscapeState
from dpafsa.fields import point_potential, repulsive_force
from dpafsa.types import AllocationContext, Assignment, Status

if TYPE_CHECKING:
    from dpafsa.sim.problem import Problem


@dataclass(frozen=True)
class ControlOutput:
    """u : (N, 3) saturated input [m/s^2]; slot_of : (N,) (-1 lost);
    reallocated : an allocation ran this step; alloc_time_s : its wall time;
    assignment : its result (None if none ran); escaping : (N,) detour active."""

    u: np.ndarray
    slot_of: np.ndarray
    reallocated: bool
    alloc_time_s: float
    assignment: Assignment | None
    escaping: np.ndarray


class FormationController:
    """Stateful controller for one run (allocation memory, escape memory, rng)."""

    def __init__(self, problem: Problem, *, rng: np.random.Generator) -> None:
        self.problem = problem
        self.rng = rng
        n = problem.n_vehicles
        self.slot_of = np.full(n, -1, dtype=np.int64)
        self._has_allocated = False
        self._next_alloc_s = -np.inf
        self.escape = EscapeState(problem.escape, n) if problem.escape is not None else None
        self.n_fallbacks = 0
        self.last_status = Status.OK

    def _allocate(self, t_s, p, v, alive, leader_p, leader_v) -> tuple[Assignment, float]:
        prob = self.problem
        idx = np.flatnonzero(alive)
        cost, desired = cost_matrix(
            p[idx], prob.slots, centre=prob.centre, leader_p=leader_p, planar=prob.planar_centre
        )
        previous = None
        if self._has_allocated:
            prev = self.slot_of[idx]
            if np.all(prev >= 0):
                previous = prev
        context = AllocationContext(
            t_s=t_s,
            p=p[idx],
            v=v[idx],
            desired=desired,
            offsets=prob.slots,
            leader_p=leader_p,
            leader_v=leader_v,
            obstacles=prob.obstacles,
            v_max_mps=prob.dynamics.v_max_mps,
            a_max_mps2=prob.dynamics.a_max_mps2,
            dt_s=prob.dt_s,
            d_min_m=prob.d_min_m,
            r_o_m=prob.r_o_m,
        )
        t0 = time.perf_counter()
        res = prob.allocator.allocate(cost, previous, rng=self.rng, context=context)
        elapsed = time.perf_counter() - t0
        self.slot_of[:] = -1
        self.slot_of[idx] = res.slot_of
        self._has_allocated = True
        if res.status not in (Status.OK,):
            self.n_fallbacks += res.status == Status.FALLBACK
        self.last_status = res.status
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

    def step(self, t_s: float, p: np.ndarray, v: np.ndarray, alive: np.ndarray) -> ControlOutput:
        """Compute the input for every vehicle at time ``t_s``.

        p, v : (N, 3) ENU [m], [m/s]; alive : (N,) bool.
        """
        prob = self.problem
        alive = np.asarray(alive, dtype=bool)
        leader_p, leader_v = prob.leader.state(t_s)
        lost = ~alive & (self.slot_of >= 0)
        self.slot_of[~alive] = -1
        reallocated, elapsed, res = False, 0.0, None
        if alive.any() and (t_s + 1e-9 >= self._next_alloc_s or lost.any()):
            res, elapsed = self._allocate(t_s, p, v, alive, leader_p, leader_v)
            reallocated = True
            self._next_alloc_s = t_s + prob.alloc_period_s
        rep = repulsive_force(p, prob.field, prob.obstacles, alive=alive)
        offsets = np.zeros_like(p)
        offsets[alive] = prob.slots[self.slot_of[alive]]
        k1 = prob.gains.k_u1
        pull = position_terms(p, offsets, self.slot_of, leader_p, prob.topology, k1)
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
                pull = position_terms(p, offsets, self.slot_of, leader_p, prob.topology, k1)
        u = consensus_input(
            p,
            v,
            offsets,
            self.slot_of,
            leader_p,
            leader_v,
            prob.topology,
            prob.gains,
            rep.force,
            prob.dynamics.a_max_mps2,
            position=pull,
        )
        return ControlOutput(u, self.slot_of.copy(), reallocated, elapsed, res, escaping)
