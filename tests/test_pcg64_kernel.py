"""numba PCG64 (allocation/pcg64.py) against NumPy's Generator: one stream across both."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numba import njit

from dpafsa.allocation.pcg64 import (
    export_state,
    import_state,
    integers_int64,
    next_uint32,
    random_raw,
)


@njit(cache=True)
def _kernel_draws(state, kinds, lows, highs):
    out = np.empty(kinds.shape[0], dtype=np.int64)
    for a in range(kinds.shape[0]):
        if kinds[a] == 0:
            out[a] = np.int64(random_raw(state))
        elif kinds[a] == 1:
            out[a] = np.int64(next_uint32(state))
        else:
            out[a] = integers_int64(state, lows[a], highs[a])
    return out


def _numpy_draw(rng, kind, low, high):
    if kind == 0:
        return int(np.int64(np.uint64(rng.bit_generator.random_raw())))
    if kind == 1:
        return int(rng.integers(0, 2**32, dtype=np.uint32))
    return int(rng.integers(low, high))


_BOUNDS = st.sampled_from(
    [(0, 2**63 - 1), (0, 1), (0, 2), (0, 7), (-5, 5), (0, 2**32), (0, 2**32 - 1),
     (0, 2**32 + 1), (0, 3 * 2**61), (-(2**62), 2**62), (10, 11), (0, 1000)]
)  # fmt: skip


@settings(max_examples=150, deadline=None)
@given(
    st.integers(0, 2**64 - 1),
    st.lists(st.tuples(st.booleans(), st.integers(0, 2), _BOUNDS), min_size=1, max_size=40),
    st.integers(0, 3),
)
def test_interleaved_stream_equals_numpy(seed, plan, warm):
    ref = np.random.default_rng(seed)
    rng = np.random.default_rng(seed)
    for _ in range(warm):  # start with the 32-bit buffer full or empty
        ref.integers(0, 2**32, dtype=np.uint32)
        rng.integers(0, 2**32, dtype=np.uint32)
    expected = [_numpy_draw(ref, k, lo, hi) for _, k, (lo, hi) in plan]
    got = []
    a = 0
    while a < len(plan):  # runs of kernel draws between NumPy draws
        in_kernel = plan[a][0]
        b = a
        while b < len(plan) and plan[b][0] == in_kernel:
            b += 1
        run = plan[a:b]
        if in_kernel:
            state = export_state(rng)
            kinds = np.array([k for _, k, _ in run], dtype=np.int64)
            lows = np.array([lo for _, _, (lo, _) in run], dtype=np.int64)
            highs = np.array([hi for _, _, (_, hi) in run], dtype=np.int64)
            got += _kernel_draws(state, kinds, lows, highs).tolist()
            import_state(rng, state)
        else:
            got += [_numpy_draw(rng, k, lo, hi) for _, k, (lo, hi) in run]
        a = b
    assert got == expected
    assert rng.bit_generator.state == ref.bit_generator.state


def test_state_round_trip_keeps_the_32_bit_buffer():
    rng = np.random.default_rng(np.random.SeedSequence(7, spawn_key=(3,)))
    rng.integers(0, 2**32, dtype=np.uint32)
    before = rng.bit_generator.state
    assert before["has_uint32"] == 1
    import_state(rng, export_state(rng))
    assert rng.bit_generator.state == before


def test_other_bit_generators_are_refused():
    with pytest.raises(TypeError, match="PCG64"):
        export_state(np.random.Generator(np.random.Philox(1)))
