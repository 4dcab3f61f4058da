"""One control step of DPAF-SA and its baselines: allocation, field, escape, Eq. 8.

``FormationController`` is what both ``sim.simulate`` and the HIL companion
run; it sees only positions, velocities and an alive mask, never the simulator.
Allocation runs in Python (:class:`~dpafsa.control.allocation_step.AllocationMemory`,
any registered allocator); everything after it is the compiled step of
``control/_step.py``, the same kernels :func:`dpafsa.sim.simulate` runs many
steps at a time.  A repulsive field without compiled parameters (a user's own
:class:`~dpafsa.fields.RepulsiveField`) runs the NumPy reference
(``control/reference.py``) instead.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from dpafsa.control import _escape, _step
from dpafsa.control import _kernel_base as _kb
from dpafsa.control.allocation_step import AllocationMemory, ControlOutput
from dpafsa.control.escape import EscapeParams, EscapeState
from dpafsa.control.reference import ReferenceController
from dpafsa.fields.forces import DENSE_FORCE_LIMIT
from dpafsa.safety.barrier import (
    N_PRM,
    N_STATS,
    STAT_FALLBACK,
    STAT_INSIDE,
    STAT_MAX_CHANGE,
    STAT_MODIFIED,
    STAT_SUM_CHANGE,
)

if TYPE_CHECKING:
    from dpafsa.sim.problem import Problem

__all__ = ["ControlOutput", "FormationController", "compiled_params"]

_NO_VIEW = np.zeros((0, 0, 6))
_NO_RX = np.zeros((0, 0), dtype=np.int64)  # the neighbours given to step() are already compensated


def compiled_params(problem: Problem) -> np.ndarray:
    """The parameter vector ``prm`` of the compiled step (indices ``_step.P_*``)."""
    prm = np.zeros(_kb.N_PRM)
    prm[_kb.P_DT] = problem.dt_s
    prm[_kb.P_K1] = problem.gains.k_u1
    prm[_kb.P_K2] = problem.gains.k_u2
    prm[_kb.P_K3] = problem.gains.k_u3
    prm[_kb.P_A_MAX] = problem.dynamics.a_max_mps2
    prm[_kb.P_V_MAX] = problem.dynamics.v_max_mps
    prm[_kb.P_SATURATE] = float(problem.gains.saturate_consensus)
    esc = problem.escape
    prm[_kb.P_ESCAPE] = float(esc is not None)
    e = esc if esc is not None else EscapeParams()
    prm[_kb.P_STALL_ERROR] = e.stall_error_m
    prm[_kb.P_STALL_SPEED] = e.stall_speed_mps
    prm[_kb.P_STALL_TIME] = e.stall_time_s
    prm[_kb.P_LOOKAHEAD] = e.lookahead_m
    prm[_kb.P_BACKWARD_BIAS] = e.backward_bias
    prm[_kb.P_HOLD_TIME] = e.hold_time_s
    prm[_kb.P_CLEARANCE] = e.clearance_m
    prm[_kb.P_RETRY] = e.retry_s
    prm[_kb.P_T_INITIAL] = e.t_initial
    prm[_kb.P_COOLING] = e.cooling
    prm[_kb.P_DENSE_LIMIT] = DENSE_FORCE_LIMIT
    return prm


class FormationController(AllocationMemory):
    """Stateful controller for one run (allocation memory, escape memory, rng).

    ``compiled`` is False when the problem's field has no compiled parameters;
    :meth:`step` then runs the NumPy reference controller.
    """

    def __init__(self, problem: Problem, *, rng: np.random.Generator) -> None:
        super().__init__(problem, rng=rng)
        n = problem.n_vehicles
        kernel_params = getattr(problem.field, "_kernel_params", None)
        par = kernel_params() if callable(kernel_params) else None
        self.compiled = par is not None
        self._reference = None
        if not self.compiled:
            self._reference = ReferenceController(problem, rng=rng)
            self.slot_of = self._reference.slot_of  # one memory, seen from both
            self.escape = self._reference.escape
            return
        self.escape = EscapeState(problem.escape or EscapeParams(), n)
        self._escape_on = problem.escape is not None
        obs = problem.obstacles
        if obs is None or len(obs) == 0:
            geom, ms, mc = np.zeros((0, 6)), 0, 0
        else:
            geom, ms, mc = obs._geometry, obs._n_spheres, obs._n_cylinders
        # private writeable C-contiguous copies: one numba specialisation for every run
        self._static_args = (
            np.array(par, dtype=np.float64, order="C"),
            np.array(geom, dtype=np.float64, order="C"),
            int(ms),
            int(mc),
            compiled_params(problem),
        )
        self._set_kernel_args()
        self.safety = problem.safety if getattr(problem, "safety", None) is not None else None
        self.safety_stats = np.zeros(N_STATS)
        self.safety_steps = 0
        if self.safety is not None:
            s_geom, s_ms, s_mc, s_prm = self.safety.kernel_args(n)
            self.safety_args = (
                self.safety.mode == "decentralized",
                np.array(s_geom, dtype=np.float64, order="C"),
                int(s_ms),
                int(s_mc),
                np.array(s_prm, dtype=np.float64, order="C"),
                self.safety_stats,
            )
        else:
            self.safety_args = (False, np.zeros((0, 6)), 0, 0, np.zeros(N_PRM), self.safety_stats)

    def _enter_epoch(self, k: int) -> None:
        super()._enter_epoch(k)
        if getattr(self, "_static_args", None) is not None:
            self._set_kernel_args()

    def _set_kernel_args(self) -> None:
        topo = self.topology
        self.kernel_args = (
            self._slots,
            np.array(topo.receivers, dtype=np.int64, order="C"),
            np.array(topo.senders, dtype=np.int64, order="C"),
            np.array(topo.pinned, dtype=np.bool_, order="C"),
            *self._static_args,
        )

    @property
    def escape_memory(self) -> tuple:
        """The escape arrays the compiled step updates in place (kernel argument order)."""
        e = self.escape
        return (
            e.timer_s,
            e.direction,
            e.active,
            e.active_since_s,
            e.pending,
            e.retry_left_s,
            e.n_proposals,
            e.counts,
        )

    def filter_input(self, p, v, u, alive) -> np.ndarray:
        """The safety filter (``problem.safety``) applied to one step's input ``u`` (N, 3).

        Decentralized: the compiled kernel the simulator runs in its loop;
        centralized: one QP (Clarabel) per step.  Statistics accumulate in
        :attr:`safety_stats` (``dpafsa.safety.STAT_*``).
        """
        self.safety_steps += 1
        if self.safety.mode == "decentralized":
            u = np.ascontiguousarray(u, dtype=np.float64).copy()
            _step.safety_filter(p, v, u, alive, *self.safety_args[1:])
            return u
        res = self.safety.filter(p, v, u, alive)
        st = self.safety_stats
        st[STAT_MODIFIED] += res.n_modified
        st[STAT_FALLBACK] += res.n_fallback
        st[STAT_SUM_CHANGE] += res.sum_change_mps2
        st[STAT_MAX_CHANGE] = max(st[STAT_MAX_CHANGE], res.max_change_mps2)
        st[STAT_INSIDE] += res.n_inside
        return res.u

    def safety_summary(self) -> dict:
        """Per-run statistics of the safety filter ({} when it is off)."""
        if self.safety is None:
            return {}
        st = self.safety_stats
        n_mod = int(st[STAT_MODIFIED])
        return {
            "mode": self.safety.mode,
            "steps": int(self.safety_steps),
            "modified": n_mod,
            "fallbacks": int(st[STAT_FALLBACK]),
            "inside_margin": int(st[STAT_INSIDE]),
            "mean_change_mps2": float(st[STAT_SUM_CHANGE] / n_mod) if n_mod else 0.0,
            "max_change_mps2": float(st[STAT_MAX_CHANGE]),
        }

    def escape_draws(self, n_due: int) -> np.ndarray:
        """Random numbers of ``n_due`` escape proposals from the run's generator (n_due, 5)."""
        return _escape.draw_escape(self.rng, n_due, self.escape.params.backward_bias)

    def step(
        self,
        t_s: float,
        p: np.ndarray,
        v: np.ndarray,
        alive: np.ndarray,
        *,
        neighbours: np.ndarray | None = None,
    ) -> ControlOutput:
        """Compute the input for every vehicle at time ``t_s``.

        p, v : (N, 3) ENU [m], [m/s], the states the vehicles see of themselves;
        alive : (N,) bool.  neighbours : (N, N, >= 3) or None, the position each
        vehicle i last received from vehicle j (``[i, j, :3]``) for the consensus
        terms (``dpafsa.sensing``; used as given, so latency compensation is the
        caller's: ``Sensor.step`` returns predicted positions with
        ``neighbour_compensation = "extrapolate"``); None: every vehicle sees
        the others' ``p``.
        """
        if self._reference is not None:
            if neighbours is not None:
                raise ValueError("neighbours: needs the compiled step (a field with kernel params)")
            return self._reference.step(t_s, p, v, alive)
        prob = self.problem
        alive = np.ascontiguousarray(alive, dtype=np.bool_)
        p = np.ascontiguousarray(p, dtype=np.float64)
        v = np.ascontiguousarray(v, dtype=np.float64)
        leader_p, leader_v = prob.leader.state(t_s)
        leader_p = np.ascontiguousarray(leader_p, dtype=np.float64)
        leader_v = np.ascontiguousarray(leader_v, dtype=np.float64)
        reallocated, elapsed, res = False, 0.0, None
        if self.allocation_due(t_s, alive):
            res, elapsed = self._allocate(t_s, p, v, alive, leader_p, leader_v)
            reallocated = True
        if not np.all(np.isfinite(p[alive])):
            bad = np.flatnonzero(alive & ~np.all(np.isfinite(p), axis=1))
            raise ValueError(f"p: non-finite position for alive vehicle(s) {bad.tolist()}")
        use_view = neighbours is not None
        view = np.ascontiguousarray(neighbours, dtype=np.float64) if use_view else _NO_VIEW
        if use_view and (view.ndim != 3 or view.shape[:2] != (len(p), len(p))):
            raise ValueError(
                f"neighbours: expected shape ({len(p)}, {len(p)}, 6), got {view.shape}"
            )
        u = np.zeros_like(p)
        draws = _escape.NO_DRAWS
        while True:
            n_due = _step.control_inputs(
                float(t_s), p, v, alive, self.slot_of, leader_p, leader_v, *self.kernel_args,
                *self.escape_memory, draws, draws.shape[0] > 0, view, use_view, _NO_RX, False,
                *self.plan_args,
                u,
            )  # fmt: skip
            if not n_due:
                break
            draws = self.escape_draws(n_due)
        if self.safety is not None:
            u = self.filter_input(p, v, u, alive)
        escaping = self.escape.active.copy() if self._escape_on else np.zeros(len(p), bool)
        return ControlOutput(u, self.global_slot_of(), reallocated, elapsed, res, escaping)
