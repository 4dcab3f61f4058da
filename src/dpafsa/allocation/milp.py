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
* polyhedral speed and acceleration limits (see *Conservatism* below) on
  v_ik (k >= 1) and u_ik;
* binary x_ij: every vehicle takes exactly one slot, every slot at most one
  vehicle (N <= S);
* terminal formation: the target of vehicle i is ``sum_j x_ij T_j``, which is
  linear because x_i is a one-hot row, so ``|p_iH - sum_j x_ij T_j| <= e_i``
  (L1, per axis, slack e_i >= 0 penalised) is exactly the big-M constraint
  "x_ij = 1  =>  |p_iH - T_j| <= e_i" for integral x, needs no M and has a
  tighter LP relaxation.  ``terminal="hard"`` fixes e_i = 0.  The terminal
  velocity is pulled to the leader's velocity the same way (soft only);
* obstacles: each obstacle's axis-aligned bounding box inflated by
  ``obstacle_margin_m``; per vehicle, obstacle and step k >= 1 six face
  binaries, at least one face active, big-M per constraint;
* separation: per vehicle pair and step k >= 1, at least one of the six axis
  separations ``+-(p_i - p_l)_a >= separation_m`` (big-M);
* objective ``w_assign sum cost_ij x_ij + w_terminal sum e + w_terminal_velocity
  sum e_v + w_effort sum |u|`` (|u| through auxiliary variables).

Terminal targets are leader-relative
------------------------------------
The cost matrix (Eq. 4) is built around the dynamic virtual centre, but the
controller (Eq. 8) tracks the *leader*-relative slot of the assigned index,
so the trajectories are planned towards where those slots will be at the end
of the horizon: ``T_j = leader_p + leader_v H dt + offsets_j`` (constant
leader velocity over the horizon).

Keeping the programme small (all reductions are lossless)
---------------------------------------------------------
Per-axis bounds on p_ik and v_ik follow from the initial state and the
speed/acceleration limits.  A disjunction whose bounds already guarantee one
face for every feasible trajectory (the obstacle or the other vehicle is out
of reach at that step) gets no binaries, a face the bounds make impossible
gets no binary, and every big-M is the smallest value valid under the bounds.
``separation_pairs="all"`` switches the screening off for pairs (cross-check).

Conservatism (documented, deliberate)
-------------------------------------
* Speed and acceleration use the same polytope: a regular polygon with
  ``speed_polygon_sides`` sides in x-y whose vertices lie on a circle of
  radius ``sqrt(1 - vertical_share^2) * limit``, times a box
  ``|z| <= vertical_share * limit``.  Every vertex lies on the sphere of radius
  ``limit``, so the polytope is inside the Euclidean ball of Eq. 1 and every
  planned v, u is admissible for :class:`DoubleIntegrator`.  It loses the
  polygon's apothem factor ``cos(pi / sides)`` in x-y (7.6 % for 8 sides) and
  the split between horizontal and vertical motion.
* A current velocity outside the polytope (legal under the ball) would make
  the programme infeasible at step 1, so the speed limit is relaxed to the
  scaled polytope ``s_ik P`` with ``s_ik = max(1, g_i - k a_max dt / v_max)``,
  g_i the polytope gauge of v_i0: braking along the velocity ray reaches it,
  and after a few steps the nominal limit applies.
* Separation uses the L-infinity distance (max-axis), which under-estimates
  the Euclidean distance, so it is conservative; obstacles use bounding
  boxes, conservative for spheres and cylinders.
