"""Compiled allocation events (allocation/event_kernels.py) against the Python allocators.

Oracles: the NumPy Eq. 4 ``cost_matrix`` (bit for bit) and each built-in
allocator's ``allocate`` (same slots, same cost bits, same statistics, same
generator state afterwards).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dpafsa.allocation.annealing import SimulatedAnnealingAllocator
from dpafsa.allocation.consistent import ConsistentAllocator, PenalisedAnnealingAllocator
from dpafsa.allocation.cost import cost_matrix, swarm_cost
from dpafsa.allocation.event_kernels import (
    EVENT_BAD_COST,
    EVENT_BAD_PREVIOUS,
    EVENT_OK,
    EVENT_TOO_MANY_VEHICLES,
    Eq4Geometry,
    Previous,
    allocate_event,
    eq4_cost,
    previous_of,
)
from dpafsa.allocation.hungarian import HungarianAllocator
from dpafsa.allocation.pcg64 import export_state, import_state
from dpafsa.allocation.static import StaticAllocator


def _bits(x: float) -> int:
    return int(np.float64(x).view(np.int64))


# ---------------------------------------------------------------------------- Eq. 4


@st.composite
def _scenes(draw):
    n = draw(st.integers(1, 40))
    s = draw(st.integers(1, 12))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    origin = draw(st.sampled_from([0.0, 1e3, -5e4]))
    spread = draw(st.sampled_from([0.1, 5.0]))
    p = np.ascontiguousarray(origin + rng.normal(scale=spread, size=(n, 3)))
    slots = np.ascontiguousarray(rng.normal(scale=3.0, size=(s, 3)))
    alive = rng.random(n) < draw(st.sampled_from([0.5, 1.0]))
    alive[rng.integers(n)] = True
    idx = np.flatnonzero(alive).astype(np.int64)
    leader_p = origin + rng.normal(size=3)
    return p, idx, slots, leader_p


@settings(max_examples=200, deadline=None)
@given(_scenes(), st.booleans(), st.booleans())
def test_eq4_cost_is_bit_identical_to_numpy(scene, use_leader, planar):
    p, idx, slots, leader_p = scene
    centre = "leader" if use_leader else "centroid"
    ok, cost, desired = eq4_cost(p, idx, Eq4Geometry(slots, use_leader, planar), leader_p)
    ref_cost, ref_desired = cost_matrix(
        p[idx], slots, centre=centre, leader_p=leader_p, planar=planar
    )
    assert ok
    assert np.array_equal(cost, ref_cost) and np.array_equal(desired, ref_desired)
    sw_cost, sw_desired = swarm_cost(p, idx, slots, centre=centre, leader_p=leader_p, planar=planar)
    assert np.array_equal(cost, sw_cost) and np.array_equal(desired, sw_desired)


def test_eq4_cost_reports_a_non_finite_position():
    p = np.zeros((3, 3))
    p[1, 2] = np.nan
    geo = Eq4Geometry(np.eye(3), False, False)
    assert not eq4_cost(p, np.arange(3), geo, np.zeros(3))[0]
    assert eq4_cost(p, np.array([0, 2]), geo, np.zeros(3))[0]  # the dead vehicle is skipped
    assert not eq4_cost(p, np.zeros(0, np.int64), geo, np.zeros(3))[0]  # no centroid


def test_previous_of_follows_the_controller():
    slot_of = np.array([3, -1, 0, 2], dtype=np.int64)
    w = previous_of(slot_of, np.array([0, 2, 3]), True)
    assert w.given and w.slot_of.tolist() == [3, 0, 2]
    assert not previous_of(slot_of, np.array([0, 1]), True).given
    assert not previous_of(slot_of, np.array([0, 2]), False).given


# ---------------------------------------------------------------------------- events

_QUICK_SA = dict(t_initial=5.0, cooling=0.8, inner_iterations=20, t_min=0.05)


def _allocators():
    return st.sampled_from(
        [
            StaticAllocator(),
            HungarianAllocator(),
            SimulatedAnnealingAllocator(**_QUICK_SA),
            SimulatedAnnealingAllocator(**_QUICK_SA, move_probabilities=(0.5, 0.0, 0.5)),
            ConsistentAllocator(),
            ConsistentAllocator(price_m=0.0, margin_m=0.0),
            ConsistentAllocator(price_m=0.3, margin_m=0.5),
            ConsistentAllocator(price_m=math.inf),
            PenalisedAnnealingAllocator(**_QUICK_SA),
            PenalisedAnnealingAllocator(price_m=math.inf, **_QUICK_SA),
        ]
    )


@st.composite
def _problems(draw, max_slots=20):
    s = draw(st.integers(1, max_slots))
    n = draw(st.integers(0, s))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if draw(st.booleans()):  # few distinct values: ties everywhere
        cost = rng.integers(0, draw(st.integers(1, 4)), size=(n, s)).astype(np.float64)
    else:
        p = rng.normal(scale=4.0, size=(max(n, 1), 3))
        slots = rng.normal(scale=4.0, size=(s, 3))
        geo = Eq4Geometry(slots, False, False)
        cost = eq4_cost(p, np.arange(n), geo, np.zeros(3))[1] if n else np.zeros((0, s))
    prev = rng.permutation(s)[:n].astype(np.int64) if draw(st.booleans()) else None
    return cost, prev


def _run_both(alloc, cost, prev, seed):
    n, s = cost.shape
    rng_py, rng_k = np.random.default_rng(seed), np.random.default_rng(seed)
    res = alloc.allocate(cost, None if prev is None else prev.copy(), rng=rng_py)
    state = export_state(rng_k)
    warm = Previous(np.full(n, -1, np.int64) if prev is None else prev, prev is not None)
    ev = allocate_event(cost, warm, state, alloc.kernel_spec(s))
    import_state(rng_k, state)
    return res, ev, rng_py, rng_k


@settings(max_examples=400, deadline=None)
@given(_allocators(), _problems(), st.integers(0, 2**64 - 1))
def test_event_equals_the_python_allocator(alloc, problem, seed):
    cost, prev = problem
    res, ev, rng_py, rng_k = _run_both(alloc, cost, prev, seed)
    assert ev.status == EVENT_OK
    np.testing.assert_array_equal(ev.slot_of, res.slot_of)
    assert _bits(ev.cost) == _bits(res.cost)
    assert ev.n_evals == res.n_evals
    assert rng_k.bit_generator.state == rng_py.bit_generator.state
    info, sts = res.info, ev.stats
    assert sts.has_seed == ("seed" in info)
    if "seed" in info:
        assert int(sts.seed) == info["seed"]
    if "accepted" in info:
        assert (sts.accepted, sts.outer_steps) == (info["accepted"], info["outer_steps"])
        assert _bits(sts.t_final) == _bits(info["t_final"])
    assert sts.has_decision == ("kept" in info)
    if "kept" in info:
        assert (sts.switched, sts.kept) == (info["switched"], info["kept"])
        for k in ("penalised", "keep_cost", "improvement"):
            assert _bits(getattr(sts, k)) == _bits(info[k]), k


@settings(max_examples=40, deadline=None)
@given(_problems(max_slots=6), st.integers(0, 2**64 - 1))
def test_repeated_events_keep_one_stream(problem, seed):
    """Three SA events in a row, NumPy draws between them: one generator stream."""
    cost, prev = problem
    alloc = SimulatedAnnealingAllocator(**_QUICK_SA)
    n, s = cost.shape
    rng_py, rng_k = np.random.default_rng(seed), np.random.default_rng(seed)
    spec = alloc.kernel_spec(s)
    a = b = prev
    for _ in range(3):
        ra = alloc.allocate(cost, a, rng=rng_py)
        rng_py.normal()
        state = export_state(rng_k)
        warm = Previous(np.full(n, -1, np.int64) if b is None else b, b is not None)
        ev = allocate_event(cost, warm, state, spec)
        import_state(rng_k, state)
        rng_k.normal()
        np.testing.assert_array_equal(ev.slot_of, ra.slot_of)
        a, b = ra.slot_of, ev.slot_of
    assert rng_k.bit_generator.state == rng_py.bit_generator.state


@pytest.mark.parametrize(
    "alloc",
    [StaticAllocator(), HungarianAllocator(), SimulatedAnnealingAllocator(), ConsistentAllocator()],
)
def test_bad_inputs_are_a_status_where_python_raises(alloc):
    state = export_state(np.random.default_rng(1))
    before = state.copy()
    spec = alloc.kernel_spec(3)
    cost = np.ones((2, 3))
    cost[0, 1] = np.inf
    none = Previous(np.full(2, -1, np.int64), False)
    with pytest.raises(ValueError, match="cost"):
        alloc.allocate(cost, None, rng=np.random.default_rng(1))
    assert allocate_event(cost, none, state, spec).status == EVENT_BAD_COST
    dup = np.array([1, 1], dtype=np.int64)
    with pytest.raises(ValueError, match="previous"):
        alloc.allocate(np.ones((2, 3)), dup, rng=np.random.default_rng(1))
    ev = allocate_event(np.ones((2, 3)), Previous(dup, True), state, spec)
    assert ev.status == EVENT_BAD_PREVIOUS and np.all(ev.slot_of == -1)
    with pytest.raises(ValueError, match="slots"):
        alloc.allocate(np.ones((3, 2)), None, rng=np.random.default_rng(1))
    tall = Previous(np.full(3, -1, np.int64), False)
    assert allocate_event(np.ones((3, 2)), tall, state, spec).status == EVENT_TOO_MANY_VEHICLES
    np.testing.assert_array_equal(state, before)  # nothing drawn
