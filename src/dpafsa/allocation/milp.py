"""Receding-horizon MILP baseline: allocation planned jointly with trajectories.

The paper's third baseline (Sec. 4.1, ref. [18]; MODEL.md sec. 12) is a
centralised mixed-integer programme that models the UAV-to-slot allocation
together with trajectory planning and collision constraints over one horizon.
This module builds that programme with sparse matrices and solves it with
HiGHS through :func:`scipy.optimize.milp`.

Model over steps k = 0..H of length dt (``plan_dt_s``), vehicles i, slots j
------------------------------------------------------------------------------
* continuous p_ik, v_ik (k = 0..H), u_ik (k = 0..H-1); p_i0, v_i0 fixed to
  the current state;
* exact zero-order-hold double integrator (Eq. 1 discretised):
  ``p+ = p + v dt + u dt^2 / 2``, ``v+ = v + u dt``;
* polyhedral speed and acceleration limits (see *Conservatism*) on v_ik
  (k >= 1) and u_ik;
* binary x_ij: every vehicle takes exactly one slot, every slot at most one
  vehicle (N <= S);
* terminal formation: the target of vehicle i is ``sum_j x_ij T_j``, linear
  because row x_i is one-hot, so ``|p_iH - sum_j x_ij T_j| <= e_i`` (per axis,
  slack e_i >= 0, L1-penalised) is exactly the big-M implication
  "x_ij = 1  =>  |p_iH - T_j| <= e_i" for integral x, without an M and with
  a tighter LP relaxation.  ``terminal="hard"`` fixes e_i = 0.  The terminal
  velocity is pulled to the leader's the same way (always soft);
* obstacles: each obstacle's axis-aligned bounding box inflated by
  ``obstacle_margin_m``; per vehicle, obstacle and step six face binaries,
  at least one face active (big-M);
* separation: per vehicle pair and step, at least one of the six axis
  separations ``+-(p_i - p_l)_a >= separation_m`` (big-M);
* objective ``w_assign sum cost_ij x_ij + w_terminal sum e + w_terminal_velocity
  sum e_v + w_effort sum |u|`` (|u| through auxiliary variables).

Terminal targets are leader-relative
------------------------------------
The cost matrix (Eq. 4) is built around the dynamic virtual centre, but the
controller (Eq. 8) tracks the *leader*-relative slot of the assigned index,
so trajectories are planned to where those slots are at the end of the
horizon: ``T_j = leader_p + leader_v H dt + offsets_j`` (constant leader
velocity over the horizon).  The cost matrix enters only through the
assignment term of the objective.

Keeping it small and fast (all reductions are exact)
----------------------------------------------------
* Per-axis bounds on p_ik and v_ik follow from the initial state and the
  limits.  A disjunction the bounds already satisfy (obstacle or other
  vehicle out of reach at that step) is dropped, a face the bounds make
  impossible gets no binary, and every big-M is the smallest valid value.
* Valid inequalities ``e_i >= sum_j g_ij x_ij`` (g_ij: distance of T_j from
  what vehicle i can reach, per axis and along each polygon normal) close
  most of the LP-relaxation gap when slots are out of reach.
* Lazy collision constraints (``lazy_collisions=True``): the programme is
  first solved without collision disjunctions; the plan is checked against
  every candidate disjunction, the violated (vehicle, obstacle) and
  (vehicle, vehicle) pairs are added for all steps, and it is solved again
  until the plan violates none.  The last programme is a relaxation of the
  full one whose optimum satisfies the full one, so the result and its gap
  are those of the full programme; most pairs never need binaries.
* ``mip_rel_gap`` is relative to ``objective + mip_gap_offset`` (default N):
  a converged formation has an objective near 0, and a purely relative gap
  would make HiGHS prove micro-optimal detours (the full programme of the
  3-vehicle crossing in the tests: 10 s without the offset, 1.4 s with it).

Conservatism (deliberate, documented)
-------------------------------------
* Speed and acceleration use the same polytope: a regular polygon with
  ``speed_polygon_sides`` sides in x-y whose vertices lie on the circle of
  radius ``sqrt(1 - vertical_share^2) * limit``, times the box
  ``|z| <= vertical_share * limit``.  Every vertex lies on the sphere of radius
  ``limit``, so the polytope is inside the Euclidean ball of Eq. 1 and planned
  v, u are admissible for the double integrator.  It gives up the polygon's
  apothem factor ``cos(pi / sides)`` in x-y (7.6 % for 8 sides) and the
  freedom to trade horizontal for vertical speed.
* A current velocity outside the polytope (legal under the ball) would make
  step 1 infeasible, so the speed limit at step k is the scaled polytope
  ``s_ik P`` with ``s_ik = max(1, g_i - k a_max dt / v_max)``, g_i the gauge of
  v_i0: braking along the velocity ray achieves it, and the nominal limit
  applies after a few steps.
* Separation is the max-axis (L-infinity) distance, which never exceeds the
  Euclidean distance; obstacles are bounding boxes, larger than spheres and
  cylinders.  Face rows are tightened by ``2e-6 M + 1e-7`` so HiGHS'
  integrality and feasibility tolerances cannot let a planned point into a box.
* ``collision_check="points"`` constrains the samples k = 1..H only: the path
  between samples may clip a box corner.  ``"segments"`` puts both ends of
  each step on the same face, so the chord between samples stays outside
  (the ZOH parabola can still bulge by at most ``a_max dt^2 / 8``).
* A vehicle already inside an inflated box, or a pair already closer than the
  separation at k = 0, would make the programme infeasible whatever the
  allocation; those pairs are left out and listed in ``MilpPlan.skipped``.

Failures are statuses, never silent
-----------------------------------
:func:`plan` returns a :class:`MilpPlan` with status OK, TIME_LIMIT (with or
without a solution), INFEASIBLE or FAILED.  :class:`MilpAllocator` returns the
plan's assignment for OK and TIME_LIMIT-with-solution and otherwise FALLBACK
to ``previous`` (or the Hungarian assignment of the cost matrix) with a
message saying why.

Determinism: the model is built without randomness and HiGHS runs with its
fixed default seed, so equal inputs give equal results unless the wall-clock
``time_limit_s`` binds; ``node_limit`` is a machine-independent budget.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.optimize import Bounds, LinearConstraint, linear_sum_assignment, milp

from dpafsa.allocation.registry import assignment_cost, check_cost, register_allocator
from dpafsa.types import AllocationContext, Assignment, Status

__all__ = ["MilpAllocator", "MilpParams", "MilpPlan", "plan"]

_SEPARATION_PAIRS = ("near", "all", "none")
_TERMINAL = ("soft", "hard")
_COLLISION_CHECK = ("points", "segments")
# HiGHS defaults: integrality tolerance 1e-6 (a binary may be 1 - 1e-6), row tolerance 1e-7
_INT_TOL, _ROW_TOL = 2e-6, 1e-7


@dataclass(frozen=True)
class MilpParams:
    """Options of the MILP baseline (validated on construction).

    horizon_steps : H, number of planning steps (>= 1).
    plan_dt_s : planning step [s] (> 0); independent of the control step.
    time_limit_s : wall-clock budget of the solve loop [s] (> 0), shared by
        all lazy rounds.
    mip_rel_gap : HiGHS relative optimality gap at which to stop (>= 0),
        relative to ``objective + mip_gap_offset``.
    mip_gap_offset : constant added to the objective (a variable fixed at 1)
        so that the relative gap does not vanish with the objective: a
        converged formation has cost and terminal error near 0, and HiGHS would
        otherwise have to prove micro-optimal detours.  None -> N (about 1 m of
        cost or terminal error per vehicle); not included in ``objective``.
    node_limit : HiGHS branch-and-bound node budget per round, or None.
    big_m : constant big-M [m] for every disjunction, or None for the smallest
        valid value per constraint from the reachable position bounds.  A
        constant below that value cuts off feasible trajectories.
    separation_m : pairwise max-axis separation [m]; None -> ``context.d_min_m``.
    obstacle_margin_m : inflation of every obstacle bounding box [m];
        None -> ``context.d_min_m``.
    separation_pairs : "near" (only pairs and steps within reach of each
        other are candidates; exact), "all" (every pair and step, for
        cross-checks), "none" (no separation constraints).
    collision_check : "points" (samples k = 1..H) or "segments" (both ends of
        each step on one face).
    lazy_collisions : add collision disjunctions only when a plan violates
        them (exact, much faster); False builds them all at once.
    speed_polygon_sides : sides of the x-y polygon of the speed and
        acceleration polytope (>= 3).
    vertical_share : z half-height of the polytope as a fraction of the limit,
        in (0, 1); the x-y circumradius is ``sqrt(1 - share^2)`` times the limit.
    terminal : "soft" (L1 slack, penalised) or "hard" (p_iH on the target).
    w_assign : weight of ``sum cost_ij x_ij`` [1/m].
    w_terminal : weight of the L1 terminal position error [1/m].
    w_terminal_velocity : weight of the L1 terminal velocity error [s/m].
    w_effort : weight of ``sum_k sum_i |u_ik|_1`` [s^2/m].
        The last two only regularise the plan; they are small so that the
        relative gap is spent on the allocation and the terminal error, not on
        shaving acceleration around obstacles (10x larger weights made the
        N = 8 obstacle cases hit the time limit most of the time).
    """

    horizon_steps: int = 10
    plan_dt_s: float = 1.0
    time_limit_s: float = 2.0
    mip_rel_gap: float = 1e-3
    mip_gap_offset: float | None = None
    node_limit: int | None = None
    big_m: float | None = None
    separation_m: float | None = None
    obstacle_margin_m: float | None = None
    separation_pairs: str = "near"
    collision_check: str = "points"
    lazy_collisions: bool = True
    speed_polygon_sides: int = 8
    vertical_share: float = 0.5
    terminal: str = "soft"
    w_assign: float = 1.0
    w_terminal: float = 1.0
    w_terminal_velocity: float = 0.01
    w_effort: float = 0.001

    def __post_init__(self) -> None:
        _check_int("horizon_steps", self.horizon_steps, 1)
        _check_int("speed_polygon_sides", self.speed_polygon_sides, 3)
        if self.node_limit is not None:
            _check_int("node_limit", self.node_limit, 1)
        _check_float("plan_dt_s", self.plan_dt_s, positive=True)
        _check_float("time_limit_s", self.time_limit_s, positive=True)
        _check_float("mip_rel_gap", self.mip_rel_gap)
        for name in ("w_assign", "w_terminal", "w_terminal_velocity", "w_effort"):
            _check_float(name, getattr(self, name))
        for name in ("separation_m", "obstacle_margin_m", "mip_gap_offset"):
            if getattr(self, name) is not None:
                _check_float(name, getattr(self, name))
        if self.big_m is not None:
            _check_float("big_m", self.big_m, positive=True)
        if not isinstance(self.vertical_share, int | float) or not 0 < self.vertical_share < 1:
            raise ValueError(f"vertical_share: must be in (0, 1), got {self.vertical_share!r}")
        if not isinstance(self.lazy_collisions, bool):
            raise ValueError(f"lazy_collisions: must be a bool, got {self.lazy_collisions!r}")
        for name, allowed in (
            ("separation_pairs", _SEPARATION_PAIRS),
            ("collision_check", _COLLISION_CHECK),
            ("terminal", _TERMINAL),
        ):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}: must be one of {allowed}, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class MilpPlan:
    """Result of one MILP plan.

    status : OK (optimal within ``mip_rel_gap``), TIME_LIMIT (time or node
        limit; ``slot_of`` is None when no collision-free solution was found),
        INFEASIBLE, or FAILED (solver error or unexpected solver status).
    message : why, for anything but OK.
    slot_of : (N,) int64 slot of each vehicle, or None without a solution.
    p, v : (H+1, N, 3) planned positions [m] and velocities [m/s], or None.
    u : (H, N, 3) planned accelerations [m/s^2], or None.
    targets : (S, 3) slot positions at the end of the horizon [m].
    terminal_error_m : (N,) L1 distance of p_iH from its slot's target, or None.
    objective : objective value of the returned solution, without the gap
        offset (nan without a solution).
    mip_gap : HiGHS relative gap of the returned solution, relative to
        ``objective + mip_gap_offset`` (nan without a solution).
    solve_time_s : wall-clock time of the solve loop (model assembly and all
        HiGHS calls) [s].
    solver_status : :func:`scipy.optimize.milp` status of the last call
        (-1: not called).
    solver_message : HiGHS message of the last call.
    n_variables, n_binaries, n_constraints : size of the last programme solved.
    n_candidate_binaries : binaries of the full programme (every candidate
        disjunction), what ``lazy_collisions=False`` would solve.
    n_nodes : branch-and-bound nodes over all rounds.
    rounds : HiGHS calls (lazy-constraint rounds).
    skipped : ``(kind, a, b)`` constraints left out because they are already
        violated at k = 0: ``("obstacle", vehicle, obstacle)`` or
        ``("separation", vehicle, vehicle)``.
    """

    status: Status
    message: str
    slot_of: np.ndarray | None
    p: np.ndarray | None
    v: np.ndarray | None
    u: np.ndarray | None
    targets: np.ndarray
    terminal_error_m: np.ndarray | None
    objective: float
    mip_gap: float
    solve_time_s: float
    solver_status: int
    solver_message: str
    n_variables: int
    n_binaries: int
    n_constraints: int
    n_candidate_binaries: int
    n_nodes: int
    rounds: int
    skipped: tuple[tuple[str, int, int], ...] = ()


def plan(
    cost: np.ndarray, context: AllocationContext, params: MilpParams | None = None
) -> MilpPlan:
    """Plan the allocation and the trajectories of the horizon with one MILP.

    Parameters
    ----------
    cost : (N, S) float64, N <= S; assignment cost d_ij of Eq. 4 [m].
    context : vehicle states p, v (N, 3), slot ``offsets`` (S, 3), leader state,
        ``obstacles`` (any object with ``bounding_boxes() -> (lo (M, 3),
        hi (M, 3))`` and ``len()``, or None), ``v_max_mps``, ``a_max_mps2``,
        ``d_min_m``.
    params : :class:`MilpParams`; defaults if None.

    Returns
    -------
    MilpPlan
        Infeasibility, limits and solver errors are reported in ``status``.
    """
    params = MilpParams() if params is None else params
    cost, _ = check_cost(cost, None)
    ctx = _check_context(context, cost.shape)
    core = _core(cost, ctx, params)
    if cost.shape[0] == 0:
        h = params.horizon_steps
        return _no_solution(
            core,
            Status.OK,
            "",
            slot_of=np.zeros(0, dtype=np.int64),
            p=np.zeros((h + 1, 0, 3)),
            v=np.zeros((h + 1, 0, 3)),
            u=np.zeros((h, 0, 3)),
            terminal_error_m=np.zeros(0),
            objective=0.0,
            mip_gap=0.0,
            solver_message="no vehicles: solver not called",
        )
    return _solve(core, _candidates(core, ctx, params), params)


_STDOUT_LOCK = threading.Lock()


@contextlib.contextmanager
def _native_stdout_silenced():
    """Point file descriptor 1 at /dev/null while HiGHS runs.

    HiGHS 1.12 prints debug lines ("HighsMipSolverData::transformNewInteger...")
    from C++ straight to fd 1, past ``disp=False``; they would interleave with a
    CLI's output.  Python-level output is flushed first and fd 1 restored after.
    """
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # no real stdout (e.g. captured)
        yield
        return
    with _STDOUT_LOCK:
        sys.stdout.flush()
        saved = os.dup(fd)
        try:
            with open(os.devnull, "wb") as null:
                os.dup2(null.fileno(), fd)
            yield
        finally:
            os.dup2(saved, fd)
            os.close(saved)


@register_allocator("milp")
class MilpAllocator:
    """Receding-horizon MILP allocator (paper Sec. 4.1, ref. [18]).

    Keyword arguments are those of :class:`MilpParams`; see the module
    docstring for the model.  ``info`` of the returned :class:`Assignment`:
    ``plan_status``, ``mip_gap``, ``solve_time_s``, ``solver_status``,
    ``solver_message``, ``objective``, ``plan_p`` (H+1, N, 3), ``plan_v``
    (H+1, N, 3), ``plan_u`` (H, N, 3) (None on fallback), ``targets`` (S, 3),
    ``terminal_error_m`` (N,), ``n_variables``, ``n_binaries``,
    ``n_constraints``, ``n_candidate_binaries``, ``rounds``, ``skipped``.
    """

    def __init__(self, **params: Any) -> None:
        self.params = MilpParams(**params)

    def plan(self, cost: np.ndarray, context: AllocationContext) -> MilpPlan:
        """:func:`plan` with this allocator's parameters."""
        return plan(cost, context, self.params)

    def allocate(
        self,
        cost: np.ndarray,
        previous: np.ndarray | None,
        *,
        rng: np.random.Generator,
        context: AllocationContext | None = None,
    ) -> Assignment:
        """Allocate slots by solving the MILP; ``rng`` is unused (deterministic).

        Returns the plan's assignment when it is optimal (OK) or the best
        collision-free solution at the limit (TIME_LIMIT); otherwise FALLBACK
        to ``previous`` or, on the first call, the Hungarian assignment of
        ``cost``, with the reason in ``message``.
        """
        cost, previous = check_cost(cost, previous)
        if context is None:
            raise ValueError(
                "context: the milp allocator needs an AllocationContext (vehicle states, "
                "slot offsets, leader state, obstacles, limits); got None"
            )
        result = self.plan(cost, context)
        if result.slot_of is not None:
            slot_of, status, message = result.slot_of, result.status, result.message
        else:
            if previous is not None:
                slot_of, used = previous.copy(), "the previous assignment"
            else:
                slot_of = linear_sum_assignment(cost)[1].astype(np.int64)
                used = "the Hungarian assignment of the cost matrix"
            status = Status.FALLBACK
            message = f"MILP {result.status.value}: {result.message}; fell back to {used}"
        info = {
            "plan_status": result.status,
            "mip_gap": result.mip_gap,
            "solve_time_s": result.solve_time_s,
            "solver_status": result.solver_status,
            "solver_message": result.solver_message,
            "objective": result.objective,
            "plan_p": result.p,
            "plan_v": result.v,
            "plan_u": result.u,
            "targets": result.targets,
            "terminal_error_m": result.terminal_error_m,
            "n_variables": result.n_variables,
            "n_binaries": result.n_binaries,
            "n_constraints": result.n_constraints,
            "n_candidate_binaries": result.n_candidate_binaries,
            "rounds": result.rounds,
            "skipped": result.skipped,
        }
        return Assignment(
            slot_of=slot_of,
            cost=assignment_cost(cost, slot_of),
            status=status,
            message=message,
            n_evals=result.n_nodes,
            info=info,
        )


