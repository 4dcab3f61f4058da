"""What every controller does at an allocation event (Eq. 4 cost, the allocator call).

The allocation memory of :class:`~dpafsa.control.controller.FormationController`
(and of the NumPy oracle of the tests): the current slot set as a
:class:`~dpafsa.control.structures.Formation` and the MILP plan as a
:class:`~dpafsa.control.structures.PlanReference`, the structures the compiled
stages read.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from dpafsa.allocation.cost import swarm_cost
from dpafsa.control import structures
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


class AllocationMemory:
    """Allocation state of one run: the current slots, when the next allocation is due.

    slot_of : (N,) int64 slot of each vehicle (-1 before the first allocation
    and for lost vehicles); the allocator's warm start is the previous
    ``slot_of`` of the vehicles still alive.
    """

    def __init__(self, problem: Problem, *, rng: np.random.Generator) -> None:
        self.problem = problem
        self.rng = rng
        n = problem.n_vehicles
        self.slot_of = np.full(n, -1, dtype=np.int64)
        self._has_allocated = False
        self._next_alloc_s = -np.inf
        self.n_fallbacks = 0
        self.last_status = Status.OK
        self._epochs = problem.epochs
        self._epoch = -1
        self._enter_epoch(0)
        self.plan_stats = np.zeros(3)  # tracking error: sum of squares, samples, max [m]
        self.plan = structures.no_plan(n, self.plan_stats)

    def plan_summary(self) -> dict:
        """Tracking error to the MILP plan over the run ({} when no plan was tracked)."""
        ss, cnt, mx = self.plan_stats
        if cnt == 0:
            return {}
        return {"max_m": float(mx), "rms_m": float(np.sqrt(ss / cnt)), "samples": int(cnt)}

    def _enter_epoch(self, k: int) -> None:
        """Fly slot set k of the schedule from now on (``Problem.epochs``)."""
        e = self._epochs[k]
        self._epoch = k
        self._slots = np.array(e.slots, dtype=np.float64, order="C")
        self.topology = e.topology
        self.slot_base = e.base
        self.formation = structures.formation(self._slots, e.topology, self.slot_of, e.base)
        self.allocation = structures.allocation_state(
            self.problem, self._slots, in_kernel=self._kernel_allocation()
        )

    def _kernel_allocation(self) -> bool:
        """Whether the compiled loop can run this run's allocation events itself: a
        built-in allocator (a compiled event, ``kernel_spec``) on the dense Eq. 4 matrix
        (not the positions path above ``POINTS_MIN_ENTRIES``), no plan to track, and a
        PCG64 generator (the kernel draws from its state, ``allocation.pcg64``)."""
        prob = self.problem
        alloc = prob.allocator
        if not callable(getattr(alloc, "kernel_spec", None)):
            return False
        if not isinstance(getattr(self.rng, "bit_generator", None), np.random.PCG64):
            return False
        if getattr(alloc, "track", "slot") == "plan" or prob.centre not in ("centroid", "leader"):
            return False
        return not (
            hasattr(alloc, "allocate_points")
            and prob.n_vehicles * len(self._slots) > self.POINTS_MIN_ENTRIES
        )

    def next_change_s(self) -> float:
        """Time of the next formation change [s] (inf when none is left)."""
        k = self._epoch + 1
        return self._epochs[k].t_s if k < len(self._epochs) else np.inf

    def apply_due_changes(self, t_s: float) -> bool:
        """Switch to the slot set in force at ``t_s``; True if it changed.

        A change frees every slot and forces an allocation now, without a warm
        start (the old slot indices mean nothing in the new set).
        """
        changed = False
        while t_s + 1e-9 >= self.next_change_s():
            self._enter_epoch(self._epoch + 1)
            changed = True
        if changed:
            self.slot_of[:] = -1
            self._has_allocated = False
            self._next_alloc_s = -np.inf
        return changed

    def global_slot_of(self, alive: np.ndarray | None = None) -> np.ndarray:
        """Slots in the numbering of ``Problem.all_slots`` (-1: none or not alive)."""
        out = np.where(self.slot_of >= 0, self.slot_of + self.slot_base, -1)
        if alive is not None:
            out[~alive] = -1
        return out

    def allocation_due(self, t_s: float, alive: np.ndarray) -> bool:
        """Mark lost vehicles; True if an allocation runs at ``t_s`` (period, loss, new shape)."""
        self.apply_due_changes(t_s)
        if len(alive) and alive.all():  # (the usual step: nobody to mark)
            return t_s + 1e-9 >= self._next_alloc_s
        lost = ~alive & (self.slot_of >= 0)
        self.slot_of[~alive] = -1
        return bool(alive.any()) and (t_s + 1e-9 >= self._next_alloc_s or bool(lost.any()))

    #: above this many cost-matrix entries (N x S) an allocator with ``allocate_points``
    #: is called with positions instead of the dense Eq. 4 matrix (8 MB of float64)
    POINTS_MIN_ENTRIES = 1_000_000

    def _points_path(self, n_alive: int) -> bool:
        return (
            hasattr(self.problem.allocator, "allocate_points")
            and self.problem.centre in ("centroid", "leader")
            and n_alive * len(self._slots) > self.POINTS_MIN_ENTRIES
        )

    def _allocate(self, t_s, p, v, alive, leader_p, leader_v) -> tuple[Assignment, float]:
        """Allocate the alive vehicles at ``t_s``; return the result and its wall time [s]."""
        prob = self.problem
        idx = np.flatnonzero(alive)
        p = np.ascontiguousarray(p, dtype=np.float64)
        previous = None
        if self._has_allocated:
            prev = self.slot_of[idx]
            if np.all(prev >= 0):
                previous = prev
        if self._points_path(len(idx)):
            # a scalable allocator at a size where the dense (N, S) matrix would be
            # large: positions relative to the centroid (the Eq. 4 cost bit for bit)
            # or to the virtual leader
            pa = p[idx]
            if prob.centre == "centroid":
                x = pa - pa.mean(axis=0)
            else:
                x = pa - np.asarray(leader_p, dtype=np.float64)
            y = self._slots
            if prob.planar_centre:
                x, y = np.ascontiguousarray(x[:, :2]), np.ascontiguousarray(y[:, :2])
            t0 = time.perf_counter()
            res = prob.allocator.allocate_points(x, y, previous, rng=self.rng)
            elapsed = time.perf_counter() - t0
        else:
            cost, desired = swarm_cost(
                p, idx, self._slots, centre=prob.centre, leader_p=leader_p,
                planar=prob.planar_centre,
            )  # fmt: skip
            context = AllocationContext(
                t_s=t_s,
                p=p[idx],
                v=v[idx],
                desired=desired,
                offsets=self._slots,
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
        renewal = getattr(prob.allocator, "renewal_period_s", None)
        self._next_alloc_s = t_s + (prob.alloc_period_s if renewal is None else renewal)
        self._set_plan(res)
        return res, elapsed

    def _set_plan(self, res: Assignment) -> None:
        """The plan the vehicles track from now on (a plan-tracking MILP), :attr:`plan`."""
        if getattr(self.problem.allocator, "track", "slot") != "plan":
            return
        from dpafsa.allocation.milp.result import plan_arrays

        pl = res.info.get("plan") if res.info else None
        a = plan_arrays(pl if pl is not None and pl.has_trajectory else None, self.slot_of)
        self.plan = structures.plan_reference(a, self.plan_stats)
