"""Batch MAVLink codec (dpafsa.hil.mavlink.batch) against pymavlink on the same bytes.

Differential: random field values, ids and sequence numbers; mixed datagram
streams with garbage, truncated frames, flipped CRC bytes, signed frames and
messages outside the hot set.  The batch path must give exactly the messages
and the counters of the per-datagram framer (:class:`MavCodec`).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dpafsa.hil.mavlink.batch import (
    HOT_RX_MESSAGES,
    BatchDecoder,
    MessageLayout,
    crc_x25_rows,
    decode_datagrams,
    encode_frames,
)
from dpafsa.hil.mavlink.codec import MavCodec
from dpafsa.hil.mavlink.dialect import mavlink

DECODER = BatchDecoder()
SPT = MessageLayout.of("SET_POSITION_TARGET_LOCAL_NED")

_INT_RANGES = {
    "u1": (0, 255),
    "i1": (-128, 127),
    "u2": (0, 2**16 - 1),
    "i2": (-(2**15), 2**15 - 1),
    "u4": (0, 2**32 - 1),
    "i4": (-(2**31), 2**31 - 1),
    "u8": (0, 2**64 - 1),
    "i8": (-(2**63), 2**63 - 1),
}


def _value(kind: str):
    if kind in ("f4", "f8"):
        width = 32 if kind == "f4" else 64
        return st.floats(width=width, allow_nan=True, allow_infinity=True)
    lo, hi = _INT_RANGES[kind]
    return st.one_of(st.just(0), st.integers(lo, hi))  # zeros: trailing-zero trimming


@st.composite
def hot_message(draw, names=HOT_RX_MESSAGES):
    """(name, {field: value}) of a random hot message, every field drawn."""
    name = draw(st.sampled_from(names))
    lay = MessageLayout.of(name)
    vals = {f: draw(_value(lay.dtype[f].str[1:])) for f in lay.fieldnames}
    return name, vals


def _pack(codec: MavCodec, name: str, vals: dict) -> bytes:
    cls = mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{name}")]
    msg = cls(*[vals[f] for f in cls.fieldnames])  # constructor takes XML order
    return codec.encode(msg)


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def _fields(msg) -> tuple:
    h = msg.get_header()
    lay = MessageLayout.of(msg.get_type())
    return (msg.get_type(), h.srcSystem, h.srcComponent, h.seq), [
        getattr(msg, f) for f in lay.fieldnames
    ]


def _assert_same_messages(batch: list, ref: list) -> None:
    assert len(batch) == len(ref)
    for got, want in zip(batch, ref, strict=True):
        if got.get_type() not in HOT_RX_MESSAGES:
            assert got.get_type() == want.get_type()
            continue
        (gh, gv), (wh, wv) = _fields(got), _fields(want)
        assert gh == wh
        assert all(_same(x, y) for x, y in zip(gv, wv, strict=True)), (gv, wv)


def test_crc_matches_pymavlink_x25() -> None:
    from pymavlink.mavutil import x25crc

    rng = np.random.default_rng(0)
    rows = rng.integers(0, 256, size=(40, 70), dtype=np.uint8)
    nb = rng.integers(0, 71, size=40)
    got = crc_x25_rows(rows, nb)
    want = [x25crc(bytes(rows[k, : nb[k]])).crc for k in range(40)]
    assert got.tolist() == want


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    msgs=st.lists(hot_message(), min_size=1, max_size=12),
    sysid=st.integers(1, 255),
    compid=st.integers(1, 255),
    seq0=st.integers(0, 255),
)
def test_decoder_equals_pymavlink_on_random_fields(msgs, sysid, compid, seq0) -> None:
    tx = MavCodec(sysid, compid)
    tx.factory.seq = seq0
    data = [_pack(tx, name, vals) for name, vals in msgs]
    assert all(DECODER.eligible(d) for d in data)
    fast = DECODER.decode(data)
    ref = MavCodec(250, 191)
    for d, got in zip(data, fast, strict=True):
        (want,) = ref.decode_datagram(d)
        _assert_same_messages([got], [want])


def _garbage(draw) -> bytes:
    return draw(st.binary(min_size=0, max_size=80))


@st.composite
def hostile_datagrams(draw):
    """Datagrams of a hostile link: valid hot frames, foreign ids, non-hot messages,
    garbage, truncated frames, flipped bytes, two frames in one datagram, signed frames."""
    tx = MavCodec(draw(st.integers(1, 255)), 1)
    other = MavCodec(draw(st.integers(1, 255)), draw(st.integers(1, 255)))
    signed = MavCodec(7, 1, signing_key=bytes(range(32)))
    out = []
    for _ in range(draw(st.integers(1, 14))):
        kind = draw(
            st.sampled_from(
                ["ok", "ok", "foreign", "cold", "garbage", "truncate", "flip", "two", "signed"]
            )
        )
        name, vals = draw(hot_message())
        frame = _pack(other if kind == "foreign" else tx, name, vals)
        if kind == "cold":
            frame = tx.encode(tx.factory.command_ack_encode(400, 0, 0, 0, 250, 191))
        elif kind == "garbage":
            frame = _garbage(draw)
        elif kind == "truncate":
            frame = frame[: draw(st.integers(0, len(frame) - 1))]
        elif kind == "flip":
            i = draw(st.integers(0, len(frame) - 1))
            frame = frame[:i] + bytes([frame[i] ^ draw(st.integers(1, 255))]) + frame[i + 1 :]
        elif kind == "two":
            frame = frame + _pack(tx, *draw(hot_message()))
        elif kind == "signed":
            frame = _pack(signed, name, vals)
        out.append(frame)
    return out


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(datagrams=hostile_datagrams())
def test_batch_path_equals_the_framer_on_hostile_traffic(datagrams) -> None:
    """Same messages and the same rejection counters as decoding datagram by datagram."""
    batch_codec, ref_codec = MavCodec(250, 191), MavCodec(250, 191)
    got = decode_datagrams(DECODER, [(batch_codec, d, False) for d in datagrams], min_batch=1)
    want = [ref_codec.decode_datagram(d) for d in datagrams]
    for g, w in zip(got, want, strict=True):
        _assert_same_messages(g, w)
    assert batch_codec.counters.to_dict() == ref_codec.counters.to_dict()


def test_a_wrong_crc_is_not_decoded_by_the_batch_path() -> None:
    tx = MavCodec(3, 1)
    frame = bytearray(tx.encode(tx.factory.local_position_ned_encode(5, 1, 2, 3, 4, 5, 6)))
    frame[-1] ^= 0x55
    assert DECODER.eligible(bytes(frame)) and DECODER.decode([bytes(frame)]) == [None]
    codec = MavCodec(250, 191)
    assert decode_datagrams(DECODER, [(codec, bytes(frame), False)], min_batch=1) == [[]]
    assert codec.counters.bad_data == 1 and codec.counters.rx_messages == 0


def test_signing_links_and_streams_bypass_the_batch_path() -> None:
    key = bytes(range(32))
    tx = MavCodec(3, 1)
    frame = tx.encode(tx.factory.local_position_ned_encode(5, 1, 2, 3, 4, 5, 6))
    strict = MavCodec(250, 191, signing_key=key)  # unsigned frames are refused here
    assert decode_datagrams(DECODER, [(strict, frame, False)], min_batch=1) == [[]]
    assert strict.counters.unsigned_rejected == 1
    stream = MavCodec(250, 191)
    half = len(frame) // 2
    items = [(stream, frame[:half], True), (stream, frame[half:], True)]
    out = decode_datagrams(DECODER, items, min_batch=1)
    assert out[0] == [] and out[1][0].get_type() == "LOCAL_POSITION_NED"


f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


@settings(max_examples=150, deadline=None)
@given(
    rows=st.lists(
        st.tuples(
            st.integers(0, 2**32 - 1),  # time_boot_ms
            st.integers(0, 255),  # target system
            st.integers(0, 255),  # target component
            st.sampled_from([3527, 2503, 0]),
            f32,
            f32,
            f32,
            st.one_of(st.just(0.0), f32),  # yaw
            st.integers(0, 255),  # seq
        ),
        min_size=1,
        max_size=20,
    ),
    sysid=st.integers(1, 255),
    compid=st.integers(1, 255),
)
def test_encoder_writes_pymavlinks_bytes(rows, sysid, compid) -> None:
    cols = list(zip(*rows, strict=True))
    k = len(rows)
    zeros = np.zeros(k)
    fields = {f: zeros for f in SPT.fieldnames}
    fields.update(
        time_boot_ms=np.array(cols[0], dtype=np.uint32),
        target_system=np.array(cols[1]),
        target_component=np.array(cols[2]),
        coordinate_frame=np.full(k, mavlink.MAV_FRAME_LOCAL_NED),
        type_mask=np.array(cols[3]),
        vx=np.array(cols[4]),
        vy=np.array(cols[5]),
        vz=np.array(cols[6]),
        yaw=np.array(cols[7]),
    )
    frames = encode_frames(SPT, fields, seq=np.array(cols[8]), sysid=sysid, compid=compid)
    for row, frame in zip(rows, frames, strict=True):
        tb, ts, tc, mask, vx, vy, vz, yaw, seq = row
        ref = MavCodec(sysid, compid)
        ref.factory.seq = seq
        msg = ref.factory.set_position_target_local_ned_encode(
            tb, ts, tc, mavlink.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, vx, vy, vz, 0, 0, 0, yaw, 0
        )
        assert frame == ref.encode(msg)


def test_bench_fleet_codec_rows_have_the_yardstick_of_the_same_run() -> None:
    from dpafsa.hil.bench import bench_fleet

    (row,) = bench_fleet((3,), flights=False, rounds=1)
    assert row["name"] == "hil_fleet_codec_n3" and row["unit"] == "ms per 50 Hz cycle"
    assert row["median"] > 0 and row["yardstick_value"] > 0
    assert row["ratio"] == row["yardstick_value"] / row["median"]
    # per vehicle and second: 50 + 10 + 10 + 5 + 5 + 2 + 1 + 1 + 1 = 85 datagrams
    assert row["datagrams_per_cycle"] == 3 * 85 / 50


def test_payloads_kept_between_calls_encode_as_fresh_fields() -> None:
    """encode_payloads on the bytes of a structured array written in place (the
    companion's setpoint rows) gives encode_frames' bytes each time; anything but
    (K, size) uint8 rows is refused."""
    from dpafsa.hil.mavlink.batch import encode_payloads

    rng = np.random.default_rng(3)
    buf = np.zeros(6, dtype=SPT.dtype)
    raw = buf.view(np.uint8).reshape(6, SPT.size)
    for k in (6, 2, 5):
        fields = {f: np.zeros(k) for f in SPT.fieldnames}
        fields.update(
            time_boot_ms=rng.integers(0, 2**32, k),
            target_system=rng.integers(0, 256, k),
            type_mask=np.full(k, 3527),
            vx=rng.normal(size=k),
            vz=np.where(rng.random(k) < 0.5, 0.0, rng.normal(size=k)),
        )
        rows = buf[:k]
        for f in SPT.fieldnames:
            rows[f] = fields[f]
        seq = rng.integers(0, 256, k)
        want = encode_frames(SPT, fields, seq=seq, sysid=250, compid=191)
        assert encode_payloads(SPT, raw[:k], seq=seq, sysid=250, compid=191) == want
    for bad in (buf[:2], raw[:2, :-1], raw[:3]):
        with pytest.raises(ValueError, match="payloads: expected"):
            encode_payloads(SPT, bad, seq=np.zeros(2), sysid=1, compid=1)
