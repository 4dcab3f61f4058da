"""Allocation layer: Eq. 4 cost matrix, registry, and the static / Hungarian / SA allocators.

Oracles: brute force over all injective vehicle-to-slot maps, a hand-computed
cost matrix, an independent pure-Python re-implementation of the SA kernel
(same PRNG, energies recomputed from scratch, moves applied with list
operations), and properties (translation invariance, row shifts).
"""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.optimize import linear_sum_assignment

from dpafsa.allocation import (
    Allocator,
    assignment_cost,
    available_allocators,
    cost_matrix,
    make_allocator,
)
from dpafsa.allocation.annealing import SimulatedAnnealingAllocator, _initial_permutation
from dpafsa.allocation.annealing_kernels import (
    _LNU_HI,
    _LNU_LO,
    _metropolis,
    anneal_kernel,
    anneal_small,
    move_table,
)
from dpafsa.numerics.splitmix import splitmix64

# Allocators that need an AllocationContext are tested in their own files.
NEEDS_CONTEXT = {"milp"}
CONFORMING = [name for name in available_allocators() if name not in NEEDS_CONTEXT]

SHAPES = [(1, 1), (1, 5), (2, 2), (5, 5), (8, 8), (6, 10), (3, 12), (20, 20)]

# A short schedule for tests that call the pure-Python reference kernel.
SHORT = {"t_initial": 50.0, "cooling": 0.8, "inner_iterations": 20, "t_min": 1e-2}

HYPOTHESIS = settings(deadline=None, max_examples=50)


def _random_problem(rng: np.random.Generator, n: int, s: int) -> np.ndarray:
    """Eq. 4 cost of n uniform random 3-D points to s uniform random slots."""
    p = rng.uniform(-100.0, 100.0, size=(n, 3))
    offsets = rng.uniform(-50.0, 50.0, size=(s, 3))
    cost, _ = cost_matrix(p, offsets)
    return cost


@functools.cache
def _injective_maps(n: int, s: int) -> np.ndarray:
    """Every injective map vehicles -> slots, one per row (built once per shape: 8 x 8 has
    40 320, and the hit-rate tests brute-force hundreds of problems of one shape)."""
    maps = np.array(list(itertools.permutations(range(s), n)), dtype=np.int64)
    maps.flags.writeable = False
    return maps


def _brute_force(cost: np.ndarray) -> tuple[float, np.ndarray]:
    """Minimum total cost over all injective maps vehicles -> slots, and its argmin."""
    n, s = cost.shape
    maps = _injective_maps(n, s)
    totals = cost[np.arange(n), maps].sum(axis=1)
    k = int(np.argmin(totals))
    return float(totals[k]), maps[k].copy()


def _random_previous(rng: np.random.Generator, n: int, s: int) -> np.ndarray:
    return rng.permutation(s)[:n].astype(np.int64)


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-9 * max(1.0, abs(a), abs(b))


# --------------------------------------------------------------------------- cost matrix


def test_cost_matrix_hand_computed_2x2():
    p = np.array([[0.0, 0.0, 0.0], [4.0, 2.0, 0.0]])
    offsets = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 2.0]])
    # centroid (2, 1, 0) -> desired (2, 2, 0) and (3, 1, 2)
    cost, desired = cost_matrix(p, offsets)
    np.testing.assert_allclose(desired, [[2.0, 2.0, 0.0], [3.0, 1.0, 2.0]])
    expected = np.sqrt([[8.0, 14.0], [4.0, 6.0]])
    np.testing.assert_allclose(cost, expected, rtol=1e-15)

    cost_xy, desired_xy = cost_matrix(p, offsets, planar=True)
    np.testing.assert_allclose(desired_xy, desired)
    np.testing.assert_allclose(cost_xy, np.sqrt([[8.0, 10.0], [4.0, 2.0]]), rtol=1e-15)

    cost_l, desired_l = cost_matrix(p, offsets, centre="leader", leader_p=np.zeros(3))
    np.testing.assert_allclose(desired_l, offsets)
    np.testing.assert_allclose(cost_l, np.sqrt([[1.0, 5.0], [17.0, 17.0]]), rtol=1e-15)


