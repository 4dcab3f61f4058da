"""Options of the MILP baseline and validation of its inputs."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

_SEPARATION_PAIRS = ("near", "all", "none")
_TERMINAL = ("soft", "hard")
_COLLISION_CHECK = ("points", "segments")
_TRACK = ("plan", "slot")


@dataclass(frozen=True)
class MilpParams:
    """Options of the MILP baseline (validated on construction).

    horizon_steps : H, number of planning steps (>= 1).
    plan_dt_s : planning step [s] (> 0); independent of the control step.
    time_limit_s : wall-clock safety net of the solve loop [s] (> 0), shared
        by all lazy rounds; a plan it cuts has status TIME_LIMIT and is not
        machine-independent.  Not in the paper; our default 10 s: far above
        the measured solve times on two busy cores (paper-obstacles, 25 s at
        10 Hz: mean 0.47 s, p99 1.4 s, max 2.0 s; the N = 8 paper-like test
        problem 3.6 s), so it does not bind in normal runs (the former 2 s
        cut 1 of those 250 plans).
    mip_rel_gap : HiGHS relative optimality gap at which to stop (>= 0),
        relative to ``objective + mip_gap_offset``.
    mip_gap_offset : constant added to the objective (a variable fixed at 1)
        so that the relative gap does not vanish with the objective: a
        converged formation has cost and terminal error near 0, and HiGHS would
        otherwise have to prove micro-optimal detours.  None -> N (about 1 m of
        cost or terminal error per vehicle); not included in ``objective``.
    node_limit : HiGHS branch-and-bound node budget per round
        (``mip_max_nodes``), or None.  The default budget: it depends only on
        the model, so the same seed gives the same plans on every machine.
        Not in the paper; our default 1000: the paper scenarios need 1-2
        nodes per round (root cuts and heuristics close the gap), so the
        budget only stops pathological cases, deterministically.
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
    track : what the vehicles fly with the ``milp`` method: "plan" (the
        planned trajectory, interpolated at the current time, as a moving
        reference per vehicle; the paper's reading, docs/MODEL.md) or "slot"
        (only the assignment is used and Eq. 8 flies straight at the slots).
        Read by the controller, not by the solver.
    warm_start : start each solve from the previous assignment (a partial
        MIP start through highspy's ``setSolution``; HiGHS completes the
        continuous part and uses it as the first incumbent).  Not in the
        paper; our default True because the MILP baseline is meant to re-plan warm and under the
        node budget a start can only add an incumbent; measured
        (benchmarks/bench_milp_warm.py, two busy cores): on paper-obstacles,
        whose plans HiGHS closes at the root node, it costs 12 % (0.25 s vs
        0.23 s mean over 19 contexts, equal plans); on a hard 4-vehicle
        problem with node_limit=1 it let HiGHS prove the optimum in 3.2 s
        where the cold solve stopped on the budget after 6.2 s.
    """

    horizon_steps: int = 10
    plan_dt_s: float = 1.0
    time_limit_s: float = 10.0
    mip_rel_gap: float = 1e-3
    mip_gap_offset: float | None = None
    node_limit: int | None = 1000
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
    track: str = "plan"
    warm_start: bool = True

    def __post_init__(self) -> None:
        check_int("horizon_steps", self.horizon_steps, 1)
        check_int("speed_polygon_sides", self.speed_polygon_sides, 3)
        if self.node_limit is not None:
            check_int("node_limit", self.node_limit, 1)
        check_float("plan_dt_s", self.plan_dt_s, positive=True)
        check_float("time_limit_s", self.time_limit_s, positive=True)
        check_float("mip_rel_gap", self.mip_rel_gap)
        for name in ("w_assign", "w_terminal", "w_terminal_velocity", "w_effort"):
            check_float(name, getattr(self, name))
        for name in ("separation_m", "obstacle_margin_m", "mip_gap_offset"):
            if getattr(self, name) is not None:
                check_float(name, getattr(self, name))
        if self.big_m is not None:
            check_float("big_m", self.big_m, positive=True)
        if not isinstance(self.vertical_share, int | float) or not 0 < self.vertical_share < 1:
            raise ValueError(f"vertical_share: must be in (0, 1), got {self.vertical_share!r}")
        for name in ("lazy_collisions", "warm_start"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}: must be a bool, got {getattr(self, name)!r}")
        for name, allowed in (
            ("separation_pairs", _SEPARATION_PAIRS),
            ("collision_check", _COLLISION_CHECK),
            ("terminal", _TERMINAL),
            ("track", _TRACK),
        ):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name}: must be one of {allowed}, got {getattr(self, name)!r}")


def check_int(name: str, value: Any, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"{name}: must be an integer >= {minimum}, got {value!r}")


def check_float(name: str, value: Any, *, positive: bool = False) -> None:
    ok = isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)
    ok = ok and math.isfinite(value) and (value > 0 if positive else value >= 0)
    if not ok:
        rule = "> 0" if positive else ">= 0"
        raise ValueError(f"{name}: must be a finite number {rule}, got {value!r}")


@dataclass(frozen=True)
class Ctx:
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


def check_context(context: Any, shape: tuple[int, int]) -> Ctx:
    n, s = shape

    def arr(name: str, want: tuple[int, ...]) -> np.ndarray:
        a = np.asarray(getattr(context, name), dtype=np.float64)
        if a.shape != want or not np.all(np.isfinite(a)):
            raise ValueError(f"context.{name}: expected finite shape {want}, got {a.shape}")
        return a

    check_float("context.v_max_mps", context.v_max_mps, positive=True)
    check_float("context.a_max_mps2", context.a_max_mps2, positive=True)
    check_float("context.d_min_m", context.d_min_m)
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
    return Ctx(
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
