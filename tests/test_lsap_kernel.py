"""The numba LSAP (allocation/_lsap.py) against SciPy's linear_sum_assignment, tie for tie."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linear_sum_assignment

from dpafsa.allocation._lsap import LSAP_INFEASIBLE, LSAP_INVALID, LSAP_OK, lsap


def _same_as_scipy(cost: np.ndarray) -> None:
    rows, cols = linear_sum_assignment(cost)
    status, r, c = lsap(cost)
    assert status == LSAP_OK
    np.testing.assert_array_equal(r, rows)
    np.testing.assert_array_equal(c, cols)


@st.composite
def _matrices(draw, max_side=9, integer=True):
    nr = draw(st.integers(0, max_side))
    nc = draw(st.integers(0, max_side))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    if integer:
        hi = draw(st.integers(1, 4))  # few distinct values: many ties
        return rng.integers(0, hi, size=(nr, nc)).astype(np.float64)
    return rng.normal(size=(nr, nc)) * draw(st.sampled_from([1e-3, 1.0, 1e6]))


@settings(max_examples=300, deadline=None)
@given(_matrices())
def test_integer_costs_with_ties_match_scipy(cost):
    _same_as_scipy(cost)


@settings(max_examples=150, deadline=None)
@given(_matrices(max_side=12, integer=False))
def test_real_costs_match_scipy(cost):
    _same_as_scipy(cost)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 40), st.integers(0, 3))
def test_larger_rectangular_both_ways(seed, n, extra):
    rng = np.random.default_rng(seed)
    cost = np.round(rng.uniform(0, 5, size=(n, n + extra)), 1)
    _same_as_scipy(cost)
    _same_as_scipy(np.ascontiguousarray(cost.T))


def test_constant_matrix_is_identity_and_n1():
    _same_as_scipy(np.ones((5, 5)))
    _same_as_scipy(np.ones((1, 7)))
    _same_as_scipy(np.ones((7, 1)))
    _same_as_scipy(np.zeros((0, 4)))
    _same_as_scipy(np.zeros((4, 0)))


@pytest.mark.parametrize("bad", [np.nan, -np.inf])
@pytest.mark.parametrize("shape", [(3, 3), (2, 4), (4, 2)])
def test_invalid_entries_are_a_status_where_scipy_raises(bad, shape):
    cost = np.arange(np.prod(shape), dtype=np.float64).reshape(shape)
    cost[1, 1] = bad
    with pytest.raises(ValueError, match="invalid numeric entries"):
        linear_sum_assignment(cost)
    status, r, c = lsap(cost)
    assert status == LSAP_INVALID and r.size == 0 and c.size == 0


@pytest.mark.parametrize("transpose", [False, True])
def test_infeasible_is_a_status_where_scipy_raises(transpose):
    cost = np.array([[1.0, np.inf, np.inf], [2.0, np.inf, np.inf], [3.0, 1.0, 2.0]])
    if transpose:
        cost = np.ascontiguousarray(cost.T)
    with pytest.raises(ValueError, match="infeasible"):
        linear_sum_assignment(cost)
    status, r, c = lsap(cost)
    assert status == LSAP_INFEASIBLE and r.size == 0


@settings(max_examples=80, deadline=None)
@given(_matrices(max_side=6), st.data())
def test_some_inf_entries_match_scipy_or_both_infeasible(cost, data):
    mask = data.draw(st.lists(st.booleans(), min_size=cost.size, max_size=cost.size))
    cost = cost.copy()
    cost.ravel()[np.asarray(mask, dtype=bool)] = np.inf
    try:
        rows, cols = linear_sum_assignment(cost)
    except ValueError:
        assert lsap(cost)[0] == LSAP_INFEASIBLE
        return
    status, r, c = lsap(cost)
    assert status == LSAP_OK
    np.testing.assert_array_equal(r, rows)
    np.testing.assert_array_equal(c, cols)
