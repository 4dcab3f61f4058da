"""Switching-cost allocators (dpafsa.allocation.consistent): oracles of their objective.

Oracles: Hungarian at zero price, the first assignment kept at an infinite
price, no switch for an improvement within the margin, brute force over all
injections at N <= 8, invariance to translating the swarm (hypothesis), and
the SA variant against the same brute force.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dpafsa.allocation import cost_matrix, make_allocator
from dpafsa.allocation.consistent import (
    ConsistentAllocator,
    PenalisedAnnealingAllocator,
    SwitchingCost,
    switching_cost_matrix,
)
from dpafsa.allocation.hungarian import HungarianAllocator
from dpafsa.scenario import ScenarioError, build_problem, load_scenario

RNG = np.random.default_rng


def _problem(rng, n, s, spread=20.0):
    p = rng.uniform(-spread, spread, size=(n, 3))
    offsets = rng.uniform(-spread / 2, spread / 2, size=(s, 3))
    return cost_matrix(p, offsets)[0]


def _previous(rng, n, s):
    return rng.permutation(s)[:n].astype(np.int64)


def _brute(cost, previous, price):
    """All injections vehicles -> slots, their penalised energies (price per switched vehicle)."""
    n, s = cost.shape
    maps = np.array(list(itertools.permutations(range(s), n)), dtype=np.int64)
    energy = cost[np.arange(n), maps].sum(axis=1) + price * (maps != previous).sum(axis=1)
    return maps, energy


def _plain(cost, slot_of):
    return float(cost[np.arange(cost.shape[0]), slot_of].sum())


def test_zero_price_is_hungarian():
    for seed in range(30):
        rng = RNG(seed)
        n = int(rng.integers(1, 12))
        s = n + int(rng.integers(0, 4))
        cost, prev = _problem(rng, n, s), _previous(rng, n, s)
        hd = HungarianAllocator().allocate(cost, prev)
        res = ConsistentAllocator(price_m=0.0, margin_m=0.0).allocate(cost, prev)
        # continuous random costs: the optimum is unique, so the assignment is Hungarian's
        np.testing.assert_array_equal(res.slot_of, hd.slot_of)
        assert res.cost == hd.cost


def test_zero_price_keeps_previous_on_an_exact_tie():
    cost = np.array([[1.0, 1.0], [1.0, 1.0]])
    res = ConsistentAllocator(price_m=0.0).allocate(cost, np.array([1, 0]))
    np.testing.assert_array_equal(res.slot_of, [1, 0])
    assert res.info["kept"] and res.info["switched"] == 0


def test_first_call_is_hungarian():
    cost = _problem(RNG(3), 6, 8)
    res = ConsistentAllocator(price_m=5.0, margin_m=2.0).allocate(cost, None)
    np.testing.assert_array_equal(res.slot_of, HungarianAllocator().allocate(cost, None).slot_of)


@pytest.mark.parametrize("name", ["consistent", "sa-penalised"])
def test_infinite_price_keeps_the_first_assignment(name):
    rng = RNG(11)
    alloc = make_allocator(name, price_m=math.inf)
    first = alloc.allocate(_problem(rng, 7, 9), None, rng=RNG(0))
    prev = first.slot_of
    for k in range(20):  # the swarm moves arbitrarily: nobody ever switches
        cost = _problem(rng, 7, 9)
        res = alloc.allocate(cost, prev, rng=RNG(k))
        np.testing.assert_array_equal(res.slot_of, first.slot_of)
        assert res.cost == _plain(cost, res.slot_of)
        prev = res.slot_of


@pytest.mark.parametrize("name", ["consistent", "sa-penalised"])
def test_never_a_switch_for_an_improvement_within_the_margin(name):
    for seed in range(25):
        rng = RNG(100 + seed)
        n, s = 6, 7
        cost, prev = _problem(rng, n, s), _previous(rng, n, s)
        price = float(rng.choice([0.0, 0.5, 2.0]))
        _, energy = _brute(cost, prev, price)
        gain = _plain(cost, prev) - energy.min()  # best possible improvement
        if gain <= 0:
            continue
        # margin just above / just below the best possible improvement
        above = make_allocator(name, price_m=price, margin_m=gain * (1 + 1e-9) + 1e-12)
        res = above.allocate(cost, prev, rng=RNG(seed))
        np.testing.assert_array_equal(res.slot_of, prev)
        assert res.info["kept"] and res.info["switched"] == 0
        below = make_allocator(name, price_m=price, margin_m=gain * 0.999)
        res = below.allocate(cost, prev, rng=RNG(seed))
        assert not res.info["kept"]
        assert res.info["improvement"] > below.margin_m


@pytest.mark.parametrize(("n", "s"), [(1, 1), (2, 3), (4, 4), (5, 7), (6, 6), (7, 8), (8, 8)])
def test_exact_allocator_matches_brute_force(n, s):
    for seed in range(6 if n < 8 else 2):
        rng = RNG(1000 * n + 10 * s + seed)
        cost, prev = _problem(rng, n, s), _previous(rng, n, s)
        price = float(rng.uniform(0.0, 6.0))
        margin = float(rng.choice([0.0, rng.uniform(0.0, 3.0)]))
        maps, energy = _brute(cost, prev, price)
        best = energy.min()
        res = ConsistentAllocator(price_m=price, margin_m=margin).allocate(cost, prev)
        if _plain(cost, prev) - best > margin * (1 + 1e-12) + 1e-9:
            assert res.info["penalised"] == pytest.approx(best, rel=1e-12, abs=1e-12)
            assert res.info["switched"] == int((res.slot_of != prev).sum())
        elif _plain(cost, prev) - best < margin * (1 - 1e-12) - 1e-9:
            np.testing.assert_array_equal(res.slot_of, prev)
        assert res.cost == _plain(cost, res.slot_of)


@pytest.mark.parametrize(("n", "s"), [(3, 4), (5, 5), (6, 8), (8, 8)])
def test_penalised_sa_finds_the_brute_force_optimum(n, s):
    """SA on the augmented matrix reaches J_lambda's optimum (Table 2 schedule, N <= 8)."""
    for seed in range(4 if n < 8 else 2):
        rng = RNG(7000 + 100 * n + seed)
        cost, prev = _problem(rng, n, s), _previous(rng, n, s)
        price = float(rng.uniform(0.0, 4.0))
        _, energy = _brute(cost, prev, price)
        res = PenalisedAnnealingAllocator(price_m=price).allocate(cost, prev, rng=RNG(seed))
        assert SwitchingCost(price).energy(cost, res.slot_of, prev) == pytest.approx(
            min(energy.min(), _plain(cost, prev)), rel=1e-12, abs=1e-12
        )


