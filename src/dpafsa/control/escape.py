"""Local-minimum escape: SA's probabilistic jump fused into the control input.

The paper (abstract, conclusion) fuses "the probabilistic jump mechanism of SA"
into the APF control input but gives no formula (MODEL.md sec. 9).  This module
states one precisely; docs/model-in-code.md, "Local-minimum escape", repeats it.

For every vehicle i with formation error x_i = p_i - p_0 - c_i:

1. Stall detection.  Let w_i be the position terms of Eq. 8 (the pull towards
   the formation) and g_i = w_i/|w_i|.  i is *stalled* when |x_i| >
   ``stall_error_m`` (far from its slot), |v_i| < ``stall_speed_mps`` (it
   hovers: obstacles are static, so a vehicle that slides around one keeps
   moving, one held at a local minimum does not, whether or not the formation
   flies on) and F_i . g_i < 0 for the obstacle force F_i (an obstacle pushes
   against the pull, so the field is what holds it).  A stall timer
   accumulates while this holds, else resets to 0.
2. Proposal.  When the timer reaches ``stall_time_s`` the vehicle proposes an
   escape direction d = normalise(n + beta (-g_i)): n is a uniformly random
   unit vector orthogonal to g_i (the direction of the pull), beta ~
   U(0, ``backward_bias``), both drawn from the run's generator.
3. Metropolis acceptance (Eq. 5 applied to the fused potential).  The fused
   potential of a vehicle at y is Phi_i(y) = A_i(y) + k_u3 U(y): U the
   repulsive field of the other vehicles and the obstacles (Eq. 6/7), A_i the
   potential of the attractive pinning term of Eq. 8, 1/2 k_u1 s^2 with
   s = |y - p_0 - c_i| (and, when the position terms are saturated,
   ``ConsensusGains.saturate_consensus``, a_max (s - r/2) for s > r = a_max/k_u1).
   With q = p_i + ``lookahead_m`` d, dPhi = Phi_i(q) - Phi_i(p_i); accept with
   probability 1 if dPhi < 0, else exp(-dPhi / T_i), T_i = ``t_initial`` *
   ``cooling``^m_i, m_i the number of i's earlier proposals (the annealing
   schedule of Sec. 3.3, per vehicle).  A q in contact has Phi = inf: rejected.
   On rejection the next proposal comes ``retry_s`` later.
4. Jump.  While an escape is active, the offset vehicle i tracks in Eq. 8 is
   c_i + delta_i with delta_i = p_i + ``lookahead_m`` d_i - p_0 - c_i, i.e. a
   sub-goal that stays ``lookahead_m`` ahead of the vehicle along d_i (where
   d_i points into an obstacle, i.e. against the obstacle force, its component
   along that force is removed, so the vehicle slides along the surface; where
   no obstacle force reaches the vehicle and d_i points away from the slot,
   d_i . g_i < 0, its component along g_i is removed, so the vehicle goes round
   instead of backing away for ever: from far away no line to the slot passes
   the obstacle, so an escape that kept receding would never end).  The
   repulsion keeps the vehicle off the obstacle while the sub-goal drags it
   along; this is the jump of the SA state expressed as a control input.
5. End.  The escape ends when the straight segment from p_i to its slot is
   clear (all 16 sample points farther than ``clearance_m`` from every
   obstacle surface) or |x_i| <= ``stall_error_m``; then delta_i = 0 and
   Eq. 8 takes over.  After ``hold_time_s`` without a clear line, a new direction is
   proposed at once (and every ``retry_s`` until one is accepted), so the
   vehicle is not pulled straight back into the basin it left.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class EscapeParams:
    """Parameters of the local-minimum escape (see the module docstring)."""

    stall_error_m: float = 2.0
    stall_speed_mps: float = 0.5
    stall_time_s: float = 2.0
    lookahead_m: float = 10.0
    backward_bias: float = 0.3
    hold_time_s: float = 20.0
    clearance_m: float = 3.0
    retry_s: float = 0.5
    t_initial: float = 500.0
    cooling: float = 0.95

    def __post_init__(self) -> None:
        for name, val in self.__dict__.items():
            if not np.isfinite(val) or val < 0:
                raise ValueError(f"escape.{name}: must be a finite number >= 0, got {val!r}")
        if not 0 < self.cooling < 1:
            raise ValueError(f"escape.cooling: must be in (0, 1), got {self.cooling}")
        for name in ("lookahead_m", "stall_time_s", "hold_time_s", "t_initial"):
            if getattr(self, name) <= 0:
                raise ValueError(f"escape.{name}: must be > 0")


def _orthogonal_unit(d: np.ndarray, g: np.ndarray) -> np.ndarray:
    """d with its component along unit g removed, normalised (fallback: horizontal normal)."""
    o = d - d.dot(g) * g
    n = np.linalg.norm(o)
    if n > 1e-9:
        return o / n
    o = np.array([-g[1], g[0], 0.0])
    n = np.linalg.norm(o)
    return o / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])


class EscapeState:
    """Per-vehicle escape memory (timers, directions, proposal counts) for N vehicles."""

    def __init__(self, params: EscapeParams, n: int) -> None:
        self.params = params
        self.timer_s = np.zeros(n)
        self.direction = np.zeros((n, 3))
        self.active = np.zeros(n, dtype=bool)
        self.active_since_s = np.zeros(n)
        self.pending = np.zeros(n, dtype=bool)
        self.retry_left_s = np.zeros(n)
        self.n_proposals = np.zeros(n, dtype=np.int64)
        self.counts = np.zeros(2, dtype=np.int64)  # accepted, rejected (the compiled step's layout)

    @property
    def n_accepted(self) -> int:
        """Escape proposals accepted so far."""
        return int(self.counts[0])

    @n_accepted.setter
    def n_accepted(self, value: int) -> None:
        self.counts[0] = value

    @property
    def n_rejected(self) -> int:
        """Escape proposals rejected so far."""
        return int(self.counts[1])

    @n_rejected.setter
    def n_rejected(self, value: int) -> None:
        self.counts[1] = value

    def update(
        self,
        t_s: float,
        dt_s: float,
        p: np.ndarray,
        v: np.ndarray,
        goal: np.ndarray,
        leader_v: np.ndarray,
        pull: np.ndarray,
        obstacle_force: np.ndarray,
        alive: np.ndarray,
        fused_potential,
        rng: np.random.Generator,
        line_clear=None,
    ) -> np.ndarray:
        """Advance timers, propose/accept escapes; return delta (N, 3) [m].

        goal : (N, 3) p_0 + c_i, the slot positions now.
        pull : (N, 3) w_i, the position terms of Eq. 8 (no detour).
        obstacle_force : (N, 3) repulsive force of the obstacles alone.
        fused_potential : callable(i, y (3,)) -> Phi_i(y).
        line_clear : callable(a (3,), b (3,)) -> bool, True when the segment is
            clear of obstacles; None treats every line as clear.
        """
        prm = self.params
        speed = np.sqrt(np.einsum("ij,ij->i", v, v))
        if not (self.active.any() or self.pending.any() or self.timer_s.any()) and np.all(
            speed >= prm.stall_speed_mps
        ):
            return np.zeros_like(p)  # fast path: nobody hovers, nothing in progress
        x = p - goal
        err = np.linalg.norm(x, axis=1)
        pull_n = np.linalg.norm(pull, axis=1)
        gdir = pull / np.maximum(pull_n, 1e-12)[:, None]
        opposed = np.einsum("ij,ij->i", obstacle_force, gdir) < 0.0
        # end escapes: slot in sight, slot reached, or vehicle lost
        for i in np.flatnonzero(self.active):
            clear = line_clear is None or line_clear(p[i], goal[i])
            if not alive[i] or err[i] <= prm.stall_error_m or clear:
                self.active[i] = False
                self.pending[i] = False
            elif t_s - self.active_since_s[i] >= prm.hold_time_s:
                self.active[i] = False
                self.pending[i] = True  # still blocked: propose again at once
        self.pending &= alive & (err > prm.stall_error_m)
        stalled = (
            alive
            & ~self.active
            & (err > prm.stall_error_m)
            & (pull_n > 0)
            & (speed < prm.stall_speed_mps)
            & opposed
        )
        self.timer_s = np.where(stalled, self.timer_s + dt_s, 0.0)
        self.retry_left_s = np.maximum(self.retry_left_s - dt_s, 0.0)
        due = (self.timer_s >= prm.stall_time_s) | (self.pending & (self.retry_left_s <= 0.0))
        for i in np.flatnonzero(due & ~self.active):
            g = gdir[i] if pull_n[i] > 0 else -x[i] / err[i]
            n = _orthogonal_unit(rng.standard_normal(3), g)
            beta = rng.uniform(0.0, prm.backward_bias)
            d = n - beta * g
            d /= np.linalg.norm(d)
            q = p[i] + prm.lookahead_m * d
            d_phi = fused_potential(i, q) - fused_potential(i, p[i])
            temp = prm.t_initial * prm.cooling ** self.n_proposals[i]
            self.n_proposals[i] += 1
            u01 = rng.uniform()
            accept = bool(np.isfinite(d_phi)) and (d_phi < 0 or u01 < np.exp(-d_phi / temp))
            if accept:
                self.active[i] = True
                self.active_since_s[i] = t_s
                self.direction[i] = d
                self.pending[i] = False
                self.timer_s[i] = 0.0
                self.n_accepted += 1
            else:
                self.timer_s[i] = prm.stall_time_s - prm.retry_s
                self.retry_left_s[i] = prm.retry_s
                self.n_rejected += 1
        delta = np.zeros_like(p)
        for i in np.flatnonzero(self.active):
            d = self.direction[i]
            f = obstacle_force[i]
            fn = np.linalg.norm(f)
            if fn > 0 and d.dot(f) < 0:
                # slide along the obstacle instead of pushing into it
                d = _orthogonal_unit(d, f / fn)
            elif fn == 0 and pull_n[i] > 0 and d.dot(gdir[i]) < 0:
                # out of every obstacle's reach: go round, do not back away further
                d = _orthogonal_unit(d, gdir[i])
            delta[i] = p[i] + prm.lookahead_m * d - goal[i]
        return delta