def test_cost_matrix_shapes_and_leader_ignored_for_centroid():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(4, 3))
    offsets = rng.normal(size=(7, 3))
    cost, desired = cost_matrix(p, offsets)
    assert cost.shape == (4, 7) and desired.shape == (7, 3)
    assert cost.dtype == np.float64 and np.all(cost >= 0.0)
    cost2, _ = cost_matrix(p, offsets, leader_p=np.full(3, 1e3))
    np.testing.assert_array_equal(cost, cost2)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"p": np.zeros((3, 2))}, "p:"),
        ({"p": np.zeros(3)}, "p:"),
        ({"p": np.zeros((0, 3))}, "p:"),
        ({"p": np.array([[0.0, np.nan, 0.0]])}, "p:"),
        ({"offsets": np.zeros((2, 4))}, "offsets:"),
        ({"offsets": np.array([[np.inf, 0.0, 0.0]])}, "offsets:"),
        ({"centre": "median"}, "centre:"),
        ({"centre": "leader"}, "leader_p:"),
        ({"centre": "leader", "leader_p": np.zeros(2)}, "leader_p:"),
        ({"centre": "leader", "leader_p": np.array([0.0, np.nan, 0.0])}, "leader_p:"),
    ],
)
def test_cost_matrix_rejects_bad_input(kwargs, match):
    args = {"p": np.zeros((2, 3)), "offsets": np.ones((2, 3))}
    args.update(kwargs)
    p = args.pop("p")
    offsets = args.pop("offsets")
    with pytest.raises(ValueError, match=match):
        cost_matrix(p, offsets, **args)


def test_translation_invariance_of_cost_and_assignment():
    hungarian = make_allocator("hungarian")
    sa = make_allocator("sa")
    for seed in range(10):
        rng = np.random.default_rng(seed)
        p = rng.uniform(-100.0, 100.0, size=(8, 3))
        offsets = rng.uniform(-50.0, 50.0, size=(8, 3))
        shift = rng.uniform(-5e3, 5e3, size=3)
        cost, desired = cost_matrix(p, offsets)
        cost_t, desired_t = cost_matrix(p + shift, offsets)
        np.testing.assert_allclose(cost_t, cost, rtol=0.0, atol=1e-9)
        np.testing.assert_allclose(desired_t, desired + shift, rtol=1e-12, atol=1e-9)
        for alloc in (hungarian, sa):
            a = alloc.allocate(cost, None, rng=np.random.default_rng(seed))
            b = alloc.allocate(cost_t, None, rng=np.random.default_rng(seed))
            np.testing.assert_array_equal(a.slot_of, b.slot_of, err_msg=alloc.name)


# --------------------------------------------------------------------------- registry


def test_registry_lists_builtins():
    names = available_allocators()
    assert {"static", "hungarian", "sa"} <= set(names)
    assert names == sorted(names)


def test_unknown_allocator_lists_known_names():
    with pytest.raises(ValueError, match="unknown allocator 'nope'") as exc:
        make_allocator("nope")
    for name in ("hungarian", "sa", "static"):
        assert name in str(exc.value)


# --------------------------------------------------------------------------- conformance


@pytest.mark.parametrize("name", CONFORMING)
@pytest.mark.parametrize(("n", "s"), SHAPES)
@pytest.mark.parametrize("warm", [False, True])
def test_conformance(name, n, s, warm):
    """Valid permutation, honest cost, determinism under a seed, rectangular N < S."""
    alloc = make_allocator(name)
    assert isinstance(alloc, Allocator)
    assert alloc.name == name
    rng = np.random.default_rng(1000 * n + s)
    cost = _random_problem(rng, n, s)
    previous = _random_previous(rng, n, s) if warm else None

    previous_copy = None if previous is None else previous.copy()
    res = alloc.allocate(cost, previous, rng=np.random.default_rng(7))
    slot_of = np.asarray(res.slot_of)
    assert slot_of.shape == (n,) and slot_of.dtype == np.int64
    assert len(np.unique(slot_of)) == n
    assert np.all((slot_of >= 0) & (slot_of < s))
    assert res.cost == pytest.approx(cost[np.arange(n), slot_of].sum(), rel=1e-12, abs=1e-12)
    assert res.status == "ok"

    # A fresh instance, as in another worker process: an allocator that keeps a warm
    # start (exact-sparse's prices) may do less work on a repeated call, never differ
    # from a new run.
    again = make_allocator(name).allocate(cost, previous, rng=np.random.default_rng(7))
    np.testing.assert_array_equal(again.slot_of, res.slot_of)
    assert again.cost == res.cost and again.n_evals == res.n_evals and again.info == res.info
    if previous is not None:  # the caller's array is neither modified nor aliased
        np.testing.assert_array_equal(previous, previous_copy)
        assert not np.shares_memory(res.slot_of, previous)