def test_penalised_sa_is_never_worse_than_its_warm_start():
    sa = PenalisedAnnealingAllocator(price_m=1.5, t_initial=5.0, inner_iterations=5, t_min=1.0)
    for seed in range(20):
        rng = RNG(500 + seed)
        cost, prev = _problem(rng, 12, 14), _previous(rng, 12, 14)
        res = sa.allocate(cost, prev, rng=RNG(seed))
        assert sa.switching.energy(cost, res.slot_of, prev) <= _plain(cost, prev) + 1e-12


def test_switching_cost_matrix():
    cost = np.arange(6.0).reshape(2, 3)
    aug = switching_cost_matrix(cost, np.array([2, 0]), 10.0)
    np.testing.assert_array_equal(aug, [[10.0, 11.0, 2.0], [3.0, 14.0, 15.0]])


@settings(deadline=None, max_examples=40)
@given(
    seed=st.integers(0, 2**31),
    n=st.integers(1, 8),
    extra=st.integers(0, 3),
    shift=st.tuples(*[st.floats(-1e4, 1e4, allow_nan=False)] * 3),
    price=st.sampled_from([0.0, 0.3, 2.0]),
    margin=st.sampled_from([0.0, 0.5]),
)
def test_invariant_to_translating_the_swarm(seed, n, extra, shift, price, margin):
    """Eq. 4 about the centroid: moving every vehicle by the same vector changes nothing."""
    rng = RNG(seed)
    s = n + extra
    p = rng.uniform(-15.0, 15.0, size=(n, 3))
    offsets = rng.uniform(-8.0, 8.0, size=(s, 3))
    prev = _previous(rng, n, s)
    alloc = ConsistentAllocator(price_m=price, margin_m=margin)
    c0 = cost_matrix(p, offsets)[0]
    c1 = cost_matrix(p + np.asarray(shift), offsets)[0]
    a, b = alloc.allocate(c0, prev), alloc.allocate(c1, prev)
    if not np.array_equal(a.slot_of, b.slot_of):
        # only a decision within rounding of a tie may differ (costs agree to ~1e-12 m)
        sw = alloc.switching
        ea, eb = sw.energy(c0, a.slot_of, prev), sw.energy(c0, b.slot_of, prev)
        assert abs(ea - eb) < 1e-8 or abs(a.info["improvement"] - margin) < 1e-8


