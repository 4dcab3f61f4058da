"""Local-minimum escape: SA's probabilistic jump fused into the control input.

The paper (abstract, conclusion) fuses "the probabilistic jump mechanism of SA"
into the APF control input but gives no formula (MODEL.md sec. 9).  This module
states one precisely; README section "Local-minimum escape" repeats it.

For every vehicle i with formation error x_i = p_i - p_0 - c_i:

1. Stall detection.  i is *stalled* at time t when
   |x_i| > ``stall_error_m`` (far from its slot), |v_i - v_0| < ``stall_speed_mps``
   (not moving relative to the formation) and U_i > 0 (inside some repulsive
   band, so the field is what holds it).  A stall timer accumulates while this
   holds and resets to zero otherwise.
2. Proposal.  When the timer reaches ``stall_time_s`` the vehicle proposes a
   detour sub-goal q = p_i + r d, with r = ``detour_radius_m`` and d a unit
   vector drawn from the trial's generator: d = normalise(n + beta (-g)), n a
   uniformly random unit vector orthogonal to g = -x_i/|x_i| (the direction to
   the slot), beta ~ U(0, ``backward_bias``).
3. Metropolis acceptance (Eq. 5 applied to the fused potential).  The fused
   potential of a vehicle at position y is
       Phi_i(y) = 1/2 k_u1 |y - p_0 - c_i|^2 + k_u3 U(y),
   the attractive pinning term of Eq. 8 plus the repulsive field of the other
   vehicles and the obstacles.  dPhi = Phi_i(q) - Phi_i(p_i); accept with
   probability 1 if dPhi < 0, else exp(-dPhi / T_i), where T_i = ``t_initial`` *
   ``cooling``^m_i and m_i counts vehicle i's earlier proposals (the annealing
   schedule of Sec. 3.3, per vehicle).  A q inside contact has Phi = inf and is
   always rejected.
4. Jump.  On acceptance the vehicle's tracked offset becomes c_i + delta_i with
   delta_i = q - p_0 - c_i (kept fixed in the leader frame): the control input
   of Eq. 8 now pulls towards q.  delta_i is cleared once
   |p_i - p_0 - c_i - delta_i| < ``reach_tol_m`` or after ``hold_time_s``.
   On rejection the timer is set back by ``retry_s`` so the next proposal comes
   ``retry_s`` later.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EscapeParams:
    """Parameters of the local-minimum escape (see the module docstring)."""

    stall_error_m: float = 2.0
    stall_speed_mps: float = 0.3
    stall_time_s: float = 2.0
    detour_radius_m: float = 15.0
    backward_bias: float = 0.5
    hold_time_s: float = 6.0
    reach_tol_m: float = 1.0
    retry_s: float = 0.5
    t_initial: float = 50.0
    cooling: float = 0.95

    def __post_init__(self) -> None:
        for name, val in self.__dict__.items():
            if not np.isfinite(val) or val < 0:
                raise ValueError(f"escape.{name}: must be a finite number >= 0, got {val!r}")
        if not 0 < self.cooling < 1:
            raise ValueError(f"escape.cooling: must be in (0, 1), got {self.cooling}")
        if self.detour_radius_m <= 0 or self.stall_time_s <= 0:
            raise ValueError("escape.detour_radius_m and escape.stall_time_s must be > 0")


class EscapeState:
    """Per-vehicle escape memory (timers, detours, proposal counts) for N vehicles."""

    def __init__(self, params: EscapeParams, n: int) -> None:
        self.params = params
        self.timer_s = np.zeros(n)
        self.delta = np.zeros((n, 3))
        self.active = np.zeros(n, dtype=bool)
        self.active_since_s = np.zeros(n)
        self.n_proposals = np.zeros(n, dtype=np.int64)
        self.n_accepted = 0
        self.n_rejected = 0

    def update(
        self,
        t_s: float,
        dt_s: float,
        p: np.ndarray,
        v: np.ndarray,
        goal: np.ndarray,
        leader_v: np.ndarray,
        rep_potential: np.ndarray,
        alive: np.ndarray,
        fused_potential,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """Advance timers, propose/accept detours; return delta (N, 3) [m].

        goal : (N, 3) p_0 + c_i, the slot positions now.
        rep_potential : (N,) U_i at the current positions.
        fused_potential : callable(i, y (3,)) -> Phi_i(y) (see module docstring).
        """
        prm = self.params
        x = p - goal
        err = np.linalg.norm(x, axis=1)
        # finish detours that were reached or timed out
        reached = np.linalg.norm(p - goal - self.delta, axis=1) < prm.reach_tol_m
        expired = t_s - self.active_since_s >= prm.hold_time_s
        done = self.active & (reached | expired | ~alive)
        self.active[done] = False
        self.delta[done] = 0.0
        self.timer_s[done] = 0.0

        rel_speed = np.linalg.norm(v - leader_v, axis=1)
        stalled = (
            alive
            & ~self.active
            & (err > prm.stall_error_m)
            & (rel_speed < prm.stall_speed_mps)
            & (rep_potential > 0)
        )
        self.timer_s = np.where(stalled, self.timer_s + dt_s, 0.0)
        for i in np.flatnonzero(self.timer_s >= prm.stall_time_s):
            g = -x[i] / err[i]
            nrm = rng.standard_normal(3)
            nrm -= nrm.dot(g) * g
            nn = np.linalg.norm(nrm)
            nrm = nrm / nn if nn > 1e-12 else np.array([-g[1], g[0], 0.0])
            beta = rng.uniform(0.0, prm.backward_bias)
            d = nrm - beta * g
            d /= np.linalg.norm(d)
            q = p[i] + prm.detour_radius_m * d
            d_phi = fused_potential(i, q) - fused_potential(i, p[i])
            temp = prm.t_initial * prm.cooling ** self.n_proposals[i]
            self.n_proposals[i] += 1
            u01 = rng.uniform()
            accept = bool(np.isfinite(d_phi)) and (
                d_phi < 0 or u01 < np.exp(-d_phi / max(temp, 1e-300))
            )
            if accept:
                self.active[i] = True
                self.active_since_s[i] = t_s
                self.delta[i] = q - goal[i]
                self.timer_s[i] = 0.0
                self.n_accepted += 1
            else:
                self.timer_s[i] = prm.stall_time_s - prm.retry_s
                self.n_rejected += 1
        return self.delta
