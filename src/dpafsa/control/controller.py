"""One control step of DPAF-SA and its baselines: allocation, field, escape, Eq. 8, safety.

``FormationController`` is what both ``sim.simulate`` and the HIL companion
run; it sees only positions, velocities and an alive mask, never the simulator.
Allocation runs in Python (:class:`~dpafsa.control.allocation_step.AllocationMemory`,
any registered allocator); everything after it is a stage of the compiled
pipeline (:mod:`dpafsa.control.pipeline`), the same kernels
:func:`dpafsa.sim.simulate` runs many steps at a time.  A repulsive field
without compiled parameters (a user's own :class:`~dpafsa.fields.RepulsiveField`)
is a Python force stage: its forces (and, for the escape, its potentials) come
from ``fields.repulsive_force`` / ``fields.point_potential``, and the law,
the safety filter, sensing and plan tracking stay the compiled ones.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from dpafsa.control import _escape, pipeline, structures
from dpafsa.control.allocation_step import AllocationMemory, ControlOutput
from dpafsa.control.escape import EscapeParams, EscapeState
from dpafsa.control.structures import Forces, KernelCall, Leader, VehicleState
from dpafsa.safety.barrier import (
    STAT_FALLBACK,
    STAT_INSIDE,
    STAT_MAX_CHANGE,
    STAT_MODIFIED,
    STAT_SUM_CHANGE,
)

if TYPE_CHECKING:
    from dpafsa.sim.problem import Problem

__all__ = ["ControlOutput", "FormationController"]

_FORCES = KernelCall(pipeline.forces)
_LAW = KernelCall(pipeline.law_once)
_SAFETY = KernelCall(pipeline.safety_once)
_TRACKED = KernelCall(pipeline.tracked_reference)


class FormationController(AllocationMemory):
    """Stateful controller for one run (allocation memory, escape memory, rng).

    Structures of the compiled stages (:mod:`dpafsa.control.structures`):
    ``control``, ``field``, ``formation``, ``plan``, ``escape_memory``, ``filter``.
    """

    def __init__(self, problem: Problem, *, rng: np.random.Generator) -> None:
        super().__init__(problem, rng=rng)
        n = problem.n_vehicles
        self.control = structures.control_params(problem)
        self.field = structures.field_params(problem)
        self.escape = EscapeState(problem.escape or EscapeParams(), n)
        self.escape_memory = structures.escape_memory(self.escape)
        self.safety = problem.safety if getattr(problem, "safety", None) is not None else None
        self.filter = structures.filter_params(problem)
        self.safety_stats = self.filter.stats
        self.safety_steps = 0
        # the step's own structures, written in place each step (a structure the kernels
        # saw before is typed by identity, KernelCall); nothing of them leaves the step
        self._vehicles = VehicleState(
            np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n, dtype=np.bool_)
        )
        self._leader = Leader(np.zeros(3), np.zeros(3))
        self._forces = Forces(np.empty((n, 3)), np.empty(n), np.empty((n, 3)))

    # ------------------------------------------------------------------ the stages

    def repulsion(self, vehicles: VehicleState, *, out: Forces | None = None) -> Forces:
        """The force stage: compiled for a built-in field, else the field's own NumPy path.

        out : where the compiled stage writes (N rows); None: new arrays.
        """
        n = vehicles.p.shape[0]
        if self.field.compiled:
            if out is None:
                out = Forces(np.empty((n, 3)), np.empty(n), np.empty((n, 3)))
            _FORCES(vehicles, self.field, self.control, out)
            return out
        from dpafsa.fields import repulsive_force

        prob = self.problem
        res = repulsive_force(vehicles.p, prob.field, prob.obstacles, alive=vehicles.alive)
        obs = res.obstacle_force if res.obstacle_force is not None else np.zeros((n, 3))
        return Forces(
            np.ascontiguousarray(res.force, dtype=np.float64),
            np.ascontiguousarray(res.potential, dtype=np.float64),
            np.ascontiguousarray(obs, dtype=np.float64),
        )

    def escape_draws(self, n_due: int) -> None:
        """Draw the random numbers of ``n_due`` escape proposals from the run's generator
        into the escape memory (``EscapeMemory.draws``, ``n_ready[0]``)."""
        mem = self.escape_memory
        mem.draws[:n_due] = _escape.draw_escape(self.rng, n_due, self.escape.params.backward_bias)
        mem.n_ready[0] = n_due

    def _escape_potentials(self, vehicles: VehicleState, n_query: int) -> None:
        """A plug-in field's repulsive potentials at the escape's proposals (``fields``)."""
        from dpafsa.fields import point_potential

        prob, mem = self.problem, self.escape_memory
        p, alive = vehicles.p, vehicles.alive
        idx = np.arange(len(p))
        for m in range(n_query):
            i = int(mem.query_vehicle[m])
            others = p[alive & (idx != i)]
            for a in range(2):
                y = mem.query[m, a][None, :]
                mem.rep_u[m, a] = float(point_potential(y, prob.field, prob.obstacles, others)[0])
        mem.n_ready[2] = 1

    def law(self, t_s, vehicles, leader, rep, view) -> np.ndarray:
        """The law stage until it has its random numbers (and potentials): ``u`` (N, 3)."""
        u = np.zeros(vehicles.p.shape)  # (p is float64 and C-contiguous)
        while True:
            n = _LAW(float(t_s), vehicles, leader, self.formation, view, self.plan, rep,
                     self.control, self.field, self.escape_memory, u)  # fmt: skip
            if n == 0:
                return u
            if n > 0:
                self.escape_draws(n)
            else:
                self._escape_potentials(vehicles, -n)

    def filter_input(self, vehicles: VehicleState, u: np.ndarray) -> np.ndarray:
        """The safety stage (``problem.safety``) applied to one step's input ``u`` (N, 3).

        Decentralized: the compiled kernel the simulator runs in its loop;
        centralized: one QP (Clarabel) per step.  Statistics accumulate in
        :attr:`safety_stats` (``dpafsa.safety.STAT_*``).
        """
        self.safety_steps += 1
        if self.filter.on:
            _SAFETY(vehicles, u, self.filter)
            return u
        res = self.safety.filter(vehicles.p, vehicles.v, u, vehicles.alive)
        st = self.safety_stats
        st[STAT_MODIFIED] += res.n_modified
        st[STAT_FALLBACK] += res.n_fallback
        st[STAT_SUM_CHANGE] += res.sum_change_mps2
        st[STAT_MAX_CHANGE] = max(st[STAT_MAX_CHANGE], res.max_change_mps2)
        st[STAT_INSIDE] += res.n_inside
        return res.u

    def recorded_leader(self, leader_p, leader_v, p, v, alive) -> tuple[np.ndarray, np.ndarray]:
        """The leader state a trajectory records at this step: ``(leader_p, leader_v)``
        (``metrics.reference: leader``, ``Problem.metrics_reference``), or with ``tracked``
        the reference Eq. 8 tracks for the state the controller sees, ``p``, ``v`` (N, 3),
        ``alive`` (N,) (:func:`~dpafsa.control.pipeline.tracked_reference`), (3,) each."""
        if self.problem.metrics_reference != "tracked":
            return leader_p, leader_v
        leader = Leader(
            np.array(leader_p, dtype=np.float64, order="C"),
            np.array(leader_v, dtype=np.float64, order="C"),
        )
        seen = VehicleState(
            np.ascontiguousarray(p, dtype=np.float64),
            np.ascontiguousarray(v, dtype=np.float64),
            np.ascontiguousarray(alive, dtype=np.bool_),
        )
        ref = _TRACKED(seen, leader, self.control)
        return ref.p, ref.v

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

    # ------------------------------------------------------------------ one step

    def step(
        self,
        t_s: float,
        p: np.ndarray,
        v: np.ndarray,
        alive: np.ndarray,
        *,
        neighbours: np.ndarray | None = None,
    ) -> ControlOutput:
        """Compute the input for every vehicle at time ``t_s``: allocation (when due),
        then the force, law and safety stages.

        p, v : (N, 3) ENU [m], [m/s], the states the vehicles see of themselves;
        alive : (N,) bool.  neighbours : (N, N, >= 3) or None, the position each
        vehicle i last received from vehicle j (``[i, j, :3]``) for the consensus
        terms (``dpafsa.sensing``; used as given, so latency compensation is the
        caller's: ``Sensor.step`` returns predicted positions with
        ``neighbour_compensation = "extrapolate"``); None: every vehicle sees
        the others' ``p``.
        """
        prob = self.problem
        vehicles, leader = self._vehicles, self._leader
        if _fits(vehicles.p, p) and _fits(vehicles.v, v) and _fits(vehicles.alive, alive):
            # the same values as a new C-contiguous copy, in the step's own arrays
            vehicles.alive[...] = alive
            vehicles.p[...] = p
            vehicles.v[...] = v
            alive, p, v = vehicles.alive, vehicles.p, vehicles.v
            forces = self._forces
        else:  # another shape than the problem's: new arrays (the kernels judge them)
            alive = np.array(alive, dtype=np.bool_, order="C")
            p = np.array(p, dtype=np.float64, order="C")
            v = np.array(v, dtype=np.float64, order="C")
            vehicles, forces = VehicleState(p, v, alive), None
        leader.p[...], leader.v[...] = prob.leader.state(t_s)
        reallocated, elapsed, res = False, 0.0, None
        if self.allocation_due(t_s, alive):
            # copies: an allocator may keep what it is given (the step's arrays are reused)
            res, elapsed = self._allocate(
                t_s, p.copy(), v.copy(), alive.copy(), leader.p.copy(), leader.v.copy()
            )
            reallocated = True
        if not np.isfinite(p).all() and not np.all(np.isfinite(p[alive])):
            bad = np.flatnonzero(alive & ~np.all(np.isfinite(p), axis=1))
            raise ValueError(f"p: non-finite position for alive vehicle(s) {bad.tolist()}")
        view = structures.NO_VIEW
        if neighbours is not None:
            states = np.array(neighbours, dtype=np.float64, order="C")
            if states.ndim != 3 or states.shape[:2] != (len(p), len(p)) or states.shape[2] < 3:
                raise ValueError(
                    f"neighbours: expected shape ({len(p)}, {len(p)}, 6), got {states.shape}"
                )
            view = structures.neighbour_view(states)
        rep = self.repulsion(vehicles, out=forces)
        u = self.law(t_s, vehicles, leader, rep, view)
        if self.safety is not None:
            u = self.filter_input(vehicles, u)
        escaping = self.escape.active.copy() if self.control.escape_on else np.zeros(len(p), bool)
        return ControlOutput(u, self.global_slot_of(), reallocated, elapsed, res, escaping)


def _fits(buf: np.ndarray, a) -> bool:
    """Whether ``a`` is an array of ``buf``'s shape (copied into ``buf`` by the step)."""
    return isinstance(a, np.ndarray) and a.shape == buf.shape
