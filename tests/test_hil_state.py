"""The companion's state assembly (``Session.state_enu``'s kernel) against its NumPy definition."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dpafsa.hil.companion.session import extrapolate_states
from dpafsa.hil.frames import ned_to_enu

DT = 0.02
TIMEOUT = 1.0


def _numpy_states(p_ned, v_ned, t_lpn, offset, origin, t_tick):
    """p, v, age and the stale count by array operations: the latest sample in ENU plus
    its local origin, extrapolated with its velocity over its age when that is in
    (0, timeout]; zero state and infinite age for a vehicle never heard from."""
    have = ~np.isnan(t_lpn)
    p = ned_to_enu(p_ned) + origin
    v = ned_to_enu(v_ned)
    age = np.where(have, t_tick - (t_lpn - offset), np.inf)
    ahead = have & (age > 0) & (age <= TIMEOUT)
    p[ahead] += v[ahead] * age[ahead, None]
    stale = int(np.count_nonzero(ahead & (age > 1.5 * DT)))
    p[~have] = 0.0
    v[~have] = 0.0
    return p, v, age, stale


_x = st.floats(-1e4, 1e4, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    rows=st.lists(
        st.tuples(
            st.lists(_x, min_size=6, max_size=6),  # p_ned, v_ned
            st.one_of(st.none(), st.floats(0.0, 1e4)),  # sample time (None: never heard)
            st.sampled_from([0.0, -2.5, 3.25]),  # clock offset
            st.lists(_x, min_size=3, max_size=3),  # origin
        ),
        min_size=1,
        max_size=12,
    ),
    dt_tick=st.sampled_from([-0.5, 0.0, 0.005, 0.02, 0.04, 0.99, 1.0, 1.5, 40.0]),
)
def test_extrapolated_states_are_their_numpy_definition(rows, dt_tick) -> None:
    n = len(rows)
    lpn = np.array([r[0] for r in rows], dtype=np.float64)
    t_lpn = np.array([np.nan if r[1] is None else r[1] for r in rows])
    offset = np.array([r[2] for r in rows])
    origin = np.array([r[3] for r in rows], dtype=np.float64)
    t_tick = float(np.nanmax(t_lpn - offset)) + dt_tick if np.any(~np.isnan(t_lpn)) else 1.0
    want = _numpy_states(lpn[:, :3], lpn[:, 3:], t_lpn, offset, origin, t_tick)
    p, v, age = np.empty((n, 3)), np.empty((n, 3)), np.empty(n)
    pv = ned_to_enu(lpn.reshape(n, 2, 3))
    stale = extrapolate_states(pv, origin, t_lpn, offset, t_tick, TIMEOUT, 1.5 * DT, p, v, age)
    for got, exp in zip((p, v, age), want[:3], strict=True):
        np.testing.assert_array_equal(got, exp)
    assert stale == want[3]