# --------------------------------------------------------------------------- validation


def _check_int(name: str, value: Any, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"{name}: must be an integer >= {minimum}, got {value!r}")


def _check_float(name: str, value: Any, *, positive: bool = False) -> None:
    ok = isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)
    ok = ok and math.isfinite(value) and (value > 0 if positive else value >= 0)
    if not ok:
        rule = "> 0" if positive else ">= 0"
        raise ValueError(f"{name}: must be a finite number {rule}, got {value!r}")


@dataclass(frozen=True)
class _Ctx:
    """The parts of the AllocationContext the MILP uses, validated."""

    p: np.ndarray
    v: np.ndarray
    offsets: np.ndarray
    leader_p: np.ndarray
    leader_v: np.ndarray
    box_lo: np.ndarray
    box_hi: np.ndarray
    v_max: float
    a_max: float
    d_min: float


def _check_context(context: Any, shape: tuple[int, int]) -> _Ctx:
    n, s = shape

    def arr(name: str, want: tuple[int, ...]) -> np.ndarray:
        a = np.asarray(getattr(context, name), dtype=np.float64)
        if a.shape != want or not np.all(np.isfinite(a)):
            raise ValueError(f"context.{name}: expected finite shape {want}, got {a.shape}")
        return a

    _check_float("context.v_max_mps", context.v_max_mps, positive=True)
    _check_float("context.a_max_mps2", context.a_max_mps2, positive=True)
    _check_float("context.d_min_m", context.d_min_m)
    obstacles = context.obstacles
    if obstacles is None or len(obstacles) == 0:
        lo = hi = np.zeros((0, 3))
    else:
        lo, hi = (np.asarray(b, dtype=np.float64) for b in obstacles.bounding_boxes())
        m = len(obstacles)
        if lo.shape != (m, 3) or hi.shape != (m, 3) or np.any(lo > hi):
            raise ValueError(
                f"context.obstacles: bounding_boxes() must return lo <= hi of shape ({m}, 3)"
            )
    return _Ctx(
        p=arr("p", (n, 3)),
        v=arr("v", (n, 3)),
        offsets=arr("offsets", (s, 3)),
        leader_p=arr("leader_p", (3,)),
        leader_v=arr("leader_v", (3,)),
        box_lo=lo,
        box_hi=hi,
        v_max=float(context.v_max_mps),
        a_max=float(context.a_max_mps2),
        d_min=float(context.d_min_m),
    )


