"""Sparse exact assignment (allocation/sparse_assignment.py) against scipy, brute force, duality."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linear_sum_assignment

from dpafsa.allocation import _sparse_kernels as kern
from dpafsa.allocation import cost_matrix, make_allocator
from dpafsa.allocation.sparse_assignment import (
    SlotGrid,
    check_certificate,
    solve_dense,
    solve_points,
)
from dpafsa.formation.slots import make_slots
from dpafsa.methods import resolve_method

HYPOTHESIS = settings(deadline=None, max_examples=40)


def _lsa_cost(cost: np.ndarray) -> float:
    r, c = linear_sum_assignment(cost)
    return float(cost[r, c].sum())


def _dist(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.sqrt(((x[:, None, :] - y[None, :, :]) ** 2).sum(axis=2))


def _switch_matrix(cost, previous, lam):
    full = cost + lam
    full[np.arange(len(previous)), previous] -= lam
    return full


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= 1e-9 * max(1.0, abs(a), abs(b))


def _valid(slot_of, n, s):
    assert slot_of.shape == (n,) and slot_of.dtype == np.int64
    assert len(np.unique(slot_of)) == n and np.all((slot_of >= 0) & (slot_of < s))


# --------------------------------------------------------------------------- exactness


@pytest.mark.parametrize(
    ("n", "s", "spread"),
    [(1, 1, 10.0), (7, 7, 100.0), (40, 40, 100.0), (60, 90, 100.0), (300, 300, 100.0),
     (250, 400, 30.0), (2000, 2000, 5.0)],
)  # fmt: skip
def test_points_equal_scipy(n, s, spread):
    """Same total as linear_sum_assignment, up to N = 2,000 (vehicles scattered about the slots)."""
    rng = np.random.default_rng(n * 7 + s)
    y = rng.uniform(-50.0, 50.0, size=(s, 3))
    x = y[rng.permutation(s)[:n]] + rng.normal(0.0, spread, size=(n, 3))
    res = solve_points(x, y, dense_limit=0)  # never hand over to scipy: the sparse path
    _valid(res.slot_of, n, s)
    assert res.status == "ok" and res.certified
    assert _close(res.cost, _lsa_cost(_dist(x, y)))
    assert _close(res.cost, float(_dist(x, y)[np.arange(n), res.slot_of].sum()))


@pytest.mark.parametrize(("n", "s"), [(1, 1), (1, 4), (3, 3), (4, 6), (6, 6), (5, 8), (7, 7)])
def test_dense_equals_brute_force(n, s):
    rng = np.random.default_rng(100 + 10 * n + s)
    for _ in range(5):
        cost = rng.uniform(0.0, 10.0, size=(n, s))
        maps = np.array(list(itertools.permutations(range(s), n)), dtype=np.int64)
        best = cost[np.arange(n), maps].sum(axis=1).min()
        res = solve_dense(cost, k=2, dense_limit=0)
        _valid(res.slot_of, n, s)
        assert _close(res.cost, float(best))


@HYPOTHESIS
@given(
    n=st.integers(1, 9),
    extra=st.integers(0, 6),
    levels=st.integers(1, 4),
    k=st.integers(1, 4),
    seed=st.integers(0, 2**31 - 1),
)
def test_dense_ties_and_rectangular_equal_scipy(n, extra, levels, k, seed):
    """Integer costs with few distinct values (many ties), N <= S, tiny k (forced growth)."""
    rng = np.random.default_rng(seed)
    s = n + extra
    cost = rng.integers(0, levels, size=(n, s)).astype(np.float64)
    res = solve_dense(cost, k=k, dense_limit=0)
    _valid(res.slot_of, n, s)
    assert res.status == "ok"
    assert res.cost == _lsa_cost(cost)


@HYPOTHESIS
@given(
    n=st.integers(1, 12),
    extra=st.integers(0, 8),
    lam=st.sampled_from([0.0, 0.5, 3.0, 50.0]),
    grid_pts=st.booleans(),
    seed=st.integers(0, 2**31 - 1),
)
def test_points_switching_cost_equals_scipy(n, extra, lam, grid_pts, seed):
    """cost'_ij = c_ij + lam [j != previous_i] (switching cost), ties on grid points."""
    rng = np.random.default_rng(seed)
    s = n + extra
    if grid_pts:  # integer lattice: many equal distances
        y = rng.integers(-3, 4, size=(s, 2)).astype(np.float64) + 10.0 * np.arange(s)[:, None] % 7
        x = rng.integers(-3, 4, size=(n, 2)).astype(np.float64)
    else:
        y = rng.uniform(-20.0, 20.0, size=(s, 3))
        x = rng.uniform(-20.0, 20.0, size=(n, 3))
    previous = rng.permutation(s)[:n].astype(np.int64)
    res = solve_points(x, y, previous, switch_price=lam, k=2, dense_limit=0)
    _valid(res.slot_of, n, s)
    full = _switch_matrix(_dist(x, y), previous, lam)
    assert _close(res.objective, _lsa_cost(full))
    ok, n_bad = check_certificate(x, y, res.slot_of, res.prices, previous, switch_price=lam)
    assert ok and n_bad == 0