def test_scenario_switching_section_and_methods():
    cfg = load_scenario(
        "paper-open",
        overrides=[
            "run.method=consistent-dp",
            "allocation.switching.price_m=2.5",
            "allocation.switching.margin_m=0.5",
        ],
    )
    prob = build_problem(cfg)
    assert isinstance(prob.allocator, ConsistentAllocator)
    assert (prob.allocator.price_m, prob.allocator.margin_m) == (2.5, 0.5)
    assert prob.escape is None
    cfg = load_scenario("paper-open", overrides=["run.method=dpaf-sa-penalised"])
    prob = build_problem(cfg)
    assert isinstance(prob.allocator, PenalisedAnnealingAllocator)
    assert prob.allocator.t_initial == cfg.allocation.sa.t_initial
    assert prob.allocator.price_m == cfg.allocation.switching.price_m
    assert prob.escape is not None
    with pytest.raises(ScenarioError, match=r"allocation\.switching\.price_m"):
        load_scenario("paper-open", overrides=["allocation.switching.price_m=-1"])


def test_bad_parameters_name_the_field():
    with pytest.raises(ValueError, match="price_m: must be >= 0"):
        ConsistentAllocator(price_m=-1.0)
    with pytest.raises(ValueError, match="margin_m: must be >= 0"):
        PenalisedAnnealingAllocator(margin_m=float("nan"))
    with pytest.raises(ValueError, match="cooling"):
        PenalisedAnnealingAllocator(cooling=1.5)


def test_reproduce_lists_the_switching_defaults_only_for_methods_that_use_them():
    from dpafsa.experiments.reproduce import open_defaults
    from dpafsa.scenario import scenario_text

    text = scenario_text("paper-open")
    for method, listed in (
        ("dpaf-sa", False),
        ("consistent-dp", True),
        ("dpaf-sa-penalised", True),
    ):
        cfg = load_scenario("paper-open", overrides=[f"run.method={method}"])
        keys = {d.key for d in open_defaults(cfg, text)}
        assert ("allocation.switching.price_m" in keys) is listed, method


@settings(deadline=None, max_examples=30)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(2, 25),
    extra=st.integers(0, 6),
    price=st.sampled_from([0.0, 0.5, 3.0, 20.0, math.inf]),
    margin=st.sampled_from([0.0, 1.0, 10.0]),
)
def test_points_path_decides_as_the_dense_path(seed, n, extra, price, margin):
    """allocate_points (sparse solver, no matrix) == allocate (scipy on the augmented matrix)."""
    from dpafsa.allocation.consistent import ConsistentAllocator

    rng = np.random.default_rng(seed)
    s = n + extra
    y = rng.uniform(-40, 40, size=(s, 3))
    pts, dense = ConsistentAllocator(price, margin), ConsistentAllocator(price, margin)
    prev_p = prev_d = None
    for _ in range(3):  # a few calls: warm prices of the points path in play
        x = rng.uniform(-50, 50, size=(n, 3))
        cost = np.sqrt(((x[:, None, :] - y[None, :, :]) ** 2).sum(axis=2))
        a = pts.allocate_points(x, y, prev_p)
        b = dense.allocate(cost, prev_d)
        sw = SwitchingCost(price, margin)
        assert a.cost == pytest.approx(b.cost, rel=1e-9, abs=1e-9)
        if prev_p is not None:
            assert sw.energy(cost, a.slot_of, prev_p) == pytest.approx(
                sw.energy(cost, b.slot_of, prev_d), rel=1e-9, abs=1e-9
            )
            assert a.info["kept"] == b.info["kept"] or a.info["improvement"] == pytest.approx(
                margin, abs=1e-9
            )
        prev_p, prev_d = a.slot_of, a.slot_of.copy()


def test_consistent_dp_takes_the_points_path_at_scale():
    """consistent-dp with 1,100 vehicles allocates from positions (no 1.2e6-entry matrix)."""
    cfg = load_scenario(
        "large-swarm",
        overrides=["run.method=consistent-dp", "vehicles.initial_grid.n=1100", "sim.t_end_s=1.0"],
    )
    problem = build_problem(cfg, method="consistent-dp")
    calls = []
    real = type(problem.allocator).allocate_points

    def spy(self, x, y, previous, *, rng=None):
        calls.append(x.shape)
        return real(self, x, y, previous, rng=rng)

    from dpafsa.allocation.consistent import ConsistentAllocator
    from dpafsa.sim import simulate

    ConsistentAllocator.allocate_points = spy
    try:
        res = simulate(problem, rng=np.random.default_rng(0))
    finally:
        ConsistentAllocator.allocate_points = real
    assert calls and calls[0] == (1100, 3)
    assert res.status == "ok"