# --------------------------------------------------------------------------- model


class _Rows:
    """Accumulates sparse constraint rows ``lb <= A x <= ub`` as COO triplets."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []
        self.lb: list[np.ndarray] = []
        self.ub: list[np.ndarray] = []
        self.n = 0

    def copy(self) -> _Rows:
        out = _Rows()
        out.rows, out.cols, out.vals = list(self.rows), list(self.cols), list(self.vals)
        out.lb, out.ub, out.n = list(self.lb), list(self.ub), self.n
        return out

    def dense(self, cols: np.ndarray, vals: Any, lb: Any, ub: Any) -> None:
        """Add one row per leading index of ``cols`` (R, K) with ``vals`` (R, K)."""
        cols = np.asarray(cols, dtype=np.int64)
        r, k = cols.shape
        vals = np.broadcast_to(np.asarray(vals, dtype=np.float64), (r, k))
        self.coo(np.repeat(np.arange(r), k), cols.ravel(), vals.ravel(), lb, ub, n_rows=r)

    def coo(self, row: np.ndarray, cols: np.ndarray, vals: Any, lb: Any, ub: Any, *, n_rows: int):
        """Add ``n_rows`` rows; triplet t sits in local row ``row[t]``."""
        if n_rows == 0:
            return
        cols = np.asarray(cols, dtype=np.int64)
        self.rows.append(self.n + np.asarray(row, dtype=np.int64))
        self.cols.append(cols)
        self.vals.append(np.broadcast_to(np.asarray(vals, dtype=np.float64), cols.shape).ravel())
        self.lb.append(np.broadcast_to(np.asarray(lb, dtype=np.float64), (n_rows,)).ravel())
        self.ub.append(np.broadcast_to(np.asarray(ub, dtype=np.float64), (n_rows,)).ravel())
        self.n += n_rows

    def matrix(self, n_vars: int) -> tuple[sp.csr_array, np.ndarray, np.ndarray]:
        a = sp.coo_array(
            (np.concatenate(self.vals), (np.concatenate(self.rows), np.concatenate(self.cols))),
            shape=(self.n, n_vars),
        ).tocsr()
        return a, np.concatenate(self.lb), np.concatenate(self.ub)


@dataclass(frozen=True)
class _Core:
    """Everything but the collision disjunctions; variables 0..n_cont-1."""

    rows: _Rows
    c: np.ndarray
    integrality: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    idx_p: np.ndarray
    idx_v: np.ndarray
    idx_u: np.ndarray
    idx_x: np.ndarray
    targets: np.ndarray
    p_lo: np.ndarray
    p_hi: np.ndarray
    offset: float


@dataclass(frozen=True)
class _Disjunctions:
    """Candidate "at least one face" disjunctions of one kind.

    Face f of disjunction d holds when, for every end e (one sample, or both
    ends of a segment), ``sum_t signs[d,f,e,t] * x[cols[d,f,e,t]] <= rhs[d,f,e]``.
    ``keep[d, f]``: the face is possible under the bounds (gets a binary);
    ``tight[d, f, e]``: smallest valid big-M; ``group[d]``: index into ``keys``
    ((vehicle, obstacle) or (vehicle, vehicle)), the unit of lazy activation.
    """

    kind: str
    cols: np.ndarray
    signs: np.ndarray
    rhs: np.ndarray
    tight: np.ndarray
    keep: np.ndarray
    group: np.ndarray
    keys: np.ndarray
    step: np.ndarray
    skipped: tuple[tuple[str, int, int], ...]

    def satisfied(self, x: np.ndarray) -> np.ndarray:
        """(D,) bool: some possible face holds at every end for the point ``x``."""
        lhs = np.einsum("dfet,dfet->dfe", self.signs, x[self.cols])
        return np.any(np.all(lhs <= self.rhs + 1e-9, axis=2) & self.keep, axis=1)

    def pairs_of(self, hit: np.ndarray) -> np.ndarray:
        """(D,) bool: every disjunction of the pairs that have a disjunction in ``hit``."""
        pair_hit = np.zeros(len(self.keys), dtype=bool)
        pair_hit[self.group[hit]] = True
        return pair_hit[self.group]

    def blocked(self) -> list[str]:
        """Messages for disjunctions no face can satisfy (programme infeasible)."""
        names = {"obstacle": "vehicle {} / obstacle box {}", "separation": "vehicles {} and {}"}
        return [
            f"{names[self.kind].format(*self.keys[self.group[d]])} at step {self.step[d]}"
            for d in np.nonzero(~np.any(self.keep, axis=1))[0]
        ]


def _polytope(sides: int, share: float) -> tuple[np.ndarray, float, np.ndarray]:
    """Unit-limit polytope: x-y face normals (F, 2), apothem, per-axis extents (3,)."""
    theta = 2 * np.pi * np.arange(sides) / sides
    normals = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    normals[np.abs(normals) < 1e-12] = 0.0  # exact zeros, not 6e-17 entries in the matrix
    r_xy = math.sqrt(1.0 - share**2)
    vertex = theta + np.pi / sides
    extent = np.array(
        [r_xy * np.max(np.abs(np.cos(vertex))), r_xy * np.max(np.abs(np.sin(vertex))), share]
    )
    return normals, r_xy * math.cos(np.pi / sides), extent


def _core(cost: np.ndarray, ctx: _Ctx, prm: MilpParams) -> _Core:
    n, s = cost.shape
    h, dt = prm.horizon_steps, prm.plan_dt_s
    normals, apothem, extent = _polytope(prm.speed_polygon_sides, prm.vertical_share)
    f = len(normals)

    # variable layout: p, v (H+1, N, 3); u, |u| (H, N, 3); x (N, S); e, e_v (N, 3);
    # "one" is fixed at 1 and carries the objective offset of mip_gap_offset
    sizes = {"p": (h + 1, n, 3), "v": (h + 1, n, 3), "u": (h, n, 3), "a": (h, n, 3),
             "x": (n, s), "e": (n, 3), "ev": (n, 3), "one": (1,)}  # fmt: skip
    idx, n_cont = {}, 0
    for key, shape in sizes.items():
        idx[key] = n_cont + np.arange(math.prod(shape)).reshape(shape)
        n_cont += math.prod(shape)
    idx_p, idx_v, idx_u, idx_a = idx["p"], idx["v"], idx["u"], idx["a"]
    idx_x, idx_e, idx_ev = idx["x"], idx["e"], idx["ev"]

    # gauge of v0 w.r.t. the v_max polytope and the relaxed speed-limit scale s_ik
    gauge = np.maximum(
        np.max(ctx.v[:, :2] @ normals.T, axis=1, initial=0.0) / (apothem * ctx.v_max),
        np.abs(ctx.v[:, 2]) / (prm.vertical_share * ctx.v_max),
    )
    k = np.arange(h + 1)[:, None]
    scale = np.maximum(1.0, gauge[None, :] - k * ctx.a_max * dt / ctx.v_max)  # (H+1, N)

    # implied per-axis bounds on v and p (exact consequences of the limits)
    v_ext, a_ext = ctx.v_max * extent, ctx.a_max * extent
    v_lo = np.maximum(-scale[..., None] * v_ext, ctx.v[None] - k[..., None] * a_ext * dt)
    v_hi = np.minimum(scale[..., None] * v_ext, ctx.v[None] + k[..., None] * a_ext * dt)
    v_lo[0] = v_hi[0] = ctx.v
    v_hi = np.maximum(v_hi, v_lo)
    zero = np.zeros((1, n, 3))
    p_lo = ctx.p + np.concatenate([zero, np.cumsum(0.5 * dt * (v_lo[:-1] + v_lo[1:]), axis=0)])
    p_hi = ctx.p + np.concatenate([zero, np.cumsum(0.5 * dt * (v_hi[:-1] + v_hi[1:]), axis=0)])

    lb, ub = np.zeros(n_cont), np.full(n_cont, np.inf)
    lb[idx_p], ub[idx_p] = p_lo, p_hi
    lb[idx_v], ub[idx_v] = v_lo, v_hi
    lb[idx_u], ub[idx_u] = -a_ext, a_ext
    ub[idx_a] = a_ext
    ub[idx_x] = 1.0
    if prm.terminal == "hard":
        ub[idx_e] = 0.0
    lb[idx["one"]] = ub[idx["one"]] = 1.0

    rows = _Rows()
    # double integrator, exact zero-order hold
    rows.dense(
        np.stack([idx_p[1:], idx_p[:-1], idx_v[:-1], idx_u], axis=-1).reshape(-1, 4),
        [1.0, -1.0, -dt, -0.5 * dt * dt],
        0.0,
        0.0,
    )
    rows.dense(
        np.stack([idx_v[1:], idx_v[:-1], idx_u], axis=-1).reshape(-1, 3), [1.0, -1.0, -dt], 0, 0
    )
    # x-y polygons of speed (k >= 1, scaled by s_ik) and acceleration; z is in the bounds
    vel_cols = np.broadcast_to(idx_v[1:, :, None, :2], (h, n, f, 2)).reshape(-1, 2)
    speed_ub = np.repeat(scale[1:, :, None] * apothem * ctx.v_max, f, axis=-1).ravel()
    rows.dense(vel_cols, np.tile(normals, (h * n, 1)), -np.inf, speed_ub)
    acc_cols = np.broadcast_to(idx_u[:, :, None, :2], (h, n, f, 2)).reshape(-1, 2)
    rows.dense(acc_cols, np.tile(normals, (h * n, 1)), -np.inf, apothem * ctx.a_max)
    # |u| >= u and |u| >= -u
    au = np.stack([idx_a, idx_u], axis=-1).reshape(-1, 2)
    rows.dense(au, [1.0, -1.0], 0.0, np.inf)
    rows.dense(au, [1.0, 1.0], 0.0, np.inf)
    # assignment: one slot per vehicle, at most one vehicle per slot
    rows.dense(idx_x, 1.0, 1.0, 1.0)
    rows.dense(idx_x.T, 1.0, -np.inf, 1.0)

    # terminal: |p_iH - sum_j x_ij T_j| <= e_i per axis (exact for one-hot x, no big-M)
    targets = ctx.leader_p + ctx.leader_v * (h * dt) + ctx.offsets
    x_rep = np.broadcast_to(idx_x[:, None, :], (n, 3, s))
    cols = np.concatenate([idx_p[h][..., None], x_rep, idx_e[..., None]], axis=-1)
    cols = cols.reshape(-1, s + 2)
    t_vals = np.broadcast_to(-targets.T[None], (n, 3, s)).reshape(-1, s)
    one = np.ones((n * 3, 1))
    rows.dense(cols, np.hstack([one, t_vals, -one]), -np.inf, 0.0)
    rows.dense(cols, np.hstack([one, t_vals, one]), 0.0, np.inf)
    ev_cols = np.stack([idx_v[h], idx_ev], axis=-1).reshape(-1, 2)
    v_target = np.tile(ctx.leader_v, n)
    rows.dense(ev_cols, [1.0, -1.0], -np.inf, v_target)
    rows.dense(ev_cols, [1.0, 1.0], v_target, np.inf)

    # valid cuts e_ia >= sum_j g_ija x_ij, g = distance of T_ja from the reachable interval
    # of p_iHa; without them the LP relaxation aims fractional x at averages of far slots
    gap = np.maximum(targets - p_hi[h][:, None], 0) + np.maximum(p_lo[h][:, None] - targets, 0)
    cut_cols = np.concatenate([idx_e[..., None], x_rep], axis=-1).reshape(-1, s + 1)
    rows.dense(cut_cols, np.hstack([one, -gap.transpose(0, 2, 1).reshape(-1, s)]), 0.0, np.inf)
    # the same along each polygon normal d (boxes miss diagonals): w = d.v obeys
    # w_k <= s_k apothem v_max and w_k <= w_0 + k apothem a_max dt, which bounds d.(p_H - p_0);
    # Hoelder: e_x + e_y >= |d.(T_j - p_iH)| / |d|_inf
    w0 = ctx.v[:, :2] @ normals.T  # (N, F)
    w_hi = np.minimum(
        scale[..., None] * apothem * ctx.v_max, w0 + k[..., None] * apothem * ctx.a_max * dt
    )
    w_hi[0] = w0
    reach = 0.5 * dt * (w_hi[:-1] + w_hi[1:]).sum(axis=0)  # (N, F)
    along = (targets[None, :, :2] - ctx.p[:, None, :2]) @ normals.T  # (N, S, F)
    gap_d = np.maximum(along - reach[:, None], 0) / np.max(np.abs(normals), axis=1)
    dir_cols = np.concatenate(
        [
            np.broadcast_to(idx_e[:, None, :2], (n, f, 2)),
            np.broadcast_to(idx_x[:, None, :], (n, f, s)),
        ],
        axis=-1,
    )
    dir_vals = np.concatenate([np.ones((n, f, 2)), -gap_d.transpose(0, 2, 1)], axis=-1)
    rows.dense(dir_cols.reshape(-1, s + 2), dir_vals.reshape(-1, s + 2), 0.0, np.inf)

    c = np.zeros(n_cont)
    c[idx_x] = prm.w_assign * cost
    c[idx_e] = prm.w_terminal
    c[idx_ev] = prm.w_terminal_velocity
    c[idx_a] = prm.w_effort
    offset = float(n) if prm.mip_gap_offset is None else prm.mip_gap_offset
    c[idx["one"]] = offset
    integrality = np.zeros(n_cont, dtype=np.uint8)
    integrality[idx_x] = 1
    return _Core(
        rows=rows,
        c=c,
        integrality=integrality,
        lb=lb,
        ub=ub,
        idx_p=idx_p,
        idx_v=idx_v,
        idx_u=idx_u,
        idx_x=idx_x,
        targets=targets,
        p_lo=p_lo,
        p_hi=p_hi,
        offset=offset,
    )


def _ends(h: int, segments: bool) -> np.ndarray:
    """(H, E) samples checked by disjunction k: point k+1, or segment (k, k+1)."""
    k = np.arange(h)
    return np.stack([k, k + 1], axis=1) if segments else (k + 1)[:, None]


def _candidates(core: _Core, ctx: _Ctx, prm: MilpParams) -> list[_Disjunctions]:
    segments = prm.collision_check == "segments"
    out = []
    if len(ctx.box_lo):
        margin = ctx.d_min if prm.obstacle_margin_m is None else prm.obstacle_margin_m
        out.append(_obstacle_candidates(core, ctx.box_lo - margin, ctx.box_hi + margin, segments))
    if prm.separation_pairs != "none" and core.idx_p.shape[1] > 1:
        sep = ctx.d_min if prm.separation_m is None else prm.separation_m
        out.append(
            _separation_candidates(
                core, sep, screen=prm.separation_pairs == "near", segments=segments
            )
        )
    return out


def _grouped(kind, cols, signs, rhs, tight, keep, key_a, key_b, step, skipped) -> _Disjunctions:
    keys, group = np.unique(np.stack([key_a, key_b], axis=1), axis=0, return_inverse=True)
    return _Disjunctions(
        kind=kind,
        cols=cols,
        signs=np.ascontiguousarray(signs),
        rhs=np.ascontiguousarray(rhs),
        tight=tight,
        keep=keep,
        group=group.ravel(),
        keys=keys.reshape(-1, 2),
        step=step,
        skipped=tuple(skipped),
    )


def _obstacle_candidates(
    core: _Core, lo: np.ndarray, hi: np.ndarray, segments: bool
) -> _Disjunctions:
    """Vehicle i keeps out of inflated box m (lo, hi (M, 3)) at each step."""
    idx_p, p_lo, p_hi = core.idx_p, core.p_lo, core.p_hi
    h = p_lo.shape[0] - 1
    p0 = p_lo[0]
    inside0 = np.all((p0[:, None] > lo) & (p0[:, None] < hi), axis=-1)  # (N, M)
    ends = _ends(h, segments)  # (H, E)
    plo, phi = p_lo[ends][:, :, :, None], p_hi[ends][:, :, :, None]  # (H, E, N, 1, 3)
    # faces: axis a low side (p_a <= lo_a), then high side (p_a >= hi_a); all ends must hold
    always = np.all(np.concatenate([phi <= lo, plo >= hi], axis=-1), axis=1)  # (H, N, M, 6)
    possible = np.all(np.concatenate([plo <= lo, phi >= hi], axis=-1), axis=1)
    kk, ii, mm = np.nonzero(~np.any(always, axis=-1) & ~inside0)
    kend = ends[kk]  # (D, E)
    e = kend.shape[1]
    axis = np.tile(np.arange(3), 2)
    cols = idx_p[kend, ii[:, None]][:, :, axis].transpose(0, 2, 1)[..., None]  # (D, 6, E, 1)
    signs = np.broadcast_to(np.repeat([1.0, -1.0], 3)[None, :, None, None], cols.shape)
    rhs = np.broadcast_to(np.concatenate([lo[mm], -hi[mm]], axis=-1)[:, :, None], (len(kk), 6, e))
    up, dn = p_hi[kend, ii[:, None]], p_lo[kend, ii[:, None]]  # (D, E, 3)
    tight = np.concatenate([up - lo[mm][:, None], hi[mm][:, None] - dn], axis=-1)
    skipped = [("obstacle", int(i), int(m)) for i, m in zip(*np.nonzero(inside0), strict=True)]
    return _grouped(
        "obstacle",
        cols,
        signs,
        rhs,
        tight.transpose(0, 2, 1),
        possible[kk, ii, mm],
        ii,
        mm,
        kk + 1,
        skipped,
    )


def _separation_candidates(
    core: _Core, sep: float, *, screen: bool, segments: bool
) -> _Disjunctions:
    """Vehicles i < l keep a max-axis distance >= sep at each step."""
    idx_p, p_lo, p_hi = core.idx_p, core.p_lo, core.p_hi
    h, n = p_lo.shape[0] - 1, p_lo.shape[1]
    ia, ib = np.triu_indices(n, 1)
    p0 = p_lo[0]
    close0 = np.max(np.abs(p0[ia] - p0[ib]), axis=-1) < sep  # (P,)
    ends = _ends(h, segments)  # (H, E)
    d_lo = p_lo[ends][:, :, ia] - p_hi[ends][:, :, ib]  # bounds of p_i - p_l: (H, E, P, 3)
    d_hi = p_hi[ends][:, :, ia] - p_lo[ends][:, :, ib]
    # faces: +a (D_a >= sep), then -a (D_a <= -sep); all ends must hold
    always = np.all(np.concatenate([d_lo >= sep, d_hi <= -sep], axis=-1), axis=1)  # (H, P, 6)
    possible = np.all(np.concatenate([d_hi >= sep, d_lo <= -sep], axis=-1), axis=1)
    need = ~close0 & ~np.any(always, axis=-1)
    if not screen:  # cross-check mode: every pair and step, every face a binary
        need = np.broadcast_to(~close0, need.shape)
        possible = possible | always
    kk, pp = np.nonzero(need)
    kend = ends[kk]  # (D, E)
    e = kend.shape[1]
    axis = np.tile(np.arange(3), 2)
    ci = idx_p[kend, ia[pp][:, None]][:, :, axis].transpose(0, 2, 1)  # (D, 6, E)
    cl = idx_p[kend, ib[pp][:, None]][:, :, axis].transpose(0, 2, 1)
    cols = np.stack([ci, cl], axis=-1)  # (D, 6, E, 2)
    # face +a: -(p_i - p_l)_a <= -sep;  face -a: (p_i - p_l)_a <= -sep
    sgn = np.repeat([-1.0, 1.0], 3)[:, None] * np.array([1.0, -1.0])  # (6, 2)
    signs = np.broadcast_to(sgn[None, :, None, :], cols.shape)
    rhs = np.full((len(kk), 6, e), -sep)
    dl = d_lo.transpose(0, 2, 1, 3)[kk, pp]  # (D, E, 3)
    dh = d_hi.transpose(0, 2, 1, 3)[kk, pp]
    tight = np.concatenate([sep - dl, sep + dh], axis=-1).transpose(0, 2, 1)  # (D, 6, E)
    skipped = [("separation", int(ia[q]), int(ib[q])) for q in np.nonzero(close0)[0]]
    return _grouped(
        "separation", cols, signs, rhs, tight, possible[kk, pp], ia[pp], ib[pp], kk + 1, skipped
    )


@dataclass(frozen=True)
class _Model:
    c: np.ndarray
    integrality: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    a: sp.csr_array
    row_lb: np.ndarray
    row_ub: np.ndarray
    n_binaries: int


def _assemble(
    core: _Core, cands: list[_Disjunctions], active: list[np.ndarray], big_m: float | None
) -> _Model:
    """Core plus the active disjunctions: ``... + M b <= rhs + M - eps``."""
    rows = core.rows.copy()
    n_cont = len(core.c)
    n_bin = 0
    for cand, act in zip(cands, active, strict=True):
        d_idx, f_idx = np.nonzero(cand.keep & act[:, None])
        if len(d_idx) == 0:
            continue
        b = n_cont + n_bin + np.arange(len(d_idx))
        n_bin += len(d_idx)
        tight = cand.tight[d_idx, f_idx]  # (B, E)
        # slightly loose M, tightened rhs: a binary at 1 - 1e-6 cannot open the face
        big = np.maximum(tight, 0.0) + 1e-3 if big_m is None else np.full_like(tight, big_m)
        eps = _INT_TOL * big + _ROW_TOL
        n_end, t = cand.cols.shape[2], cand.cols.shape[3] + 1
        face_cols = np.concatenate(
            [cand.cols[d_idx, f_idx], np.broadcast_to(b[:, None, None], (len(b), n_end, 1))],
            axis=-1,
        )
        face_vals = np.concatenate([cand.signs[d_idx, f_idx], big[..., None]], axis=-1)
        face_ub = cand.rhs[d_idx, f_idx] + big - eps
        rows.dense(face_cols.reshape(-1, t), face_vals.reshape(-1, t), -np.inf, face_ub.ravel())
        _, local = np.unique(d_idx, return_inverse=True)  # one "sum_f b >= 1" row per d
        rows.coo(local, b, 1.0, 1.0, np.inf, n_rows=int(local.max()) + 1)
    a, row_lb, row_ub = rows.matrix(n_cont + n_bin)
    return _Model(
        c=np.concatenate([core.c, np.zeros(n_bin)]),
        integrality=np.concatenate([core.integrality, np.ones(n_bin, dtype=np.uint8)]),
        lb=np.concatenate([core.lb, np.zeros(n_bin)]),
        ub=np.concatenate([core.ub, np.ones(n_bin)]),
        a=a,
        row_lb=row_lb,
        row_ub=row_ub,
        n_binaries=core.idx_x.size + n_bin,
    )


# --------------------------------------------------------------------------- solve


def _no_solution(core: _Core, status: Status, message: str, **fields_: Any) -> MilpPlan:
    """A MilpPlan without a solution; ``fields_`` override the defaults."""
    defaults: dict[str, Any] = {
        "slot_of": None,
        "p": None,
        "v": None,
        "u": None,
        "targets": core.targets,
        "terminal_error_m": None,
        "objective": math.nan,
        "mip_gap": math.nan,
        "solve_time_s": 0.0,
        "solver_status": -1,
        "solver_message": "not called",
        "n_variables": len(core.c),
        "n_binaries": core.idx_x.size,
        "n_constraints": core.rows.n,
        "n_candidate_binaries": core.idx_x.size,
        "n_nodes": 0,
        "rounds": 0,
        "skipped": (),
    }
    return MilpPlan(status=status, message=message, **{**defaults, **fields_})


def _solve(core: _Core, cands: list[_Disjunctions], prm: MilpParams) -> MilpPlan:
    skipped = tuple(s for cand in cands for s in cand.skipped)
    n_cand = core.idx_x.size + sum(int(cand.keep.sum()) for cand in cands)
    blocked = [msg for cand in cands for msg in cand.blocked()]
    if blocked:  # the bounds alone prove some disjunction unsatisfiable
        more = f" (+{len(blocked) - 3} more)" if len(blocked) > 3 else ""
        shown = "; ".join(blocked[:3]) + more
        return _no_solution(
            core,
            Status.INFEASIBLE,
            f"the MILP is infeasible: within its speed and acceleration limits no plan "
            f"keeps clear of {shown}",
            n_candidate_binaries=n_cand,
            skipped=skipped,
        )
    active = [np.full(len(c.group), not prm.lazy_collisions) for c in cands]
    options: dict[str, Any] = {"disp": False, "mip_rel_gap": prm.mip_rel_gap}
    if prm.node_limit is not None:
        options["node_limit"] = prm.node_limit
    t0 = time.perf_counter()
    rounds = nodes = 0
    while True:
        model = _assemble(core, cands, active, prm.big_m)
        size = {
            "n_variables": len(model.c),
            "n_binaries": model.n_binaries,
            "n_constraints": model.a.shape[0],
        }
        remaining = prm.time_limit_s - (time.perf_counter() - t0)
        if remaining <= 0.0:
            return _no_solution(
                core,
                Status.TIME_LIMIT,
                f"time limit ({prm.time_limit_s} s) spent after {rounds} lazy rounds "
                f"without a collision-free plan",
                n_candidate_binaries=n_cand,
                **size,
                solve_time_s=time.perf_counter() - t0,
                rounds=rounds,
                n_nodes=nodes,
                skipped=skipped,
            )
        rounds += 1
        try:
            with _native_stdout_silenced():
                res = milp(
                    model.c,
                    integrality=model.integrality,
                    bounds=Bounds(model.lb, model.ub),
                    constraints=LinearConstraint(model.a, model.row_lb, model.row_ub),
                    options={**options, "time_limit": remaining},
                )
        except (ValueError, RuntimeError, MemoryError) as exc:  # a solver failure is a status
            return _no_solution(
                core,
                Status.FAILED,
                f"HiGHS raised {type(exc).__name__}: {exc}",
                n_candidate_binaries=n_cand,
                solver_message=str(exc),
                **size,
                solve_time_s=time.perf_counter() - t0,
                rounds=rounds,
                skipped=skipped,
            )
        nodes += int(getattr(res, "mip_node_count", 0) or 0)
        solver = {
            "solve_time_s": time.perf_counter() - t0,
            "solver_status": int(res.status),
            "solver_message": str(res.message),
            "n_nodes": nodes,
            "rounds": rounds,
            "skipped": skipped,
        }
        if res.status == 0:
            status, message = Status.OK, ""
        elif res.status == 1:
            status = Status.TIME_LIMIT
            found = "with a solution" if res.x is not None else "without a feasible solution"
            message = (
                f"HiGHS stopped at the limit (time_limit_s={prm.time_limit_s}, "
                f"node_limit={prm.node_limit}) in round {rounds} {found}: {res.message}"
            )
        elif res.status == 2:
            status = Status.INFEASIBLE
            message = f"the MILP is infeasible (terminal={prm.terminal!r}): {res.message}"
        else:
            status, message = Status.FAILED, f"HiGHS status {res.status}: {res.message}"
        if res.x is None or status in (Status.INFEASIBLE, Status.FAILED):
            return _no_solution(
                core, status, message, n_candidate_binaries=n_cand, **size, **solver
            )
        x = res.x
        new = []
        for cand, act in zip(cands, active, strict=True):
            new.append(cand.pairs_of(~cand.satisfied(x) & ~act) & ~act)
        if not any(nw.any() for nw in new):
            break
        if time.perf_counter() - t0 >= prm.time_limit_s:
            n_new = sum(int(nw.sum()) for nw in new)
            return _no_solution(
                core,
                Status.TIME_LIMIT,
                f"time limit ({prm.time_limit_s} s) reached in lazy round {rounds}; its plan "
                f"still collides for {n_new} pairs not yet in the model",
                n_candidate_binaries=n_cand,
                **size,
                **solver,
            )
        active = [act | nw for act, nw in zip(active, new, strict=True)]
    # nearest permutation to the assignment block (integral up to HiGHS tolerances)
    slot_of = linear_sum_assignment(-x[core.idx_x])[1].astype(np.int64)
    p = x[core.idx_p]
    gap = getattr(res, "mip_gap", None)
    return MilpPlan(
        status=status,
        message=message,
        slot_of=slot_of,
        p=p,
        v=x[core.idx_v],
        u=x[core.idx_u],
        targets=core.targets,
        terminal_error_m=np.abs(p[-1] - core.targets[slot_of]).sum(axis=1),
        objective=float(res.fun) - core.offset,
        mip_gap=float(gap) if gap is not None else math.nan,
        n_candidate_binaries=n_cand,
        **size,
        **solver,
    )