* Collision constraints act only at the sample times k dt (a straight segment
  between samples may clip a box corner), and not at k = 0 (the state is
  given).  A vehicle already inside an inflated box, or a pair already closer
  than the separation at k = 0, would make the programme infeasible whatever
  the allocation; those (vehicle, obstacle) and (vehicle, vehicle) pairs are
  left out and listed in ``MilpPlan.skipped`` (and the allocator's ``info``).

Failures are statuses, never silent
-----------------------------------
:func:`plan` returns a :class:`MilpPlan` whose status is OK, TIME_LIMIT (with
or without an incumbent), INFEASIBLE or FAILED.  :class:`MilpAllocator`
returns the plan's assignment for OK and TIME_LIMIT-with-incumbent, and
otherwise FALLBACK to ``previous`` (or the Hungarian assignment of the cost
matrix) with a message saying why.

Determinism: the model is built without randomness and HiGHS runs with its
fixed default seed, so equal inputs give equal results unless the wall-clock
``time_limit_s`` binds; ``node_limit`` is a machine-independent budget.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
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


@dataclass(frozen=True)
class MilpParams:
    """Options of the MILP baseline (validated on construction).

    horizon_steps : H, number of planning steps (>= 1).
    plan_dt_s : planning step [s] (> 0); independent of the control step.
    time_limit_s : HiGHS wall-clock limit [s] (> 0).
    mip_rel_gap : HiGHS relative optimality gap at which to stop (>= 0).
    node_limit : HiGHS branch-and-bound node budget, or None (no limit).
    big_m : constant big-M [m] for every disjunction, or None for the smallest
        valid value per constraint, derived from the reachable position bounds.
        A constant smaller than that cuts off feasible trajectories.
    separation_m : pairwise max-axis separation [m]; None -> ``context.d_min_m``.
    obstacle_margin_m : inflation of every obstacle bounding box [m];
        None -> ``context.d_min_m``.
    separation_pairs : "near" (pairs and steps within reach of each other get
        binaries; lossless), "all" (every pair and step), "none" (no
        separation constraints).
    speed_polygon_sides : sides of the x-y polygon of the speed and
        acceleration polytope (>= 3).
    vertical_share : z half-height of the polytope as a fraction of the limit,
        in (0, 1); the x-y circumradius is ``sqrt(1 - share^2)`` of the limit.
    terminal : "soft" (L1 slack, penalised) or "hard" (p_iH on the target).
    w_assign : weight of ``sum cost_ij x_ij`` [1/m of cost].
    w_terminal : weight of the L1 terminal position error [1/m].
    w_terminal_velocity : weight of the L1 terminal velocity error [s/m].
    w_effort : weight of ``sum_k sum_i |u_ik|_1`` [s^2/m].
    """

    horizon_steps: int = 10
    plan_dt_s: float = 1.0
    time_limit_s: float = 2.0
    mip_rel_gap: float = 1e-3
    node_limit: int | None = None
    big_m: float | None = None
    separation_m: float | None = None
    obstacle_margin_m: float | None = None
    separation_pairs: str = "near"
    speed_polygon_sides: int = 8
    vertical_share: float = 0.5
    terminal: str = "soft"
    collision_check: str = "points"
    w_assign: float = 1.0
    w_terminal: float = 1.0
    w_terminal_velocity: float = 0.1
    w_effort: float = 0.01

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
        for name in ("separation_m", "obstacle_margin_m"):
            if getattr(self, name) is not None:
                _check_float(name, getattr(self, name))
        if self.big_m is not None:
            _check_float("big_m", self.big_m, positive=True)
        if not (isinstance(self.vertical_share, int | float) and 0 < self.vertical_share < 1):
            raise ValueError(f"vertical_share: must be in (0, 1), got {self.vertical_share!r}")
        if self.separation_pairs not in _SEPARATION_PAIRS:
            raise ValueError(
                f"separation_pairs: must be one of {_SEPARATION_PAIRS}, "
                f"got {self.separation_pairs!r}"
            )
        if self.collision_check not in _COLLISION_CHECK:
            raise ValueError(
                f"collision_check: must be one of {_COLLISION_CHECK}, got {self.collision_check!r}"
            )
        if self.terminal not in _TERMINAL:
            raise ValueError(f"terminal: must be one of {_TERMINAL}, got {self.terminal!r}")


@dataclass(frozen=True)
class MilpPlan:
    """Result of one MILP solve.

    status : OK (optimal within ``mip_rel_gap``), TIME_LIMIT (time or node
        limit; ``slot_of`` is None when no incumbent was found), INFEASIBLE,
        or FAILED (solver error or unexpected solver status).
    message : why, for anything but OK.
    slot_of : (N,) int64 slot of each vehicle, or None without a solution.
    p, v : (H+1, N, 3) planned positions [m] and velocities [m/s], or None.
    u : (H, N, 3) planned accelerations [m/s^2], or None.
    targets : (S, 3) slot positions at the end of the horizon [m].
    terminal_error_m : (N,) L1 distance of p_iH from its slot's target, or None.
    objective : objective value of the returned solution (nan without one).
    mip_gap : HiGHS relative gap of the returned solution (nan without one).
    solve_time_s : wall-clock time of the HiGHS call [s].
    solver_status : :func:`scipy.optimize.milp` status code (-1: not called).
    solver_message : HiGHS message.
    n_variables, n_binaries, n_constraints : model size.
    n_nodes : branch-and-bound nodes explored.
    skipped : ``(kind, a, b)`` tuples of constraints left out because they
        are already violated at k = 0: ``("obstacle", vehicle, obstacle)`` or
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
    n_nodes: int
    skipped: tuple[tuple[str, int, int], ...] = field(default_factory=tuple)


def plan(
    cost: np.ndarray, context: AllocationContext, params: MilpParams | None = None
) -> MilpPlan:
    """Solve the joint allocation / trajectory MILP once.

    Parameters
    ----------
    cost : (N, S) float64, N <= S; assignment cost d_ij of Eq. 4 [m].
    context : vehicle states (N, 3), slot offsets (S, 3), leader state,
        obstacles (any object with ``bounding_boxes() -> (lo (M,3), hi (M,3))``
        and ``len()``, or None), ``v_max_mps``, ``a_max_mps2``, ``d_min_m``.
    params : :class:`MilpParams`; defaults if None.

    Returns
    -------
    MilpPlan
        Infeasibility, limits and solver errors are reported in ``status``.
    """
    params = MilpParams() if params is None else params
    cost, _ = check_cost(cost, None)
    ctx = _check_context(context, cost.shape)
    if cost.shape[0] == 0:
        h, targets = params.horizon_steps, ctx.leader_p + ctx.offsets
        targets = targets + ctx.leader_v * (h * params.plan_dt_s)
        return MilpPlan(
            status=Status.OK,
            message="",
            slot_of=np.zeros(0, dtype=np.int64),
            p=np.zeros((h + 1, 0, 3)),
            v=np.zeros((h + 1, 0, 3)),
            u=np.zeros((h, 0, 3)),
            targets=targets,
            terminal_error_m=np.zeros(0),
            objective=0.0,
            mip_gap=0.0,
            solve_time_s=0.0,
            solver_status=-1,
            solver_message="no vehicles: solver not called",
            n_variables=0,
            n_binaries=0,
            n_constraints=0,
            n_nodes=0,
        )
    return _solve(_build(cost, ctx, params), params)


@register_allocator("milp")
class MilpAllocator:
    """Receding-horizon MILP allocator (paper Sec. 4.1, ref. [18]).

    Keyword arguments are those of :class:`MilpParams`.  ``allocate`` needs an
    :class:`AllocationContext`; see the module docstring for the model.
    ``info`` of the returned :class:`Assignment` holds ``mip_gap``,
    ``solve_time_s``, ``solver_status``, ``solver_message``, ``plan_p``
    (H+1, N, 3), ``plan_v`` (H+1, N, 3), ``plan_u`` (H, N, 3) (None on
    fallback), ``targets`` (S, 3), ``terminal_error_m`` (N,), ``n_variables``,
    ``n_binaries``, ``n_constraints``, ``skipped`` and ``plan_status``.
    """

    name = "milp"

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

        Returns the plan's assignment when it is optimal (OK) or the incumbent
        at the time limit (TIME_LIMIT); otherwise FALLBACK to ``previous`` or,
        on the first call, to the Hungarian assignment of ``cost``.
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
    ok = isinstance(value, int | float | np.floating) and not isinstance(value, bool)
    ok = ok and math.isfinite(value) and (value > 0 if positive else value >= 0)
    if not ok:
        rule = "> 0" if positive else ">= 0"
        raise ValueError(f"{name}: must be a finite number {rule}, got {value!r}")


@dataclass(frozen=True)
class _Ctx:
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
    if context is None:
        raise ValueError("context: the MILP needs an AllocationContext; got None")
    n, s = shape

    def arr(name: str, want: tuple[int, ...]) -> np.ndarray:
        a = np.asarray(getattr(context, name), dtype=np.float64)
        if a.shape != want or not np.all(np.isfinite(a)):
            raise ValueError(f"context.{name}: expected finite shape {want}, got {a.shape}")
        return a

    v_max, a_max, d_min = context.v_max_mps, context.a_max_mps2, context.d_min_m
    _check_float("context.v_max_mps", v_max, positive=True)
    _check_float("context.a_max_mps2", a_max, positive=True)
    _check_float("context.d_min_m", d_min)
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
        v_max=float(v_max),
        a_max=float(a_max),
        d_min=float(d_min),
    )


# --------------------------------------------------------------------------- model


class _Rows:
    """Accumulates sparse constraint rows ``lb <= A x <= ub`` (COO triplets)."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []
        self.lb: list[np.ndarray] = []
        self.ub: list[np.ndarray] = []
        self.n = 0

    def dense(self, cols: np.ndarray, vals: Any, lb: Any, ub: Any) -> None:
        """Add one row per leading index of ``cols`` (R, K) with ``vals`` (R, K)."""
        cols = np.asarray(cols, dtype=np.int64)
        r, k = cols.shape
        vals = np.broadcast_to(np.asarray(vals, dtype=np.float64), (r, k))
        self.coo(np.repeat(np.arange(r), k), cols.ravel(), vals.ravel(), lb, ub)

    def coo(self, row: np.ndarray, cols: np.ndarray, vals: Any, lb: Any, ub: Any) -> None:
        """Add rows given by local row index ``row`` (0..R-1) of each triplet."""
        r = int(np.max(row)) + 1 if len(row) else 0
        if r == 0:
            return
        self.rows.append(self.n + np.asarray(row, dtype=np.int64))
        cols = np.asarray(cols, dtype=np.int64)
        self.cols.append(cols)
        self.vals.append(np.broadcast_to(np.asarray(vals, dtype=np.float64), cols.shape).ravel())
        self.lb.append(np.broadcast_to(np.asarray(lb, dtype=np.float64), (r,)))
        self.ub.append(np.broadcast_to(np.asarray(ub, dtype=np.float64), (r,)))
        self.n += r

    def matrix(self, n_vars: int) -> tuple[sp.csr_array, np.ndarray, np.ndarray]:
        a = sp.coo_array(
            (np.concatenate(self.vals), (np.concatenate(self.rows), np.concatenate(self.cols))),
            shape=(self.n, n_vars),
        ).tocsr()
        return a, np.concatenate(self.lb), np.concatenate(self.ub)


@dataclass(frozen=True)
class _Model:
    c: np.ndarray
    integrality: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    a: sp.csr_array
    row_lb: np.ndarray
    row_ub: np.ndarray
    idx_p: np.ndarray
    idx_v: np.ndarray
    idx_u: np.ndarray
    idx_x: np.ndarray
    targets: np.ndarray
    n_binaries: int
    skipped: tuple[tuple[str, int, int], ...]
    blocked: tuple[str, ...]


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


def _build(cost: np.ndarray, ctx: _Ctx, prm: MilpParams) -> _Model:
    n, s = cost.shape
    h, dt = prm.horizon_steps, prm.plan_dt_s
    normals, apothem, extent = _polytope(prm.speed_polygon_sides, prm.vertical_share)
    sep = ctx.d_min if prm.separation_m is None else prm.separation_m
    margin = ctx.d_min if prm.obstacle_margin_m is None else prm.obstacle_margin_m

    # variable layout: p, v (H+1, N, 3); u, |u| (H, N, 3); x (N, S); e, e_v (N, 3); binaries
    sizes = {"p": (h + 1, n, 3), "v": (h + 1, n, 3), "u": (h, n, 3), "a": (h, n, 3),
             "x": (n, s), "e": (n, 3), "ev": (n, 3)}  # fmt: skip
    idx, n_cont = {}, 0
    for key, shape in sizes.items():
        idx[key] = n_cont + np.arange(math.prod(shape)).reshape(shape)
        n_cont += math.prod(shape)
    idx_p, idx_v, idx_u, idx_a = idx["p"], idx["v"], idx["u"], idx["a"]
    idx_x, idx_e, idx_ev = idx["x"], idx["e"], idx["ev"]

    # speed gauge of v0 w.r.t. the v_max polytope, and the relaxed limit scale s_ik (doc above)
    gauge = np.maximum(
        np.max(ctx.v[:, :2] @ normals.T, axis=1) / (apothem * ctx.v_max),
        np.abs(ctx.v[:, 2]) / (prm.vertical_share * ctx.v_max),
    )
    k = np.arange(h + 1)[:, None]
    scale = np.maximum(1.0, gauge[None, :] - k * ctx.a_max * dt / ctx.v_max)  # (H+1, N)

    # implied per-axis bounds on v and p (exact consequences of the limits, used for big-M)
    v_ext, a_ext = ctx.v_max * extent, ctx.a_max * extent
    v_lo = np.maximum(-scale[..., None] * v_ext, ctx.v[None] - k[..., None] * a_ext * dt)
    v_hi = np.minimum(scale[..., None] * v_ext, ctx.v[None] + k[..., None] * a_ext * dt)
    v_lo[0] = v_hi[0] = ctx.v
    v_hi = np.maximum(v_hi, v_lo)
    step_lo, step_hi = 0.5 * dt * (v_lo[:-1] + v_lo[1:]), 0.5 * dt * (v_hi[:-1] + v_hi[1:])
    p_lo = ctx.p[None] + np.concatenate([np.zeros((1, n, 3)), np.cumsum(step_lo, axis=0)])
    p_hi = ctx.p[None] + np.concatenate([np.zeros((1, n, 3)), np.cumsum(step_hi, axis=0)])

    lb = np.zeros(n_cont)
    ub = np.full(n_cont, np.inf)
    lb[idx_p], ub[idx_p] = p_lo, p_hi
    lb[idx_v], ub[idx_v] = v_lo, v_hi
    lb[idx_u], ub[idx_u] = -a_ext, a_ext
    ub[idx_a] = a_ext
    ub[idx_x] = 1.0
    if prm.terminal == "hard":
        ub[idx_e] = 0.0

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
    # x-y polygon of speed (k >= 1, limit scaled by s_ik) and acceleration
    f = len(normals)
    vel_cols = np.broadcast_to(idx_v[1:, :, None, :2], (h, n, f, 2)).reshape(-1, 2)
    rows.dense(
        vel_cols,
        np.tile(normals, (h * n, 1)),
        -np.inf,
        (scale[1:, :, None] * apothem * ctx.v_max).repeat(f, axis=-1).ravel(),
    )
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
    cols = np.concatenate(
        [idx_p[h][..., None], np.broadcast_to(idx_x[:, None, :], (n, 3, s)), idx_e[..., None]],
        axis=-1,
    ).reshape(-1, s + 2)
    t_vals = np.broadcast_to(-targets.T[None], (n, 3, s)).reshape(-1, s)
    one = np.ones((n * 3, 1))
    rows.dense(cols, np.hstack([one, t_vals, -one]), -np.inf, 0.0)
    rows.dense(cols, np.hstack([one, t_vals, one]), 0.0, np.inf)
    # valid cut e_ia >= sum_j gap_ija x_ij, gap = distance of T_ja from the reachable
    # interval of p_iHa: without it the LP relaxation aims fractional x at slot averages
    gap = np.maximum(targets[None] - p_hi[h][:, None], 0) + np.maximum(
        p_lo[h][:, None] - targets[None], 0
    )  # (N, S, 3)
    cut_cols = np.concatenate(
        [idx_e[..., None], np.broadcast_to(idx_x[:, None, :], (n, 3, s))], axis=-1
    ).reshape(-1, s + 1)
    cut_vals = np.hstack([one, -gap.transpose(0, 2, 1).reshape(-1, s)])
    rows.dense(cut_cols, cut_vals, 0.0, np.inf)
    # same along each polygon normal d (the box misses diagonals): w = d.v obeys
    # w_k <= s_k apothem v_max and w_k - w_0 <= k apothem a_max dt, so d.(p_H - p_0) <= reach;
    # Hoelder gives e_x + e_y >= d.(T_j - p_iH) / |d|_inf
    w0 = ctx.v[:, :2] @ normals.T  # (N, F)
    w_hi = np.minimum(
        scale[..., None] * apothem * ctx.v_max, w0[None] + k[..., None] * apothem * ctx.a_max * dt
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
    ).reshape(-1, s + 2)
    dir_vals = np.concatenate([np.ones((n, f, 2)), -gap_d.transpose(0, 2, 1)], axis=-1).reshape(
        -1, s + 2
    )
    rows.dense(dir_cols, dir_vals, 0.0, np.inf)
    ev_cols = np.stack([idx_v[h], idx_ev], axis=-1).reshape(-1, 2)
    v_target = np.tile(ctx.leader_v, n)
    rows.dense(ev_cols, [1.0, -1.0], -np.inf, v_target)
    rows.dense(ev_cols, [1.0, 1.0], v_target, np.inf)

    binaries = _Binaries(n_cont, prm.big_m)
    skipped: list[tuple[str, int, int]] = []
    blocked: list[str] = []  # disjunctions the reachable bounds already prove unsatisfiable
    if len(ctx.box_lo):
        sk, why = _obstacle_disjunctions(
            rows, binaries, idx_p, p_lo, p_hi, ctx, margin, prm.collision_check == "segments"
        )
        skipped, blocked = skipped + sk, blocked + why
    if prm.separation_pairs != "none" and n > 1:
        sk, why = _separation_disjunctions(
            rows,
            binaries,
            idx_p,
            p_lo,
            p_hi,
            sep,
            screen=prm.separation_pairs == "near",
            segments=prm.collision_check == "segments",
        )
        skipped, blocked = skipped + sk, blocked + why

    n_vars = n_cont + binaries.count
    c = np.zeros(n_vars)
    c[idx_x] = prm.w_assign * cost
    c[idx_e] = prm.w_terminal
    c[idx_ev] = prm.w_terminal_velocity
    c[idx_a] = prm.w_effort
    integrality = np.zeros(n_vars, dtype=np.uint8)
    integrality[idx_x] = 1
    integrality[n_cont:] = 1
    lb = np.concatenate([lb, np.zeros(binaries.count)])
    ub = np.concatenate([ub, np.ones(binaries.count)])
    a, row_lb, row_ub = rows.matrix(n_vars)
    return _Model(
        c=c,
        integrality=integrality,
        lb=lb,
        ub=ub,
        a=a,
        row_lb=row_lb,
        row_ub=row_ub,
        idx_p=idx_p,
        idx_v=idx_v,
        idx_u=idx_u,
        idx_x=idx_x,
        targets=targets,
        n_binaries=n * s + binaries.count,
        skipped=tuple(skipped),
        blocked=tuple(blocked),
    )


class _Binaries:
    """Allocates disjunction binaries after the continuous variables."""

    def __init__(self, first: int, big_m: float | None) -> None:
        self.first, self.count, self.big_m = first, 0, big_m

    def take(self, k: int) -> np.ndarray:
        out = self.first + self.count + np.arange(k)
        self.count += k
        return out

    def m(self, tight: np.ndarray) -> np.ndarray:
        return np.maximum(tight, 0.0) if self.big_m is None else np.full_like(tight, self.big_m)


def _add_disjunctions(
    rows: _Rows,
    binaries: _Binaries,
    cols: np.ndarray,
    signs: np.ndarray,
    rhs: np.ndarray,
    tight_m: np.ndarray,
    keep: np.ndarray,
) -> np.ndarray:
    """Add "at least one face" disjunctions; return those with no possible face.

    Face f of disjunction d holds when, for every end e (one sample, or both ends
    of a segment), ``sum_t signs[d, f, e, t] * x[cols[d, f, e, t]] <= rhs[d, f, e]``.
    Where ``keep[d, f]`` the face gets one binary b shared by its ends
    (``... + M b <= rhs + M``), and ``sum_f b >= 1``.
    """
    d_idx, f_idx = np.nonzero(keep)  # row-major: faces of one disjunction are contiguous
    if len(d_idx):
        b = binaries.take(len(d_idx))
        n_end = cols.shape[2]
        big = binaries.m(tight_m[d_idx, f_idx])  # (B, E)
        face_cols = np.concatenate(
            [cols[d_idx, f_idx], np.broadcast_to(b[:, None, None], (len(b), n_end, 1))], axis=-1
        )
        face_vals = np.concatenate([signs[d_idx, f_idx], big[..., None]], axis=-1)
        t = face_cols.shape[-1]
        rows.dense(
            face_cols.reshape(-1, t),
            face_vals.reshape(-1, t),
            -np.inf,
            (rhs[d_idx, f_idx] + big).ravel(),
        )
        _, local = np.unique(d_idx, return_inverse=True)
        rows.coo(local, b, 1.0, 1.0, np.inf)
    return np.nonzero(~np.any(keep, axis=1))[0]


def _ends(k_first: np.ndarray, segments: bool) -> np.ndarray:
    """Sample indices checked by each collision disjunction: (D, 1) points or (D, 2) segments."""
    return np.stack([k_first, k_first + 1], axis=1) if segments else (k_first + 1)[:, None]


def _obstacle_disjunctions(
    rows: _Rows,
    binaries: _Binaries,
    idx_p: np.ndarray,
    p_lo: np.ndarray,
    p_hi: np.ndarray,
    ctx: _Ctx,
    margin: float,
    segments: bool,
) -> tuple[list[tuple[str, int, int]], list[str]]:
    lo, hi = ctx.box_lo - margin, ctx.box_hi + margin  # (M, 3)
    inside0 = np.all((ctx.p[:, None] > lo[None]) & (ctx.p[:, None] < hi[None]), axis=-1)  # (N, M)
    h = p_lo.shape[0] - 1
    # one disjunction per (k, i, m); ends: sample k+1, or samples k and k+1 (segment)
    ends = _ends(np.arange(h), segments)  # (H, E)
    plo, phi = p_lo[ends][:, :, :, None, :], p_hi[ends][:, :, :, None, :]  # (H, E, N, 1, 3)
    # faces: axis a low side (p_a <= lo_a), then high side (p_a >= hi_a); all ends must hold
    always = np.all(np.concatenate([phi <= lo, plo >= hi], axis=-1), axis=1)  # (H, N, M, 6)
    possible = np.all(np.concatenate([plo <= lo, phi >= hi], axis=-1), axis=1)
    need = ~np.any(always, axis=-1) & ~inside0[None]
    kk, ii, mm = np.nonzero(need)
    kend = ends[kk]  # (D, E)
    axis = np.tile(np.arange(3), 2)
    cols = idx_p[kend, ii[:, None]][:, None, :, :].repeat(6, axis=1)  # (D, 6, E, 3)
    cols = np.take_along_axis(cols, axis[None, :, None, None], axis=-1)  # (D, 6, E, 1)
    e = kend.shape[1]
    signs = np.broadcast_to(np.repeat([1.0, -1.0], 3)[None, :, None, None], (len(kk), 6, e, 1))
    rhs = np.broadcast_to(np.concatenate([lo[mm], -hi[mm]], axis=-1)[:, :, None], (len(kk), 6, e))
    up, dn = p_hi[kend, ii[:, None]], p_lo[kend, ii[:, None]]  # (D, E, 3)
    tight = np.concatenate([up - lo[mm][:, None], hi[mm][:, None] - dn], axis=-1).transpose(
        0, 2, 1
    )  # (D, 6, E)
    blocked = _add_disjunctions(rows, binaries, cols, signs, rhs, tight, possible[kk, ii, mm])
    skipped = [("obstacle", int(i), int(m)) for i, m in zip(*np.nonzero(inside0), strict=True)]
    what = "segment" if segments else "step"
    why = [
        f"vehicle {ii[d]} cannot stay out of inflated obstacle box {mm[d]} at {what} {kk[d] + 1}"
        for d in blocked
    ]
    return skipped, why


def _separation_disjunctions(
    rows: _Rows,
    binaries: _Binaries,
    idx_p: np.ndarray,
    p_lo: np.ndarray,
    p_hi: np.ndarray,
    sep: float,
    *,
    screen: bool,
    segments: bool,
) -> tuple[list[tuple[str, int, int]], list[str]]:
    h, n = p_lo.shape[0] - 1, p_lo.shape[1]
    ia, ib = np.triu_indices(n, 1)
    p0 = p_lo[0]
    close0 = np.max(np.abs(p0[ia] - p0[ib]), axis=-1) < sep  # (P,)
    ends = _ends(np.arange(h), segments)  # (H, E)
    # bounds of D = p_i - p_l per (k, end, pair, axis)
    d_lo = p_lo[ends][:, :, ia] - p_hi[ends][:, :, ib]
    d_hi = p_hi[ends][:, :, ia] - p_lo[ends][:, :, ib]
    # faces: +a (D_a >= sep), then -a (D_a <= -sep); all ends must hold
    always = np.all(np.concatenate([d_lo >= sep, d_hi <= -sep], axis=-1), axis=1)  # (H, P, 6)
    possible = np.all(np.concatenate([d_hi >= sep, d_lo <= -sep], axis=-1), axis=1)
    need = ~close0[None] & ~np.any(always, axis=-1)
    if not screen:  # cross-check mode: every pair and step, every face a binary
        need = np.broadcast_to(~close0[None], need.shape)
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
    signs = np.broadcast_to(sgn[None, :, None, :], (len(kk), 6, e, 2))
    rhs = np.full((len(kk), 6, e), -sep)
    dl = d_lo.transpose(0, 2, 1, 3)[kk, pp]  # (D, E, 3)
    dh = d_hi.transpose(0, 2, 1, 3)[kk, pp]
    tight = np.concatenate([sep - dl, sep + dh], axis=-1).transpose(0, 2, 1)  # (D, 6, E)
    blocked = _add_disjunctions(rows, binaries, cols, signs, rhs, tight, possible[kk, pp])
    skipped = [("separation", int(ia[q]), int(ib[q])) for q in np.nonzero(close0)[0]]
    what = "segment" if segments else "step"
    why = [
        f"vehicles {ia[pp[d]]} and {ib[pp[d]]} cannot keep {sep} m apart at {what} {kk[d] + 1}"
        for d in blocked
    ]
    return skipped, why


# --------------------------------------------------------------------------- solve


def _solve(model: _Model, prm: MilpParams) -> MilpPlan:
    size = {
        "targets": model.targets,
        "n_variables": len(model.c),
        "n_binaries": model.n_binaries,
        "n_constraints": model.a.shape[0],
        "skipped": model.skipped,
    }
    no_solution = {"slot_of": None, "p": None, "v": None, "u": None, "terminal_error_m": None,
                   "objective": math.nan, "mip_gap": math.nan}  # fmt: skip
    if model.blocked:
        shown = "; ".join(model.blocked[:3]) + (" ..." if len(model.blocked) > 3 else "")
        return MilpPlan(
            status=Status.INFEASIBLE,
            message=f"the MILP is infeasible before solving (reachable bounds): {shown}",
            solve_time_s=0.0,
            solver_status=-1,
            solver_message="not called",
            n_nodes=0,
            **no_solution,
            **size,
        )
    options: dict[str, Any] = {
        "disp": False,
        "time_limit": prm.time_limit_s,
        "mip_rel_gap": prm.mip_rel_gap,
    }
    if prm.node_limit is not None:
        options["node_limit"] = prm.node_limit
    t0 = time.perf_counter()
    try:
        res = milp(
            model.c,
            integrality=model.integrality,
            bounds=Bounds(model.lb, model.ub),
            constraints=LinearConstraint(model.a, model.row_lb, model.row_ub),
            options=options,
        )
    except (ValueError, RuntimeError, MemoryError) as exc:  # a solver failure is a status
        return MilpPlan(
            status=Status.FAILED,
            message=f"HiGHS raised {type(exc).__name__}: {exc}",
            solve_time_s=time.perf_counter() - t0,
            solver_status=-1,
            solver_message=str(exc),
            n_nodes=0,
            **no_solution,
            **size,
        )
    nodes = getattr(res, "mip_node_count", None)
    solver = {
        "solve_time_s": time.perf_counter() - t0,
        "solver_status": int(res.status),
        "solver_message": str(res.message),
        "n_nodes": int(nodes) if nodes is not None else 0,
    }
    if res.status == 0:
        status, message = Status.OK, ""
    elif res.status == 1:
        status = Status.TIME_LIMIT
        found = "with an incumbent" if res.x is not None else "without a feasible solution"
        message = (
            f"HiGHS stopped at the time/node limit (time_limit_s={prm.time_limit_s}, "
            f"node_limit={prm.node_limit}) {found}: {res.message}"
        )
    elif res.status == 2:
        status = Status.INFEASIBLE
        message = f"the MILP is infeasible (terminal={prm.terminal!r}): {res.message}"
    else:
        status, message = Status.FAILED, f"HiGHS status {res.status}: {res.message}"
    if res.x is None or status in (Status.INFEASIBLE, Status.FAILED):
        return MilpPlan(status=status, message=message, **no_solution, **solver, **size)
    x = res.x
    # nearest permutation to the assignment block (integral up to HiGHS tolerances)
    slot_of = linear_sum_assignment(-x[model.idx_x])[1].astype(np.int64)
    p = x[model.idx_p]
    gap = getattr(res, "mip_gap", None)
    return MilpPlan(
        status=status,
        message=message,
        slot_of=slot_of,
        p=p,
        v=x[model.idx_v],
        u=x[model.idx_u],
        terminal_error_m=np.abs(p[-1] - model.targets[slot_of]).sum(axis=1),
        objective=float(res.fun),
        mip_gap=float(gap) if gap is not None else math.nan,
        **solver,
        **size,
    )
