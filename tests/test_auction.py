"""Cold-start auction (allocation/auction.py) and its use by the exact sparse solver.

Oracles: scipy's linear_sum_assignment (the optimum), the auction's own
eps-optimality bound (sum c <= optimum + N eps), the full-problem certificate,
and a differential test between the two cold starts of solve_points.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linear_sum_assignment

from dpafsa.allocation.auction import auction_points
from dpafsa.allocation.sparse_assignment import (
    check_certificate,
    coarse_moved_share,
    solve_points,
)
from dpafsa.formation.slots import make_slots

HYPOTHESIS = settings(deadline=None, max_examples=40)


def _dist(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.sqrt(((x[:, None, :] - y[None, :, :]) ** 2).sum(axis=2))


def _optimum(cost: np.ndarray) -> float:
    r, c = linear_sum_assignment(cost)
    return float(cost[r, c].sum())


@HYPOTHESIS
@given(
    n=st.integers(1, 40),
    extra=st.integers(0, 15),
    d=st.sampled_from([1, 2, 3]),
    block=st.sampled_from([1, 3, 64]),
    lattice=st.booleans(),
    seed=st.integers(0, 2**31 - 1),
)
def test_auction_is_eps_optimal_and_a_valid_assignment(n, extra, d, block, lattice, seed):
    rng = np.random.default_rng(seed)
    s = n + extra
    if lattice:  # many exact ties
        x = rng.integers(-3, 4, size=(n, d)).astype(float) * 5.0
        y = rng.integers(-3, 4, size=(s, d)).astype(float) * 5.0
    else:
        x = rng.uniform(-60, 60, size=(n, d))
        y = rng.uniform(-40, 40, size=(s, d))
    res = auction_points(x, y, block=block)
    assert res.slot_of.shape == (n,)
    assert len(np.unique(res.slot_of)) == n and res.slot_of.min() >= 0 and res.slot_of.max() < s
    cost = _dist(x, y)
    got = float(cost[np.arange(n), res.slot_of].sum())
    opt = _optimum(cost)
    assert opt - 1e-9 <= got <= opt + n * res.eps_end + 1e-9


@HYPOTHESIS
@given(
    n=st.integers(2, 30),
    extra=st.integers(0, 8),
    lam=st.floats(0.0, 30.0),
    seed=st.integers(0, 2**31 - 1),
)
def test_auction_with_switching_price_is_eps_optimal(n, extra, lam, seed):
    rng = np.random.default_rng(seed)
    s = n + extra
    x = rng.uniform(-50, 50, size=(n, 2))
    y = rng.uniform(-50, 50, size=(s, 2))
    previous = rng.permutation(s)[:n].astype(np.int64)
    previous[rng.random(n) < 0.2] = -1
    res = auction_points(x, y, previous, switch_price=lam)
    full = _dist(x, y) + lam
    has = previous >= 0
    full[np.flatnonzero(has), previous[has]] -= lam
    got = float(full[np.arange(n), res.slot_of].sum())
    assert got <= _optimum(full) + n * res.eps_end + 1e-9


def _shape_change(n: int, rng: np.random.Generator, to: str, spacing: float = 8.0):
    x = make_slots("grid", n, spacing_m=8.0) + rng.normal(0.0, 0.3, (n, 3))
    return x, make_slots(to, n, spacing_m=spacing)


@pytest.mark.parametrize(
    ("n", "to", "spacing"), [(1500, "rings", 8.0), (1200, "grid", 6.0), (600, "line", 8.0)]
)
def test_auction_seeded_solve_is_exact_and_certified_after_a_shape_change(n, to, spacing):
    rng = np.random.default_rng(n)
    x, y = _shape_change(n, rng, to, spacing)
    res = solve_points(x, y, cold_start="auction")
    assert res.status == "ok" and res.certified
    assert res.info["cold_start"] == "auction" and res.info["auction_phases"] >= 1
    assert res.cost == pytest.approx(_optimum(_dist(x, y)), rel=1e-10)
    ok, n_bad = check_certificate(x, y, res.slot_of, res.prices)
    assert ok and n_bad == 0


def test_both_cold_starts_agree_and_auto_picks_by_reshuffle():
    rng = np.random.default_rng(3)
    x, y = _shape_change(1100, rng, "rings")
    auto = solve_points(x, y)
    knn = solve_points(x, y, cold_start="knn")
    assert auto.info["cold_start"] == "auction" and knn.info["cold_start"] == "knn"
    assert auto.cost == pytest.approx(knn.cost, rel=1e-10)
    # scattered 3 m about the slots: not a reshuffle, the k-NN start is kept
    g = make_slots("grid", 1100, spacing_m=8.0)
    near = solve_points(g + rng.normal(0.0, 3.0, g.shape), g)
    assert near.info["cold_start"] == "knn"
    # below AUCTION_MIN_N the k-NN start is always kept
    small = solve_points(x[:500], y)
    assert small.info["cold_start"] == "knn"


def test_switching_cost_objective_is_exact_with_the_auction_start():
    rng = np.random.default_rng(5)
    x, y = _shape_change(400, rng, "rings")
    previous = rng.permutation(400).astype(np.int64)
    lam = 7.5
    res = solve_points(x, y, previous, switch_price=lam, cold_start="auction")
    full = _dist(x, y) + lam
    full[np.arange(400), previous] -= lam
    assert res.status == "ok"
    assert res.objective == pytest.approx(_optimum(full), rel=1e-10)


def test_auction_and_seeded_solve_are_deterministic():
    rng = np.random.default_rng(8)
    x, y = _shape_change(1000, rng, "grid", 6.0)
    a, b = auction_points(x, y), auction_points(x, y)
    assert np.array_equal(a.slot_of, b.slot_of) and np.array_equal(a.prices, b.prices)
    r1, r2 = solve_points(x, y, cold_start="auction"), solve_points(x, y, cold_start="auction")
    assert np.array_equal(r1.slot_of, r2.slot_of) and np.array_equal(r1.prices, r2.prices)


def test_coarse_moved_share_analytic_cases():
    rng = np.random.default_rng(0)
    y = rng.uniform(0, 100, size=(200, 3))
    assert coarse_moved_share(y[rng.permutation(200)], y) == 0.0
    # every vehicle in one corner cell, every slot in the opposite one
    x = np.zeros((50, 3))
    far = np.full((50, 3), 100.0)
    assert coarse_moved_share(x, far) == 1.0
    # half of the vehicles have no slot in their cell
    x2 = np.concatenate([np.zeros((25, 3)), np.full((25, 3), 100.0)])
    assert coarse_moved_share(x2, far) == 0.5


def test_bad_cold_start_and_bad_auction_parameters_are_rejected():
    x = np.zeros((2, 2))
    y = np.eye(2)
    with pytest.raises(ValueError, match="cold_start: 'fast'; allowed: auto, auction, knn"):
        solve_points(x, y, cold_start="fast")
    with pytest.raises(ValueError, match="N <= S"):
        auction_points(np.zeros((3, 2)), y)
    with pytest.raises(ValueError, match="theta > 1"):
        auction_points(x, y, theta=1.0)


@HYPOTHESIS
@given(
    s=st.integers(1, 300),
    d=st.sampled_from([1, 2, 3]),
    bs=st.sampled_from([1, 7, 32, 64]),
    leaf=st.sampled_from([1, 2, 8, 16]),
    flat=st.booleans(),
    spread=st.floats(0.0, 80.0),
    seed=st.integers(0, 2**31 - 1),
)
def test_block_scans_equal_brute_force(s, d, bs, leaf, flat, spread, seed):
    """The auction's blocks and the certificate's k-d tree cover every slot once, their
    boxes hold their slots, and the tree scan finds exactly the pairs a full scan finds."""
    from dpafsa.allocation import _block_kernels as kern

    rng = np.random.default_rng(seed)
    y = rng.uniform(-100, 100, size=(s, d))
    if flat and d > 1:
        y[:, -1] = 0.0
    if seed % 3 == 0:
        y = np.round(y / 10.0) * 10.0  # a lattice: coincident slots and equal coordinates
    x = rng.uniform(-120, 120, size=(20, d))
    v = -rng.uniform(0.0, spread, size=s)
    prev = rng.integers(-1, s, size=20).astype(np.int64)
    rows = np.arange(20, dtype=np.int64)[::2].copy()
    thresh = rng.uniform(-20.0, 60.0, size=len(rows))
    perm, bstart, lo, hi = kern.slot_blocks(np.ascontiguousarray(y), bs)
    assert sorted(perm.tolist()) == list(range(s)) and bstart[0] == 0 and bstart[-1] == s
    for b in range(len(bstart) - 1):
        pts = y[perm[bstart[b] : bstart[b + 1]]]
        assert np.all(pts >= lo[b]) and np.all(pts <= hi[b])
    tree = kern.slot_tree(np.ascontiguousarray(y), leaf)
    tperm, start, end, tlo, thi, first_leaf = tree
    assert sorted(tperm.tolist()) == list(range(s)) and (start[0], end[0]) == (0, s)
    for k in range(len(start)):
        pts = y[tperm[start[k] : end[k]]]
        assert np.all(pts >= tlo[k]) and np.all(pts <= thi[k])
        if k < first_leaf:  # the children split the node's slots
            assert (start[2 * k + 1], end[2 * k + 2]) == (start[k], end[k])
            assert end[2 * k + 1] == start[2 * k + 2]
        else:
            assert 0 <= end[k] - start[k] <= leaf
    r, c = kern.tree_violations(x, rows, thresh, prev, v, *tree, y)
    got = list(zip(r.tolist(), c.tolist(), strict=True))
    assert len(got) == len(set(got))
    red = _dist(x, y) - v[None, :]
    want = {
        (int(i), j)
        for t, i in enumerate(rows)
        for j in range(s)
        if j != prev[i] and red[i, j] < thresh[t]
    }
    assert set(got) == want


@HYPOTHESIS
@given(
    n=st.integers(1, 60),
    extra=st.integers(0, 20),
    lam=st.sampled_from([0.0, 2.0, 15.0]),
    lattice=st.booleans(),
    seed=st.integers(0, 2**31 - 1),
)
def test_auction_started_solve_equals_scipy(n, extra, lam, lattice, seed):
    """Exact whatever the seed: ties, N < S and the switching-cost objective."""
    rng = np.random.default_rng(seed)
    s = n + extra
    if lattice:
        x = rng.integers(-4, 5, size=(n, 2)).astype(float) * 4.0
        y = rng.integers(-4, 5, size=(s, 2)).astype(float) * 4.0
    else:
        x = rng.uniform(-60, 60, size=(n, 2))
        y = rng.uniform(-30, 30, size=(s, 2))
    previous = rng.permutation(s)[:n].astype(np.int64) if lam else None
    res = solve_points(x, y, previous, switch_price=lam, cold_start="auction")
    full = _dist(x, y)
    if previous is not None:
        full = full + lam
        full[np.arange(n), previous] -= lam
    assert res.status in ("ok", "fallback")
    assert res.objective == pytest.approx(_optimum(full), rel=1e-9, abs=1e-9)