def test_switching_cost_keeps_vehicles_that_gain_less_than_the_price():
    """Two vehicles, two slots: swapping saves 2 m; a switch price of 1.5 m each forbids it."""
    y = np.array([[0.0, 0.0], [10.0, 0.0]])
    x = np.array([[1.0, 0.0], [9.0, 0.0]])
    previous = np.array([1, 0])  # currently crossed: cost 9 + 9 = 18, uncrossed 1 + 1 = 2
    assert solve_points(x, y, previous, switch_price=1.5).slot_of.tolist() == [0, 1]
    assert solve_points(x, y, previous, switch_price=9.0).slot_of.tolist() == [1, 0]


# ---------------------------------------------------------------- warm start, certificate


def _moved(rng, x, step_m):
    d = rng.normal(size=x.shape)
    return x + step_m * d / np.linalg.norm(d, axis=1, keepdims=True)


def test_warm_start_after_a_move_and_after_losses_equals_scipy():
    rng = np.random.default_rng(3)
    y = make_slots("grid", 400, spacing_m=8.0)
    x = y + rng.normal(0.0, 3.0, size=y.shape)
    first = solve_points(x, y)
    x1 = _moved(rng, x, 1.0)
    warm = solve_points(x1, y, first.slot_of, prices=first.prices)
    assert warm.info["warm"] and warm.status == "ok"
    assert _close(warm.cost, _lsa_cost(_dist(x1, y)))
    alive = np.ones(400, dtype=bool)
    alive[rng.choice(400, size=37, replace=False)] = False
    x2 = _moved(rng, x1[alive], 1.0)
    lost = solve_points(x2, y, warm.slot_of[alive], prices=warm.prices)
    _valid(lost.slot_of, 363, 400)
    assert _close(lost.cost, _lsa_cost(_dist(x2, y)))


def test_warm_prices_give_way_to_zero_prices_only_when_those_match_everyone():
    """A converged swarm (every vehicle nearest its own slot): zero prices, certified at once.
    Mid-reshuffle (zero prices would leave vehicles unmatched): the warm prices stay.
    Both exact (scipy)."""
    rng = np.random.default_rng(5)
    y = make_slots("grid", 300, spacing_m=8.0)
    x = y[rng.permutation(300)] + rng.normal(0.0, 3.0, size=y.shape)  # a reshuffle
    first = solve_points(x, y, cold_start="knn")
    x1 = _moved(rng, x, 1.0)
    mid = solve_points(x1, y, first.slot_of, prices=first.prices)
    assert mid.info["warm"] is True and mid.info["warm_matched"] < 300
    assert _close(mid.cost, _lsa_cost(_dist(x1, y)))
    x2 = y[mid.slot_of] + rng.normal(0.0, 0.3, size=y.shape)  # converged on those slots
    done = solve_points(x2, y, mid.slot_of, prices=mid.prices)
    assert done.info["warm"] is False and done.info["warm_matched"] == 300
    assert done.rounds == 1 and done.augmentations == 0
    assert _close(done.cost, _lsa_cost(_dist(x2, y)))