@pytest.mark.parametrize("name", CONFORMING)
@pytest.mark.parametrize(
    ("cost", "previous", "match"),
    [
        (np.zeros(4), None, "cost:"),
        (np.zeros((2, 2, 2)), None, "cost:"),
        (np.zeros((3, 2)), None, "cost:"),
        (np.array([[0.0, np.nan], [1.0, 2.0]]), None, "cost:"),
        (np.array([[0.0, np.inf], [1.0, 2.0]]), None, "cost:"),
        (np.zeros((2, 3)), np.array([0]), "previous:"),
        (np.zeros((2, 3)), np.array([1, 1]), "previous:"),
        (np.zeros((2, 3)), np.array([0, 3]), "previous:"),
        (np.zeros((2, 3)), np.array([-1, 0]), "previous:"),
    ],
)
def test_conformance_rejects_bad_input(name, cost, previous, match):
    alloc = make_allocator(name)
    with pytest.raises(ValueError, match=match):
        alloc.allocate(cost, previous, rng=np.random.default_rng(0))


# --------------------------------------------------------------------------- static


def test_static_identity_then_keeps_previous():
    alloc = make_allocator("static")
    cost = _random_problem(np.random.default_rng(3), 5, 8)
    first = alloc.allocate(cost, None, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(first.slot_of, np.arange(5))
    previous = np.array([7, 0, 3, 5, 1])
    np.testing.assert_array_equal(alloc.allocate(cost, previous).slot_of, previous)


def test_static_survivors_keep_their_slots():
    alloc = make_allocator("static")
    cost8 = _random_problem(np.random.default_rng(4), 8, 8)
    slots = alloc.allocate(cost8, None).slot_of
    alive = np.array([1, 1, 0, 1, 1, 0, 1, 1], dtype=bool)
    res = alloc.allocate(cost8[alive], slots[alive])
    np.testing.assert_array_equal(res.slot_of, np.flatnonzero(alive))


# --------------------------------------------------------------------------- Hungarian


def test_hungarian_equals_brute_force():
    alloc = make_allocator("hungarian")
    rng = np.random.default_rng(2024)
    for _ in range(60):
        s = int(rng.integers(1, 9))
        n = int(rng.integers(1, s + 1))
        if math.perm(s, n) > 40320:
            n = s
        cost = _random_problem(rng, n, s)
        best, _ = _brute_force(cost)
        res = alloc.allocate(cost, None)
        assert _close(res.cost, best), (n, s, res.cost, best)


def test_hungarian_is_memoryless():
    alloc = make_allocator("hungarian")
    cost = _random_problem(np.random.default_rng(5), 6, 9)
    ref = alloc.allocate(cost, None).slot_of
    for seed in range(5):
        prev = _random_previous(np.random.default_rng(seed), 6, 9)
        np.testing.assert_array_equal(alloc.allocate(cost, prev).slot_of, ref)


@st.composite
def _cost_and_row_shift(draw):
    s = draw(st.integers(1, 6))
    n = draw(st.integers(1, s))
    cost = draw(
        hnp.arrays(np.float64, (n, s), elements=st.floats(0.0, 100.0, allow_subnormal=False))
    )
    row = draw(st.integers(0, n - 1))
    shift = draw(st.floats(-100.0, 100.0, allow_subnormal=False))
    return cost, row, shift


@HYPOTHESIS
@given(_cost_and_row_shift())
def test_hungarian_row_shift_keeps_optimum(case):
    """Adding a constant to one cost row does not change the optimal assignment.

    Every assignment uses each row once, so all totals move by the same
    constant: the old optimum stays optimal (up to rounding) and, when it is
    unique by a clear margin, Hungarian returns exactly it.
    """
    cost, row, shift = case
    shifted = cost.copy()
    shifted[row] += shift
    alloc = make_allocator("hungarian")
    a = alloc.allocate(cost, None)
    b = alloc.allocate(shifted, None)
    tol = 1e-9 * (1.0 + np.abs(shifted).sum())
    assert b.cost == pytest.approx(a.cost + shift, abs=tol)
    assert assignment_cost(shifted, a.slot_of) <= b.cost + tol
    n, s = cost.shape
    maps = np.array(list(itertools.permutations(range(s), n)))
    totals = np.sort(cost[np.arange(n), maps].sum(axis=1))
    if len(totals) == 1 or totals[1] - totals[0] > 1e-6:
        np.testing.assert_array_equal(a.slot_of, b.slot_of)


# --------------------------------------------------------------------------- SA


def test_sa_defaults_are_the_paper_schedule():
    sa = make_allocator("sa")
    assert isinstance(sa, SimulatedAnnealingAllocator)
    assert (sa.t_initial, sa.cooling, sa.inner_iterations, sa.t_min) == (500.0, 0.95, 100, 1e-3)
    assert sa.move_probabilities == pytest.approx((1 / 3, 1 / 3, 1 / 3))
    res = sa.allocate(
        _random_problem(np.random.default_rng(0), 8, 8), None, rng=np.random.default_rng(0)
    )
    # 500 * 0.95**k >= 1e-3  <=>  k <= 255
    assert res.info["outer_steps"] == 256
    assert res.n_evals == 256 * 100
    assert res.info["t_final"] == pytest.approx(500.0 * 0.95**255, rel=1e-9)
    assert 0 < res.info["accepted"] < res.n_evals
    assert set(res.info) == {"accepted", "outer_steps", "t_final", "seed", "certified"}
    assert res.info["certified"] is False  # no warm start: annealed


@pytest.mark.parametrize(
    ("params", "field"),
    [
        ({"t_initial": 0.0}, "t_initial"),
        ({"t_initial": -1.0}, "t_initial"),
        ({"t_initial": float("nan")}, "t_initial"),
        ({"t_initial": "hot"}, "t_initial"),
        ({"cooling": 1.0}, "cooling"),
        ({"cooling": 0.0}, "cooling"),
        ({"cooling": 1.5}, "cooling"),
        ({"inner_iterations": 0}, "inner_iterations"),
        ({"inner_iterations": 2.5}, "inner_iterations"),
        ({"inner_iterations": True}, "inner_iterations"),
        ({"t_min": 0.0}, "t_min"),
        ({"t_min": 600.0}, "t_min"),
        ({"t_min": float("inf")}, "t_min"),
        ({"move_probabilities": (0.5, 0.5)}, "move_probabilities"),
        ({"move_probabilities": (0.5, 0.6, -0.1)}, "move_probabilities"),
        ({"move_probabilities": (0.5, 0.5, 0.5)}, "move_probabilities"),
        ({"move_probabilities": (0.5, float("nan"), 0.5)}, "move_probabilities"),
        ({"move_probabilities": "abc"}, "move_probabilities"),
    ],
)
def test_sa_rejects_bad_parameters(params, field):
    with pytest.raises(ValueError, match=f"^{field}:"):
        make_allocator("sa", **params)


def test_sa_requires_a_generator():
    sa = make_allocator("sa")
    with pytest.raises(TypeError, match="rng:"):
        sa.allocate(np.zeros((2, 2)), None, rng=42)


def test_sa_draws_exactly_one_number_per_call():
    sa = make_allocator("sa", **SHORT)
    cost = _random_problem(np.random.default_rng(0), 5, 7)
    rng = np.random.default_rng(11)
    sa.allocate(cost, None, rng=rng)
    sa.allocate(cost[:1, :1], None, rng=rng)  # trivial 1 x 1 problem still draws
    ref = np.random.default_rng(11)
    ref.integers(0, 2**63 - 1, size=2)
    assert rng.integers(0, 2**63 - 1) == ref.integers(0, 2**63 - 1)


def test_sa_single_move_kinds_reach_the_optimum():
    cost = _random_problem(np.random.default_rng(8), 6, 6)
    best, _ = _brute_force(cost)
    for probs in [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (0.5, 0.0, 0.5)]:
        sa = make_allocator("sa", move_probabilities=probs)
        res = sa.allocate(cost, None, rng=np.random.default_rng(0))
        assert _close(res.cost, best), probs


def test_sa_brute_force_hit_rate_n8():
    """With the paper's schedule SA finds the exact optimum of >= 99 % of random N = 8 problems.

    Both kernels: the small one (what ``allocate`` runs at S <= 16) and the
    segment kernel (S > 16), called directly on the same problems.
    """
    sa = make_allocator("sa")
    p_swap, _, p_ins = sa.move_probabilities
    seeds = np.random.SeedSequence(20260113).spawn(200)
    hits = hits_segment = 0
    for ss in seeds:
        rng = np.random.default_rng(ss)
        cost = _random_problem(rng, 8, 8)
        best, _ = _brute_force(cost)
        res = sa.allocate(cost, None, rng=rng)
        assert res.cost >= best - 1e-9
        hits += _close(res.cost, best)
        seg = anneal_kernel(
            cost,
            np.arange(8),
            8,
            500.0,
            0.95,
            100,
            1e-3,
            p_swap,
            1.0 - p_ins,
            np.uint64(res.info["seed"]),
        )
        hits_segment += _close(assignment_cost(cost, seg[0]), best)
    assert hits >= 198, f"SA hit rate {hits}/200 = {hits / 2:.1f} %"
    assert hits_segment >= 198, f"segment-kernel hit rate {hits_segment}/200"


def test_sa_rectangular_hit_rate():
    sa = make_allocator("sa")
    seeds = np.random.SeedSequence(77).spawn(50)
    hits = 0
    for ss in seeds:
        rng = np.random.default_rng(ss)
        cost = _random_problem(rng, 5, 8)
        best, _ = _brute_force(cost)
        hits += _close(sa.allocate(cost, None, rng=rng).cost, best)
    assert hits >= 49, f"SA rectangular (5 x 8) hit rate {hits}/50"


def test_sa_keeps_an_optimal_warm_start_and_ties():
    """Temporal consistency: an optimal warm start, or any start of a tie, is returned unchanged."""
    sa = make_allocator("sa")
    for seed in range(20):
        rng = np.random.default_rng(seed)
        cost = _random_problem(rng, 8, 10)
        opt = linear_sum_assignment(cost)[1].astype(np.int64)
        res = sa.allocate(cost, opt, rng=rng)
        np.testing.assert_array_equal(res.slot_of, opt)
    flat = np.full((6, 9), 3.0)
    for seed in range(5):
        prev = _random_previous(np.random.default_rng(seed), 6, 9)
        res = sa.allocate(flat, prev, rng=np.random.default_rng(seed))
        np.testing.assert_array_equal(res.slot_of, prev)
        assert res.info["accepted"] == res.n_evals  # every move is neutral and accepted


@st.composite
def _cost_and_warm_start(draw):
    s = draw(st.integers(1, 7))
    n = draw(st.integers(1, s))
    cost = draw(hnp.arrays(np.float64, (n, s), elements=st.floats(0.0, 1e3, allow_subnormal=False)))
    perm = draw(st.permutations(range(s)))
    seed = draw(st.integers(0, 2**32 - 1))
    params = draw(st.sampled_from([{}, SHORT, {**SHORT, "move_probabilities": (0.1, 0.1, 0.8)}]))
    return cost, np.array(perm[:n], dtype=np.int64), seed, params


@HYPOTHESIS
@given(_cost_and_warm_start())
def test_sa_never_worse_than_warm_start(case):
    cost, previous, seed, params = case
    sa = make_allocator("sa", **params)
    res = sa.allocate(cost, previous, rng=np.random.default_rng(seed))
    warm = assignment_cost(cost, previous)
    assert res.cost <= warm + 1e-12 * (1.0 + abs(warm))
    assert len(np.unique(res.slot_of)) == len(previous)
    if res.cost >= warm:  # no strict improvement: the warm start itself is returned
        np.testing.assert_array_equal(res.slot_of, previous)


# --------------------------------------------------------------------------- SA kernel oracle

_MASK64 = (1 << 64) - 1


def _splitmix64_ref(state: int) -> tuple[int, int]:
    state = (state + 0x9E3779B97F4A7C15) & _MASK64
    z = state
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
    return state, z ^ (z >> 31)


def test_splitmix64_matches_reference_and_known_value():
    # First output of SplitMix64 from state 0 (reference C implementation).
    assert _splitmix64_ref(0)[1] == 0xE220A8397B1DCDAF
    for seed in (0, 1, 12345, 2**63 - 2):
        s_ref = s_jit = seed
        for _ in range(5):
            s_ref, z_ref = _splitmix64_ref(s_ref)
            s_jit, z_jit = splitmix64(np.uint64(s_jit))
            assert int(s_jit) == s_ref and int(z_jit) == z_ref


def _list_move(perm: list, kind: int, a: int, b: int) -> list:
    """Fig. 3 on a list: swap (0), reverse the segment a..b (1), move a to b (2)."""
    new = list(perm)
    if kind == 0:
        new[a], new[b] = new[b], new[a]
    elif kind == 1:
        lo, hi = min(a, b), max(a, b)
        new[lo : hi + 1] = new[lo : hi + 1][::-1]
    else:
        new.insert(b, new.pop(a))
    return new


def _reference_chain(cost, perm, schedule, seed, propose, energy, uniform_always):
    """Both kernels' chain written plainly: list moves, full energies, plain exp.

    ``propose(state) -> (state, kind, a, b)`` draws a move; the Metropolis
    uniform is the next draw, taken for every move (``uniform_always``) or only
    for uphill ones.
    """
    t_initial, cooling, iters, t_min = schedule
    n = cost.shape[0]
    perm = [int(x) for x in perm]
    state = seed
    e_cur = energy(perm)
    e_best, best = e_cur, perm[:n]
    accepted = outer = 0
    t = t_last = t_initial
    while t >= t_min:
        inv_t = 1.0 / t
        for _ in range(iters):
            state, kind, a, b = propose(state)
            new = _list_move(perm, kind, a, b)
            e_new = energy(new)
            de = e_new - e_cur
            accept = de < 0.0
            if uniform_always or not accept:
                state, z = _splitmix64_ref(state)
                accept = accept or (z >> 11) * 2.0**-53 < math.exp(-de * inv_t)
            if accept:
                accepted += 1
                perm, e_cur = new, e_new
                if e_cur < e_best:
                    e_best, best = e_cur, perm[:n]
        t_last = t
        t *= cooling
        outer += 1
    return np.array(best), e_best, accepted, outer, t_last


def _anneal_reference(cost, perm, n, t_initial, cooling, iters, t_min, p_swap, c_rev, seed):
    """The segment kernel's chain: kind from one draw, (a, b) from the next."""
    s = len(perm)

    def propose(state):
        state, z = _splitmix64_ref(state)
        u_move = (z >> 11) * 2.0**-53
        state, z = _splitmix64_ref(state)
        a = ((z >> 32) * n) >> 32
        b = ((z & 0xFFFFFFFF) * (s - 1)) >> 32
        return state, 0 if u_move < p_swap else (1 if u_move < c_rev else 2), a, b + (b >= a)

    def energy(q):
        e = 0.0
        for k in range(n):
            e += float(cost[k, q[k]])
        return e

    schedule = (t_initial, cooling, iters, t_min)
    return _reference_chain(cost, perm, schedule, seed, propose, energy, False)


KERNEL_CASES = [
    (8, 8, (1 / 3, 1 / 3, 1 / 3)),
    (5, 9, (1 / 3, 1 / 3, 1 / 3)),
    (1, 4, (1 / 3, 1 / 3, 1 / 3)),
    (2, 2, (1 / 3, 1 / 3, 1 / 3)),
    (6, 6, (0.0, 0.5, 0.5)),
    (4, 10, (0.2, 0.0, 0.8)),
    (3, 16, (0.5, 0.5, 0.0)),
    (16, 16, (1 / 3, 1 / 3, 1 / 3)),
]


@pytest.mark.parametrize(("n", "s", "probs"), KERNEL_CASES)
def test_sa_kernel_matches_plain_reference(n, s, probs):
    """The compiled kernel's incremental deltas and in-place moves equal a from-scratch chain."""
    sa = SimulatedAnnealingAllocator(**SHORT, move_probabilities=probs)
    p_swap, _, p_ins = sa.move_probabilities
    c_rev = 1.0 - p_ins
    args = (n, sa.t_initial, sa.cooling, sa.inner_iterations, sa.t_min, p_swap, c_rev)
    for case in range(4):
        rng = np.random.default_rng([n, s, case])
        cost = _random_problem(rng, n, s)
        perm = _initial_permutation(_random_previous(rng, n, s), n, s)
        seed = int(rng.integers(0, 2**63 - 1))
        got = anneal_kernel(cost, perm.copy(), *args, np.uint64(seed))
        ref = _anneal_reference(cost, perm, *args, seed)
        np.testing.assert_array_equal(got[0], ref[0])
        assert got[1] == pytest.approx(ref[1], rel=1e-12)
        assert got[2:] == ref[2:]


@pytest.mark.parametrize(("n", "s"), [(1, 4), (2, 9), (5, 9), (4, 4)])
def test_sa_kernel_source_stays_in_bounds(n, s, monkeypatch):
    """Run the kernel's Python source on numpy arrays, where any out-of-range index raises.

    The compiled kernel skips bounds checks, so a stray read would return
    garbage silently; the interpreted source must also give the compiled result.
    """
    from dpafsa.allocation import annealing_kernels as annealing

    rng = np.random.default_rng(10 * n + s)
    cost = _random_problem(rng, n, s)
    perm = _initial_permutation(_random_previous(rng, n, s), n, s)
    args = (n, 50.0, 0.8, 20, 1e-2, 0.2, 0.6, np.uint64(rng.integers(0, 2**63 - 1)))
    # Compile (or load) the kernel before its helpers are swapped for plain Python.
    compiled = anneal_kernel(cost, perm.copy(), *args)
    for helper in ("splitmix64", "unit_float", "energy", "_metropolis"):
        monkeypatch.setattr(annealing, helper, getattr(annealing, helper).py_func)
    with np.errstate(over="ignore"):  # uint64 wrap-around is the PRNG's arithmetic
        interpreted = anneal_kernel.py_func(cost, perm.copy(), *args)
    np.testing.assert_array_equal(interpreted[0], compiled[0])
    assert interpreted[2:] == compiled[2:]


def _small_reference(cost, previous, sa, seed):
    """The small kernel's chain: per move, kind from the low and pair from the high
    32 bits of one draw, the Metropolis uniform from the next (for every move);
    energies summed over even and odd positions apart, as the kernel does."""
    n, s = cost.shape
    thr1, thr2 = (int(x) for x in sa._thresholds)
    pairs = n * (s - 1)

    def propose(state):
        state, z = _splitmix64_ref(state)
        r = z & 0xFFFFFFFF
        a, b = divmod(((z >> 32) * pairs) >> 32, s - 1)
        return state, (r >= thr1) + (r >= thr2), a, b + (b >= a)

    def energy(q):
        e0 = sum((float(cost[k, q[k]]) for k in range(0, n, 2)), 0.0)
        e1 = sum((float(cost[k, q[k]]) for k in range(1, n, 2)), 0.0)
        return e0 + e1

    perm = _initial_permutation(previous, n, s)
    schedule = (sa.t_initial, sa.cooling, sa.inner_iterations, sa.t_min)
    return _reference_chain(cost, perm, schedule, seed, propose, energy, True)


@pytest.mark.parametrize(("n", "s", "probs"), KERNEL_CASES)
def test_sa_small_kernel_matches_plain_reference(n, s, probs):
    """The packed, table-driven kernel (S <= 16) runs exactly the chain of the plain reference.

    The reference compares with math.exp on every uphill move, so equality also
    shows that the exp bracket table never changes a decision.
    """
    sa = SimulatedAnnealingAllocator(**SHORT, move_probabilities=probs)
    for case in range(3):
        rng = np.random.default_rng([n, s, case, 1])
        cost = _random_problem(rng, n, s)
        previous = None if case == 0 else _random_previous(rng, n, s)
        # The kernel seed is the generator's next raw 64-bit output.
        seed = int(np.random.default_rng([n, s, case]).bit_generator.random_raw())
        res = sa.allocate(cost, previous, rng=np.random.default_rng([n, s, case]))
        assert res.info["seed"] == seed
        ref = _small_reference(cost, previous, sa, seed)
        np.testing.assert_array_equal(res.slot_of, ref[0])
        assert res.cost == ref[1]
        assert (res.info["accepted"], res.info["outer_steps"], res.info["t_final"]) == ref[2:]


def test_move_table_rows_are_the_three_moves():
    """Every table row, decoded, is the list swap / reversal / insertion of its (a, b)."""
    for n, s in [(1, 2), (3, 5), (8, 8), (6, 16)]:
        table = move_table(n, s).reshape(3, n, s - 1, 16)
        assert not table.flags.writeable
        assert np.all(table[..., s:] == 0)
        for a in range(n):
            for bp in range(s - 1):
                b = bp + (bp >= a)
                for kind in range(3):
                    want = _list_move(list(range(s)), kind, a, b)
                    assert (table[kind, a, bp, :s] // 4).tolist() == want, (kind, a, b)


def test_metropolis_bracket_gives_the_plain_exp_decision():
    """_metropolis equals ``de < 0 or u < exp(-de / T)`` at and around every threshold."""
    rng = np.random.default_rng(5)
    temps = 500.0 * 0.95 ** np.arange(0, 256, 5)
    edges = [j << 43 for j in range(0, 1024, 31)]  # u on the edges of the 2**-10 bins
    checked = 0
    for t in temps:
        inv_t = 1.0 / t
        # Uphill moves on -ln of the bin edges, between them and far out; downhill moves.
        x = np.concatenate(
            [
                -np.log(np.arange(1, 1025, 9) / 1024.0),
                rng.uniform(0.0, 40.0, 50),
                [1e-300, 5e-324, 0.0, 22.5, 36.0, 800.0],
            ]
        )
        for de in list(x * t) + [-0.0, -1e-12, -1.0, -1e3]:
            p = math.exp(-de * inv_t) if de >= 0.0 else 1.0
            m = min(int(p * 2.0**53), 2**53 - 1)
            near = {0, 1, m - 1, m, m + 1, 2**53 - 1, int(rng.integers(0, 2**53))}
            for k in near | set(edges) | {e - 1 for e in edges}:
                if not 0 <= k < 2**53:
                    continue
                z = np.uint64(k << 11)
                want = de < 0.0 or k * 2.0**-53 < math.exp(-de * inv_t)
                assert _metropolis(de, inv_t, z) == want, (t, de, k)
                checked += 1
    assert checked > 50_000
    # The bracket itself: LO < -ln(u) <= HI on every bin of u.
    lo_edge, hi_edge = np.arange(1, 1025) / 1024.0, np.arange(1024) / 1024.0
    assert np.all(_LNU_LO <= -np.log(lo_edge)) and _LNU_LO[-1] == 0.0
    with np.errstate(divide="ignore"):
        assert np.all(-np.log(hi_edge) <= _LNU_HI) and _LNU_HI[0] == np.inf


@pytest.mark.parametrize(("n", "s"), [(1, 2), (2, 9), (5, 9), (4, 4), (16, 16)])
def test_sa_small_kernel_source_stays_in_bounds(n, s, monkeypatch):
    """The small kernel's Python source on numpy arrays (any stray index raises) = compiled."""
    from dpafsa.allocation import annealing_kernels as annealing

    rng = np.random.default_rng(100 * n + s)
    cost = _random_problem(rng, n, s)
    previous = _random_previous(rng, n, s)
    sa = SimulatedAnnealingAllocator(t_initial=50.0, cooling=0.7, inner_iterations=10, t_min=1e-2)
    args = (cost, previous, True, 50.0, 0.7, 10, 1e-2, *sa._thresholds, np.uint64(77))
    compiled = anneal_small(*args, move_table(n, s), False)
    for helper in (
        "splitmix64",
        "unit_float",
        "_metropolis",
        "_packed_energy",
        "_moved_energy",
        "_apply_move",
        "_draw_move",
    ):
        monkeypatch.setattr(annealing, helper, getattr(annealing, helper).py_func)
    table = np.asarray(move_table(n, s))
    with np.errstate(over="ignore"):  # uint64 wrap-around is the PRNG's arithmetic
        interpreted = anneal_small.py_func(*args, table, False)
    assert interpreted[0] and compiled[0]
    np.testing.assert_array_equal(interpreted[1], compiled[1])
    assert interpreted[2:] == compiled[2:]


@pytest.mark.parametrize(
    ("cost", "previous", "match"),
    [
        (np.array([[1.0, np.nan], [0.0, 1.0]]), None, "cost: contains NaN"),
        (np.array([[1.0, np.inf], [0.0, 1.0]]), np.array([0, 1]), "cost: contains NaN"),
        (np.ones((2, 3)), np.array([0, 0]), "previous: must be 2 distinct"),
        (np.ones((2, 3)), np.array([0, 3]), "previous: must be 2 distinct"),
        (np.ones((2, 3)), np.array([-1, 1]), "previous: must be 2 distinct"),
        (np.ones((2, 3)), np.array([0, 1, 2]), r"previous: expected shape \(2,\)"),
        (np.ones((2, 3)), [0, 0], "previous: must be 2 distinct"),
        (np.ones((3, 2)), None, "cost: 3 vehicles but only 2 slots"),
        (np.ones(3), None, "cost: expected a 2-D"),
        (np.ones((20, 20)), np.zeros(20, dtype=np.int64), "previous: must be 20 distinct"),
    ],
)
def test_sa_fast_path_still_rejects_bad_input(cost, previous, match):
    with pytest.raises(ValueError, match=match):
        make_allocator("sa").allocate(cost, previous, rng=np.random.default_rng(0))


def test_sa_same_result_for_any_input_layout():
    """Lists, int32 warm starts and Fortran-ordered costs take the slow path to the same result."""
    rng = np.random.default_rng(3)
    cost = _random_problem(rng, 6, 9)
    previous = _random_previous(rng, 6, 9)
    sa = make_allocator("sa", **SHORT)
    ref = sa.allocate(cost, previous, rng=np.random.default_rng(1))
    for c, p in [
        (np.asfortranarray(cost), previous),
        (cost.tolist(), previous.astype(np.int32)),
        (cost, previous.tolist()),
    ]:
        res = sa.allocate(c, p, rng=np.random.default_rng(1))
        np.testing.assert_array_equal(res.slot_of, ref.slot_of)
        assert res.info == ref.info


def test_sa_golden_run():
    """Bit-level regression: the same inputs and seed give this exact run on any machine."""
    rng = np.random.default_rng(314159)
    cost = _random_problem(rng, 8, 8)
    res = make_allocator("sa").allocate(cost, None, rng=np.random.default_rng(2718))
    assert res.info["seed"] == GOLDEN["seed"]
    assert res.slot_of.tolist() == GOLDEN["slot_of"]
    assert res.info["accepted"] == GOLDEN["accepted"]


# Regenerated when the N <= 16 kernel moved to the packed table-driven chain and the seed
# became one raw 64-bit draw (same optimum slot_of; was seed 2446146447534145654,
# accepted 4577 with the segment kernel).
GOLDEN = {"seed": 4892292895068291309, "slot_of": [5, 3, 6, 7, 0, 1, 4, 2], "accepted": 4546}
