"""The companion's session: state assembly (``Session.state_enu``'s kernel) against its
NumPy definition, and the batch-packed setpoints against pymavlink's per-link frames."""

from __future__ import annotations

import socket

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dpafsa.hil.companion.config import CompanionConfig
from dpafsa.hil.companion.session import Session, extrapolate_states
from dpafsa.hil.frames import enu_to_ned, ned_to_enu
from dpafsa.hil.mavlink.batch import BATCH_MIN_FRAMES
from dpafsa.hil.mavlink.codec import MavCodec
from dpafsa.hil.mavlink.dialect import mavlink
from dpafsa.hil.mavlink.modes import TYPE_MASK_VELOCITY, TYPE_MASK_VELOCITY_YAW
from dpafsa.hil.mavlink.ports import LinkSpec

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


@pytest.mark.parametrize("yaw", [False, True])
def test_batch_packed_setpoints_are_pymavlinks_frames(yaw) -> None:
    """Session.send_velocities for a fleet (the batch path: payload rows kept between
    calls) sends per link the bytes pymavlink packs for the same setpoint, call after
    call, with fewer links (a vehicle lost) and a fast and a non-finite row."""
    n = BATCH_MIN_FRAMES + 2
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    port = sink.getsockname()[1]
    links = tuple(LinkSpec("udpout", "127.0.0.1", port) for _ in range(n))
    ses = Session(CompanionConfig(links=links, rate_hz=50.0, yaw=yaw), v_max_mps=8.0)
    try:
        refs = {}
        for ln in ses.links:
            ln.sysid, ln.compid, ln.clock_offset_s = 10 + ln.idx, 1 + ln.idx % 2, 0.25 * ln.idx
            refs[ln.transport.local_address[1]] = (ln, MavCodec(ses.cfg.sysid, ses.cfg.compid))
        ses.yaw_ned[:] = np.linspace(-3.0, 3.0, n)
        rng = np.random.default_rng(5)
        sink.settimeout(2.0)
        for call, k in enumerate((n, n, n - 1)):
            v = rng.normal(size=(n, 3)) * 3.0
            v[1] = [20.0, 0.0, 0.0]  # clipped onto v_max
            v[2, 0] = np.nan  # a hold
            t_tick = 3.0 + 0.02 * call
            sending = ses.links[:k]
            ses.send_velocities(sending, v, t_tick)
            for _ in sending:
                data, (_, src) = sink.recvfrom(4096)
                ln, ref = refs[src]
                row = v[ln.idx] if np.all(np.isfinite(v[ln.idx])) else np.zeros(3)
                speed = float(np.linalg.norm(row))
                if speed > 8.0:
                    row = row * (8.0 / speed * (1 - 1e-9))
                vn = enu_to_ned(row)
                msg = ref.factory.set_position_target_local_ned_encode(
                    int((t_tick + ln.clock_offset_s) * 1000) & 0xFFFFFFFF,
                    ln.sysid,
                    ln.compid,
                    mavlink.MAV_FRAME_LOCAL_NED,
                    TYPE_MASK_VELOCITY_YAW if yaw else TYPE_MASK_VELOCITY,
                    0.0, 0.0, 0.0, float(vn[0]), float(vn[1]), float(vn[2]),
                    0.0, 0.0, 0.0, float(ses.yaw_ned[ln.idx]) if yaw else 0.0, 0.0,
                )  # fmt: skip
                assert data == ref.encode(msg)
        assert ses.counters["clipped_setpoints"] == 3 and ses.counters["nonfinite_setpoints"] == 3
    finally:
        ses.close()
        sink.close()