def test_certificate_rejects_stale_prices_and_the_solver_recovers():
    """Prices from another problem do not prove optimality; solving from them still does."""
    rng = np.random.default_rng(11)
    y = make_slots("grid", 300, spacing_m=8.0)
    x_a = y + rng.normal(0.0, 3.0, size=y.shape)
    x_b = y[rng.permutation(300)] + rng.normal(0.0, 20.0, size=y.shape)  # another problem
    a = solve_points(x_a, y)
    assert check_certificate(x_a, y, a.slot_of, a.prices) == (True, 0)
    ok, n_bad = check_certificate(x_b, y, a.slot_of, a.prices)
    assert not ok and n_bad > 0
    b = solve_points(x_b, y, a.slot_of, prices=a.prices)
    assert b.status == "ok" and b.certified
    assert _close(b.cost, _lsa_cost(_dist(x_b, y)))
    assert check_certificate(x_b, y, b.slot_of, b.prices)[0]
    # a suboptimal assignment fails the certificate whatever prices come with it
    worse = b.slot_of.copy()
    worse[[0, 1]] = worse[[1, 0]]
    if _dist(x_b, y)[np.arange(300), worse].sum() > b.cost + 1e-6:
        assert not check_certificate(x_b, y, worse, b.prices)[0]


def test_rectangular_free_slot_below_top_price_fails_the_certificate():
    """With N < S a free slot must carry the largest price (else an unused cheap slot is missed)."""
    y = np.array([[0.0], [1.0], [5.0]])
    x = np.array([[0.9]])
    assert check_certificate(x, y, np.array([1]), np.zeros(3))[0]
    # slot 0 free with a price below the top: rejected even though row feasibility holds
    assert not check_certificate(x, y, np.array([1]), np.array([-1.0, 0.0, 0.0]))[0]


def test_fallback_solves_densely_and_says_so():
    rng = np.random.default_rng(5)
    y = rng.uniform(-50.0, 50.0, size=(60, 3))
    x = rng.uniform(-200.0, 200.0, size=(60, 3))  # far from the slots: needs many rounds
    res = solve_points(x, y, k=1, max_rounds=1, prices=np.zeros(60))  # warm: k stays 1
    assert res.status == "fallback" and not res.certified
    assert "densely" in res.message
    assert _close(res.cost, _lsa_cost(_dist(x, y)))
    res = solve_points(x, y, k=1, max_rounds=1, prices=np.zeros(60), dense_limit=10)
    assert res.status == "failed" and "dense_limit" in res.message


def test_nearly_dense_graph_hands_over_to_scipy():
    """Grid -> line: every vehicle's nearest slots are the same few; the graph fills up."""
    rng = np.random.default_rng(6)
    x = make_slots("grid", 150, spacing_m=8.0) + rng.normal(0.0, 0.5, size=(150, 3))
    y = make_slots("line", 150, spacing_m=8.0)
    res = solve_points(x, y)
    assert res.status == "fallback" and "solved densely" in res.message
    assert _close(res.cost, _lsa_cost(_dist(x, y)))
    sparse = solve_points(x, y, dense_limit=0)
    assert sparse.status == "ok" and _close(sparse.cost, res.cost)


def test_deterministic_bit_for_bit():
    rng = np.random.default_rng(8)
    y = make_slots("grid", 500, spacing_m=8.0)
    x = y + rng.normal(0.0, 6.0, size=y.shape)
    a = solve_points(x, y)
    b = solve_points(x.copy(), y.copy())
    np.testing.assert_array_equal(a.slot_of, b.slot_of)
    np.testing.assert_array_equal(a.prices, b.prices)
    assert a.cost == b.cost and a.augmentations == b.augmentations


# --------------------------------------------------------------------------- allocator


