"""Tests of the receding-horizon MILP baseline (dpafsa.allocation.milp).

Oracles: the Hungarian algorithm on the same cost when trajectories are
unconstrained; geometric checks of the returned plan (separation, obstacle
boxes, recomputed dynamics and limits); the full (non-lazy) programme.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from dpafsa.allocation.milp import MilpAllocator, MilpParams, plan
from dpafsa.allocation.registry import assignment_cost, make_allocator
from dpafsa.fields import ObstacleSet
from dpafsa.types import AllocationContext, Status


class FakeBoxes:
    """Minimal obstacle protocol the MILP needs: ``bounding_boxes()`` and ``len()``."""

    def __init__(self, boxes):
        self.lo = np.array([b[0] for b in boxes], dtype=float).reshape(-1, 3)
        self.hi = np.array([b[1] for b in boxes], dtype=float).reshape(-1, 3)

    def bounding_boxes(self):
        return self.lo.copy(), self.hi.copy()

    def __len__(self):
        return len(self.lo)


def make_boxes(kind, boxes):
    if kind == "fake":
        return FakeBoxes(boxes)
    return ObstacleSet.from_lists(boxes=[(np.array(lo), np.array(hi)) for lo, hi in boxes])


def context(
    p,
    offsets,
    *,
    v=None,
    obstacles=None,
    v_max=5.0,
    a_max=2.0,
    d_min=1.0,
    leader_p=(0.0, 0.0, 0.0),
    leader_v=(0.0, 0.0, 0.0),
):
    p = np.asarray(p, dtype=float)
    offsets = np.asarray(offsets, dtype=float)
    return AllocationContext(
        t_s=0.0,
        p=p,
        v=np.zeros_like(p) if v is None else np.asarray(v, dtype=float),
        desired=offsets + (p.mean(axis=0) if len(p) else 0.0),
        offsets=offsets,
        leader_p=np.asarray(leader_p, dtype=float),
        leader_v=np.asarray(leader_v, dtype=float),
        obstacles=obstacles,
        v_max_mps=v_max,
        a_max_mps2=a_max,
        dt_s=0.05,
        d_min_m=d_min,
        r_o_m=0.06,
    )


def assert_valid(assignment, cost):
    n, s = cost.shape
    slot_of = assignment.slot_of
    assert slot_of.shape == (n,) and slot_of.dtype == np.int64
    assert len(np.unique(slot_of)) == n and slot_of.min() >= 0 and slot_of.max() < s
    assert assignment.cost == pytest.approx(assignment_cost(cost, slot_of), abs=1e-12)


# --- crossing scenario: A and B swap along the x axis, C flies through a box -----------------
# v_max = 2 m/s, dt = 2 s: a sample moves at most 0.8 * 2 * 2 = 3.2 m per axis, so a straight
# flight must put a sample inside C's inflated box (6 m wide) and bring A and B within the
# 4 m separation (their difference moves <= 6.4 m per step across an 8 m wide band).
CROSS_P = [(-10.0, 0.0, 0.0), (10.0, 0.0, 0.0), (-10.0, 8.0, 0.0)]
CROSS_SLOTS = [(10.0, 0.0, 0.0), (-10.0, 0.0, 0.0), (10.0, 8.0, 0.0)]
CROSS_BOX = [((-2.0, 6.0, -2.0), (2.0, 10.0, 2.0))]
CROSS_COST = 100.0 * (1.0 - np.eye(3))  # pins the assignment to the identity
CROSS_PARAMS = dict(
    horizon_steps=10, plan_dt_s=2.0, separation_m=4.0, obstacle_margin_m=1.0, time_limit_s=20.0
)


def cross_context(obstacles):
    return context(CROSS_P, CROSS_SLOTS, obstacles=obstacles, v_max=2.0, a_max=1.0)


def inside_boxes(p, lo, hi, tol=1e-6):
    """(..., M) bool: p (..., 3) strictly inside a box by more than tol on every axis."""
    return np.all((p[..., None, :] > lo + tol) & (p[..., None, :] < hi - tol), axis=-1)


def min_linf_separation(p):
    ia, ib = np.triu_indices(p.shape[1], 1)
    return np.max(np.abs(p[:, ia] - p[:, ib]), axis=-1)  # (T, P)


@pytest.mark.parametrize("seed", range(10))
def test_matches_hungarian_without_trajectory_constraints(seed):
    # No obstacles, no separation, limits so large that every slot is reachable within the
    # horizon: every assignment then has zero terminal error, and with the regularisers
    # (effort, terminal velocity) weighted 0 the objective is exactly sum cost_ij x_ij, the
    # linear assignment problem; mip_rel_gap=0 asks HiGHS to prove optimality.
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 7))
    s = n + int(rng.integers(0, 3))
    p = rng.uniform(-30, 30, (n, 3))
    offsets = rng.uniform(-30, 30, (s, 3))
    cost = rng.uniform(0, 50, (n, s))
    ctx = context(p, offsets, v=rng.normal(0, 1, (n, 3)), v_max=100.0, a_max=100.0)
    alloc = MilpAllocator(
        separation_pairs="none", w_effort=0.0, w_terminal_velocity=0.0, mip_rel_gap=0.0
    )
    out = alloc.allocate(cost, None, rng=rng, context=ctx)
    assert out.status == Status.OK, out.message
    assert_valid(out, cost)
    np.testing.assert_allclose(out.info["terminal_error_m"], 0.0, atol=1e-6)
    rows, cols = linear_sum_assignment(cost)
    assert out.cost == pytest.approx(cost[rows, cols].sum(), rel=1e-9)
    np.testing.assert_array_equal(out.slot_of, cols)  # continuous random costs: unique optimum


@pytest.mark.parametrize("kind", ["fake", "obstacle-set"])
def test_plan_keeps_separation_and_avoids_boxes(kind):
    obstacles = make_boxes(kind, CROSS_BOX)
    ctx = cross_context(obstacles)
    result = plan(CROSS_COST, ctx, MilpParams(**CROSS_PARAMS))
    assert result.status == Status.OK, result.message
    np.testing.assert_array_equal(result.slot_of, [0, 1, 2])
    lo, hi = obstacles.bounding_boxes()
    assert np.all(min_linf_separation(result.p) >= 4.0 - 1e-6)
    assert not inside_boxes(result.p, lo - 1.0, hi + 1.0).any()
    assert result.n_binaries > CROSS_COST.size  # some disjunctions were needed
    # the same programme without the collision terms flies straight and violates both
    free = plan(
        CROSS_COST,
        context(CROSS_P, CROSS_SLOTS, v_max=2.0, a_max=1.0),
        MilpParams(**{**CROSS_PARAMS, "separation_pairs": "none"}),
    )
    assert free.status == Status.OK
    assert min_linf_separation(free.p)[:, 0].min() < 4.0  # pair (A, B)
    assert inside_boxes(free.p[:, 2], lo - 1.0, hi + 1.0).any()
    assert result.objective > free.objective


@pytest.mark.parametrize(
    "overrides",
    [{"lazy_collisions": False}, {"lazy_collisions": False, "separation_pairs": "all"}],
)
def test_lazy_constraints_reach_the_full_optimum(overrides):
    # Vehicle 0 prefers slot 0 (cost 1 < 1.5), but a 60 m wide wall hides it: going round
    # is impossible within the horizon, so with the wall the terminal error moves it to
    # slot 1.  Lazy and full programmes must agree on that and on the objective (each is
    # within mip_rel_gap of the optimum, relative to objective + offset, offset = N = 2).
    p = [(0.0, 0.0, 0.0), (-10.0, -10.0, 0.0)]
    offsets = [(20.0, 0.0, 0.0), (0.0, 15.0, 0.0), (-10.0, -15.0, 0.0)]
    cost = np.array([[1.0, 1.5, 50.0], [50.0, 50.0, 0.0]])
    wall = FakeBoxes([((8.0, -30.0, -30.0), (10.0, 30.0, 30.0))])
    params = dict(v_max=3.0, a_max=2.0)
    free = plan(cost, context(p, offsets, **params))
    assert free.status == Status.OK
    np.testing.assert_array_equal(free.slot_of, [0, 2])
    ctx = context(p, offsets, obstacles=wall, **params)
    gap = 1e-4
    lazy = plan(cost, ctx, MilpParams(mip_rel_gap=gap, time_limit_s=30.0))
    full = plan(cost, ctx, MilpParams(mip_rel_gap=gap, time_limit_s=30.0, **overrides))
    assert lazy.status == full.status == Status.OK
    np.testing.assert_array_equal(lazy.slot_of, [1, 2])
    np.testing.assert_array_equal(full.slot_of, [1, 2])
    assert lazy.objective == pytest.approx(full.objective, abs=2 * gap * (full.objective + 2))
    assert full.n_binaries == full.n_candidate_binaries
    assert lazy.n_binaries < full.n_binaries and lazy.rounds >= 2 and full.rounds == 1


@pytest.mark.parametrize("collision_check", ["points", "segments"])
def test_plan_obeys_dynamics_and_limits(collision_check):
    v_max, a_max, dt = 4.0, 2.0, 1.0
    p = [(0.0, 0.0, 0.0), (3.0, 0.0, 0.0), (0.0, 3.0, 1.0)]
    # vehicle 0 starts at full 3-D speed along the diagonal, outside the inscribed polytope
    v = [v_max * np.ones(3) / np.sqrt(3), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0)]
    offsets = [(12.0, 4.0, 0.0), (12.0, -4.0, 0.0), (14.0, 0.0, 2.0), (-4.0, 0.0, 0.0)]
    obstacles = FakeBoxes([((6.0, -2.0, -3.0), (9.0, 2.0, 3.0))])
    ctx = context(
        p, offsets, v=v, obstacles=obstacles, v_max=v_max, a_max=a_max, leader_v=(0.5, 0.0, 0.0)
    )
    params = MilpParams(
        horizon_steps=8, plan_dt_s=dt, collision_check=collision_check, time_limit_s=20.0
    )
    rng = np.random.default_rng(3)
    r = plan(rng.uniform(0, 10, (3, 4)), ctx, params)
    assert r.status == Status.OK, r.message
    assert r.p.shape == (9, 3, 3) and r.v.shape == (9, 3, 3) and r.u.shape == (8, 3, 3)
    np.testing.assert_allclose(r.p[0], ctx.p, atol=1e-9)
    np.testing.assert_allclose(r.v[0], ctx.v, atol=1e-9)
    np.testing.assert_allclose(r.p[1:], r.p[:-1] + r.v[:-1] * dt + 0.5 * r.u * dt**2, atol=1e-6)
    np.testing.assert_allclose(r.v[1:], r.v[:-1] + r.u * dt, atol=1e-6)
    # a_max dt / v_max = 0.5 covers the gauge excess (<= 1.25) in one step: |v_k| <= v_max, k >= 1
    assert np.linalg.norm(r.v[1:], axis=-1).max() <= v_max + 1e-6
    assert np.linalg.norm(r.u, axis=-1).max() <= a_max + 1e-6
    np.testing.assert_allclose(r.targets, np.asarray(offsets) + [4.0, 0.0, 0.0])
    err = np.abs(r.p[-1] - r.targets[r.slot_of]).sum(axis=1)
    np.testing.assert_allclose(r.terminal_error_m, err, atol=1e-9)
    lo, hi = obstacles.bounding_boxes()
    assert not inside_boxes(r.p, lo - ctx.d_min_m, hi + ctx.d_min_m).any()
    if collision_check == "segments":  # both ends of every step on one side of the box
        a, b = r.p[:-1, :, None, :], r.p[1:, :, None, :]
        lo_m, hi_m = lo - ctx.d_min_m - 1e-6, hi + ctx.d_min_m + 1e-6
        face = np.concatenate([(a <= lo_m) & (b <= lo_m), (a >= hi_m) & (b >= hi_m)], axis=-1)
        assert face.any(axis=-1).all()


def test_unreachable_hard_terminal_is_infeasible():
    p = [(0.0, 0.0, 0.0), (5.0, 0.0, 0.0)]
    offsets = [(1000.0, 0.0, 0.0), (1005.0, 0.0, 0.0)]
    ctx = context(p, offsets)
    cost = np.array([[1.0, 2.0], [2.0, 1.0]])
    hard = plan(cost, ctx, MilpParams(terminal="hard"))
    assert hard.status == Status.INFEASIBLE
    assert hard.slot_of is None and hard.p is None and "infeasible" in hard.message
    soft = plan(cost, ctx, MilpParams(terminal="soft"))
    assert soft.status == Status.OK and np.all(soft.terminal_error_m > 900.0)
    alloc = MilpAllocator(terminal="hard")
    rng = np.random.default_rng(0)
    kept = alloc.allocate(cost, np.array([1, 0]), rng=rng, context=ctx)
    assert kept.status == Status.FALLBACK and "infeasible" in kept.message
    np.testing.assert_array_equal(kept.slot_of, [1, 0])
    assert_valid(kept, cost)
    first = alloc.allocate(cost, None, rng=rng, context=ctx)
    assert first.status == Status.FALLBACK and "Hungarian" in first.message
    np.testing.assert_array_equal(first.slot_of, [0, 1])
    assert first.info["plan_p"] is None


def test_segments_catch_tunnelling_through_a_thin_wall():
    # 10 m/s towards a 2 m wall (4 m inflated) with 1 m/s^2 braking: the samples can jump the
    # wall (points mode finds a plan) but no single face holds at both ends of the first step
    ctx = context(
        [(-3.0, 0.0, 0.0)],
        [(30.0, 0.0, 0.0)],
        v=[(10.0, 0.0, 0.0)],
        obstacles=FakeBoxes([((0.0, -50.0, -50.0), (2.0, 50.0, 50.0))]),
        v_max=10.0,
        a_max=1.0,
    )
    points = plan(np.zeros((1, 1)), ctx, MilpParams(collision_check="points"))
    assert points.status == Status.OK
    segments = plan(np.zeros((1, 1)), ctx, MilpParams(collision_check="segments"))
    assert segments.status == Status.INFEASIBLE
    assert "obstacle box 0" in segments.message and segments.solver_status == -1


# bounding boxes of PAPER_SHAPES, in ObstacleSet order (spheres, cylinders, boxes)
PAPER_BOXES = [((7, 7, 27), (23, 23, 43)), ((-20, 5, 0), (-10, 15, 80)),
               ((5, -20, 0), (15, -10, 60)), ((-20, -25, 20), (-10, -15, 50))]  # fmt: skip
PAPER_SHAPES = dict(spheres=[((15, 15, 35), 8)], cylinders=[((-15, 10), 5, 0, 80)],
                    boxes=PAPER_BOXES[2:])  # fmt: skip


def paper_like_problem(kind="fake"):
    """N = 8 square formation of the paper among 4 obstacles (Table 4 positions, de-duplicated)."""
    offsets = np.array([(0, 30, 0), (30, 30, 0), (30, 0, 0), (30, -30, 0),
                        (0, -30, 0), (-30, -30, 0), (-30, 0, 0), (-30, 30, 0)], float)  # fmt: skip
    p = np.array([(0, 30, 20), (-30, 30, 40), (-30, 0, 60), (-27, 26, 22),
                  (0, 30, 10), (30, -30, 50), (30, 0, 6), (30, 30, 70)], float)  # fmt: skip
    if kind == "fake":
        obstacles = FakeBoxes(PAPER_BOXES)
    else:
        obstacles = ObstacleSet.from_lists(**PAPER_SHAPES)
    v = np.tile([1.0, 1.0, 0.0], (8, 1))
    ctx = context(
        p,
        offsets,
        v=v,
        obstacles=obstacles,
        v_max=5.0,
        a_max=2.0,
        leader_p=(0.0, 0.0, 40.0),
        leader_v=(3.0, 3.0, 0.0),
    )
    cost = np.linalg.norm(p[:, None] - (p.mean(axis=0) + offsets)[None], axis=-1)
    return cost, ctx


@pytest.mark.parametrize("time_limit_s", [1e-4, 2e-2])  # before / inside the first HiGHS call
def test_tiny_time_limit_reports_and_stays_valid(time_limit_s):
    cost, ctx = paper_like_problem()
    rng = np.random.default_rng(0)
    out = MilpAllocator(time_limit_s=time_limit_s).allocate(cost, None, rng=rng, context=ctx)
    assert out.status in (Status.TIME_LIMIT, Status.FALLBACK)
    assert "limit" in out.message
    assert_valid(out, cost)
    r = plan(cost, ctx, MilpParams(time_limit_s=time_limit_s))
    assert r.status == Status.TIME_LIMIT and "limit" in r.message


@pytest.mark.parametrize("kind", ["fake", "obstacle-set"])
def test_paper_sized_problem_is_collision_free(kind):
    cost, ctx = paper_like_problem(kind)
    lo, hi = ctx.obstacles.bounding_boxes()
    np.testing.assert_allclose(lo, [b[0] for b in PAPER_BOXES])
    np.testing.assert_allclose(hi, [b[1] for b in PAPER_BOXES])
    out = MilpAllocator(time_limit_s=20.0).allocate(
        cost, None, rng=np.random.default_rng(0), context=ctx
    )
    assert out.status in (Status.OK, Status.TIME_LIMIT), out.message
    assert_valid(out, cost)
    plan_p = out.info["plan_p"]
    assert plan_p.shape == (11, 8, 3) and out.info["plan_u"].shape == (10, 8, 3)
    assert not inside_boxes(plan_p[1:], lo - 1.0, hi + 1.0).any()
    assert np.all(min_linf_separation(plan_p[1:]) >= 1.0 - 1e-6)
    if kind == "obstacle-set":  # outside the inflated boxes => >= d_min from the true shapes
        d = ctx.obstacles.distance(plan_p[1:].reshape(-1, 3))
        assert d.min() >= 1.0 - 1e-6
    for key in ("mip_gap", "solve_time_s", "solver_status", "n_binaries", "n_constraints"):
        assert key in out.info
    assert out.info["skipped"] == ()
    assert out.info["n_binaries"] <= out.info["n_candidate_binaries"]


def test_deterministic():
    ctx = cross_context(FakeBoxes(CROSS_BOX))
    alloc = MilpAllocator(**CROSS_PARAMS)
    a = alloc.allocate(CROSS_COST, None, rng=np.random.default_rng(1), context=ctx)
    b = alloc.allocate(CROSS_COST, None, rng=np.random.default_rng(2), context=ctx)
    assert a.status == b.status == Status.OK
    np.testing.assert_array_equal(a.slot_of, b.slot_of)
    np.testing.assert_array_equal(a.info["plan_p"], b.info["plan_p"])
    assert a.n_evals == b.n_evals


def test_vehicle_inside_an_inflated_box_is_reported_not_fatal():
    ctx = context(
        [(0.0, 0.0, 0.0), (10.0, 0.0, 0.0)],
        [(0.0, 0.0, 0.0), (10.0, 0.0, 0.0)],
        obstacles=FakeBoxes([((0.5, -1.0, -1.0), (2.0, 1.0, 1.0))]),
    )
    r = plan(np.zeros((2, 2)), ctx)
    assert r.status == Status.OK
    assert r.skipped == (("obstacle", 0, 0),)


def test_missing_context_and_bad_inputs_raise():
    alloc = MilpAllocator()
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="context"):
        alloc.allocate(np.zeros((2, 2)), None, rng=rng)
    ctx = context([(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)], [(0.0, 0.0, 0.0), (5.0, 0.0, 0.0)])
    with pytest.raises(ValueError, match="offsets"):
        alloc.allocate(np.zeros((2, 3)), None, rng=rng, context=ctx)
    with pytest.raises(ValueError, match="cost"):
        alloc.allocate(np.zeros((3, 2)), None, rng=rng, context=ctx)
    for bad in (
        {"horizon_steps": 0},
        {"time_limit_s": -1.0},
        {"terminal": "firm"},
        {"separation_pairs": "some"},
        {"vertical_share": 1.0},
    ):
        with pytest.raises(ValueError, match=next(iter(bad))):
            MilpParams(**bad)


def test_registered_and_empty_swarm():
    alloc = make_allocator("milp", horizon_steps=4)
    assert isinstance(alloc, MilpAllocator) and alloc.name == "milp"
    assert alloc.params.horizon_steps == 4
    ctx = context(np.zeros((0, 3)), [(0.0, 0.0, 0.0)])
    out = alloc.allocate(np.zeros((0, 1)), None, rng=np.random.default_rng(0), context=ctx)
    assert out.status == Status.OK and out.slot_of.shape == (0,) and out.cost == 0.0