def test_allocator_points_and_matrix_agree_with_hungarian():
    rng = np.random.default_rng(2)
    offsets = make_slots("grid", 150, spacing_m=8.0)
    p = offsets + rng.normal(0.0, 4.0, size=offsets.shape) + [100.0, -40.0, 30.0]
    cost, _ = cost_matrix(p, offsets)
    best = make_allocator("hungarian").allocate(cost, None).cost
    alloc = make_allocator("exact-sparse")
    m = alloc.allocate(cost, None)
    pts = alloc.allocate_points(p - p.mean(axis=0), offsets, None)
    assert _close(m.cost, best) and _close(pts.cost, best)
    # x = p - centroid, y = offsets: the same arithmetic as cost_matrix, bit for bit
    assert pts.cost == cost[np.arange(150), pts.slot_of].sum()
    assert resolve_method("sparse-dp").allocator == "exact-sparse"


def test_allocator_warm_only_when_continuing_its_last_result():
    rng = np.random.default_rng(4)
    y = make_slots("grid", 200, spacing_m=8.0)
    x = y + rng.normal(0.0, 3.0, size=y.shape)
    alloc = make_allocator("exact-sparse")
    a = alloc.allocate_points(x, y, None)
    assert a.info["warm"] is False
    x1 = _moved(rng, x, 1.0)
    b = alloc.allocate_points(x1, y, a.slot_of)
    assert b.info["warm"] is True
    alive = np.arange(200) % 9 != 0
    c = alloc.allocate_points(x1[alive], y, b.slot_of[alive])  # survivors continue
    assert c.info["warm"] is True
    assert _close(c.cost, _lsa_cost(_dist(x1[alive], y)))
    other = rng.permutation(200)[: alive.sum()].astype(np.int64)
    d = alloc.allocate_points(x1[alive], y, other)  # not its last result: cold
    assert d.info["warm"] is False
    assert alloc.allocate_points(x1, y, None).info["warm"] is False


def test_allocator_rejects_bad_parameters():
    with pytest.raises(ValueError, match="k:"):
        make_allocator("exact-sparse", k=0)
    with pytest.raises(ValueError, match="switch_price:"):
        make_allocator("exact-sparse", switch_price=-1.0)
    with pytest.raises(ValueError, match="previous:"):
        make_allocator("exact-sparse").allocate_points(np.zeros((2, 3)), np.eye(3), [0, 0])


def test_ten_thousand_vehicles_smoke():
    """N = 10,000 without a dense matrix: cold, then warm after a ~1 m move; certified."""
    rng = np.random.default_rng(10)
    y = make_slots("grid", 10_000, spacing_m=8.0)
    x = y + rng.normal(0.0, 3.0, size=y.shape)
    alloc = make_allocator("exact-sparse")
    a = alloc.allocate_points(x, y, None)
    b = alloc.allocate_points(_moved(rng, x, 1.0), y, a.slot_of)
    for r in (a, b):
        _valid(r.slot_of, 10_000, 10_000)
        assert r.status == "ok" and r.info["certified"]
    assert b.info["warm"]


# --------------------------------------------------------------------------- cell list


@HYPOTHESIS
@given(
    s=st.integers(1, 40),
    d=st.sampled_from([1, 2, 3]),
    k=st.integers(1, 6),
    flat=st.booleans(),
    far=st.booleans(),
    seed=st.integers(0, 2**31 - 1),
)
def test_grid_knn_and_ball_equal_brute_force(s, d, k, flat, far, seed):
    rng = np.random.default_rng(seed)
    y = rng.uniform(-10.0, 10.0, size=(s, d))
    if flat:
        y[:, -1] = 3.0
    x = rng.uniform(-10.0, 10.0, size=(15, d)) * (20.0 if far else 1.0)
    k = min(k, s)
    g = SlotGrid(y)
    idx, kth = kern.grid_knn(x, g.y, g.lo, g.h, g.nc, g.cell_start, g.cell_pts, k)
    dist = _dist(x, y)
    ref = np.sort(dist, axis=1)[:, :k]
    np.testing.assert_allclose(np.take_along_axis(dist, idx, axis=1), ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(kth, ref[:, -1], rtol=0, atol=1e-12)
    radius = rng.uniform(0.0, 8.0, size=15)
    r, c = kern.grid_ball(x, np.arange(15, dtype=np.int64), radius, g.y, g.lo, g.h, g.nc,
                          g.cell_start, g.cell_pts)  # fmt: skip
    got = set(zip(r.tolist(), c.tolist(), strict=True))
    want = {(i, j) for i in range(15) for j in range(s) if dist[i, j] <= radius[i]}
    assert got == want


def _csr_reference(n, s, rows, cols, costs, prev, lam):
    """The candidate graph as NumPy builds it: a stable sort by row, sorted keys (the oracle)."""
    order = np.argsort(rows, kind="stable")
    r, col, c = rows[order], cols[order], costs[order]
    indptr = np.concatenate([[0], np.cumsum(np.bincount(r, minlength=n))])
    w = c + lam[r] * (col != prev[r])
    return indptr, col, c, w, r, np.sort(r * s + col)


@HYPOTHESIS
@given(
    n=st.integers(1, 30),
    s=st.integers(1, 50),
    per_row=st.integers(0, 45),
    n_add=st.integers(0, 200),
    seed=st.integers(0, 2**31 - 1),
)
def test_candidate_graph_kernels_equal_numpy(n, s, per_row, n_add, seed):
    """csr_build / csr_append give the graph of a stable sort by row over old then new edges,
    bit for bit (weights included), for any edge order and rows without edges."""
    rng = np.random.default_rng(seed)
    keys = rng.permutation(n * s)[: min(n * s, rng.integers(0, per_row * n + 1))]
    rows, cols = (keys // s).astype(np.int64), (keys % s).astype(np.int64)
    costs = rng.uniform(0.0, 50.0, size=len(keys))
    prev = rng.integers(-1, s, size=n).astype(np.int64)
    lam = rng.choice([0.0, 0.3, 7.5], size=n)
    switching = kern.Switching(prev, lam)
    got = kern.csr_build(n, s, kern.Edges(rows, cols, costs), switching)
    want = _csr_reference(n, s, rows, cols, costs, prev, lam)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(a, b)
    rest = np.setdiff1d(np.arange(n * s), keys)
    add = np.sort(rng.choice(rest, size=min(n_add, len(rest)), replace=False))  # by row, then col
    ar, ac = (add // s).astype(np.int64), (add % s).astype(np.int64)
    acost = rng.uniform(0.0, 50.0, size=len(add))
    got2 = kern.csr_append(got, s, kern.Edges(ar, ac, acost), switching)
    want2 = _csr_reference(n, s, np.concatenate([rows, ar]), np.concatenate([cols, ac]),
                           np.concatenate([costs, acost]), prev, lam)  # fmt: skip
    for a, b in zip(got2, want2, strict=True):
        np.testing.assert_array_equal(a, b)


def test_allocator_failed_status_still_returns_a_valid_assignment(monkeypatch):
    import dpafsa.allocation.sparse_assignment as sa

    rng = np.random.default_rng(9)
    y = rng.uniform(-50.0, 50.0, size=(40, 3))
    x = rng.uniform(-300.0, 300.0, size=(30, 3))
    real = sa.solve_points

    def starved(*args, **kwargs):
        return real(*args, **{**kwargs, "max_rounds": 1, "dense_limit": 0})

    monkeypatch.setattr(sa, "solve_points", starved)
    res = make_allocator("exact-sparse", k=1).allocate_points(x, y, None)
    assert res.status == "failed" and "dense_limit" in res.message
    _valid(res.slot_of, 30, 40)
    assert res.cost == pytest.approx(_dist(x, y)[np.arange(30), res.slot_of].sum(), rel=1e-12)


def test_bench_scale_rows_small():
    """The benchmark functions run and report exactness (timings are not asserted)."""
    from dpafsa.bench.scale import bench_scale, sa_at_scale

    (row,) = bench_scale([100], repeats=1)
    assert row["n"] == 100 and row["exact"] is True and row["certified"] is True
    assert row["scipy_ms"] > 0 and row["change_status"] in ("ok", "fallback")
    rows = sa_at_scale([8, 16], trials=1)
    assert {(r["schedule"], r["situation"]) for r in rows if r["n"] == 16} == {
        (s, sit) for s in ("paper", "scaled") for sit in ("start", "shuffled", "steady")
    }
    assert all(r["gap_pct_mean"] >= -1e-9 for r in rows)  # SA never beats the optimum
