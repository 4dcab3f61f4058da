"""MAVLink 2 codec: framing, rejection counters, signing, mode encodings (dpafsa.hil.mavlink)."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dpafsa.hil.mavlink.codec import MavCodec, load_signing_key
from dpafsa.hil.mavlink.dialect import mavlink
from dpafsa.hil.mavlink.modes import (
    TYPE_MASK_VELOCITY,
    TYPE_MASK_VELOCITY_YAW,
    px4_custom_mode,
    px4_mode_parts,
    type_mask_fields,
)

KEY = bytes(range(32))


def _hb(codec: MavCodec) -> bytes:
    return codec.encode(codec.factory.heartbeat_encode(2, 12, 1, 0, 3))


def test_round_trip_is_mavlink2_with_ids() -> None:
    tx, rx = MavCodec(7, 1), MavCodec(250, 191)
    data = tx.encode(tx.factory.local_position_ned_encode(1234, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3))
    assert data[0] == 0xFD  # MAVLink 2 magic
    (msg,) = rx.decode_datagram(data)
    assert msg.get_type() == "LOCAL_POSITION_NED"
    assert msg.get_header().srcSystem == 7 and msg.get_header().srcComponent == 1
    assert (msg.time_boot_ms, msg.z) == (1234, -3.0)
    assert rx.counters.rx_messages == 1 and rx.counters.rejected == 0


def test_several_frames_in_one_datagram_and_garbage_between() -> None:
    tx, rx = MavCodec(1, 1), MavCodec(2, 1)
    a, b = _hb(tx), _hb(tx)
    msgs = rx.decode_datagram(b"\x00\x01junk" + a + b"\xaa\xbb" + b)
    assert len(msgs) == 2
    assert rx.counters.bad_data == 2  # two runs of garbage


def test_truncated_bad_crc_and_unknown_id_are_counted_not_raised() -> None:
    tx, rx = MavCodec(1, 1), MavCodec(2, 1)
    good = _hb(tx)
    assert rx.decode_datagram(good[:-3]) == []  # truncated
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    assert rx.decode_datagram(bytes(bad_crc)) == []
    unknown = bytearray(good)
    unknown[7:10] = (60000).to_bytes(3, "little")  # no such message id in common
    assert rx.decode_datagram(bytes(unknown)) == []
    c = rx.counters
    assert c.bad_data == 2 and c.unknown_msgid == 1 and c.rx_messages == 0


def test_stream_mode_keeps_a_partial_frame_for_the_next_read() -> None:
    tx = MavCodec(1, 1)
    a = _hb(tx)
    rx = MavCodec(2, 1)
    assert len(rx.decode_stream(a + a[:5])) == 1
    assert len(rx.decode_stream(a[5:])) == 1
    assert len(rx.decode_stream(a[:4])) == 0
    assert len(rx.decode_stream(a[4:] + a)) == 2
    assert rx.counters.bad_data == 0


def test_a_stray_magic_byte_does_not_swallow_the_frames_behind_it() -> None:
    tx = MavCodec(1, 1)
    good = [_hb(tx) for _ in range(3)]
    # 0xFD, length 255, not signed: a "frame" of 267 bytes that covers all three
    stray = bytes([0xFD, 255, 0]) + b"\x00" * 4
    rx = MavCodec(2, 1)
    assert len(rx.decode_datagram(stray + b"".join(good))) == 3
    assert rx.counters.bad_data == 1
    rx = MavCodec(2, 1)  # on a stream the candidate waits for its 267 bytes, then fails
    assert rx.decode_stream(stray + b"".join(good)) == []
    got = rx.decode_stream(b"".join(_hb(tx) for _ in range(10)))  # 210 more bytes
    assert len(got) == 13 and rx.counters.bad_data == 1


def test_signing_accepts_good_and_rejects_unsigned_wrong_key_and_replay() -> None:
    signer = MavCodec(1, 1, signing_key=KEY, link_id=3)
    rx = MavCodec(2, 1, signing_key=KEY)
    good = _hb(signer)
    assert good[2] & 0x01  # signed flag
    assert len(rx.decode_datagram(good)) == 1
    assert rx.decode_datagram(good) == []  # the same packet again: replay
    assert rx.decode_datagram(_hb(MavCodec(1, 1))) == []  # unsigned
    assert rx.decode_datagram(_hb(MavCodec(1, 1, signing_key=bytes(32)))) == []  # other key
    c = rx.counters
    assert (c.rx_messages, c.replay_rejected, c.unsigned_rejected, c.bad_signature) == (1, 1, 1, 1)


def test_forged_future_timestamp_does_not_lock_out_the_real_sender() -> None:
    """pymavlink stores a stream's timestamp before checking the signature; we do not."""
    signer = MavCodec(1, 1, signing_key=KEY)
    rx = MavCodec(2, 1, signing_key=KEY)
    forged = bytearray(_hb(signer))
    forged[-12:-6] = (2**47).to_bytes(6, "little")  # far future, signature now wrong
    assert rx.decode_datagram(bytes(forged)) == []
    assert len(rx.decode_datagram(_hb(signer))) == 1
    assert rx.counters.bad_signature == 1


def test_unsigned_receiver_accepts_signed_and_notes_it() -> None:
    rx = MavCodec(2, 1)
    assert len(rx.decode_datagram(_hb(MavCodec(1, 1, signing_key=KEY)))) == 1
    assert rx.counters.signed_unchecked == 1


def test_load_signing_key_formats(tmp_path) -> None:
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    hexf = tmp_path / "hex.key"
    hexf.write_text(KEY.hex() + "\n")
    assert load_signing_key(raw) == KEY == load_signing_key(hexf)
    bad = tmp_path / "bad.key"
    bad.write_text("too short")
    with pytest.raises(ValueError, match="32 raw bytes or 64 hex digits"):
        load_signing_key(bad)
    with pytest.raises(ValueError, match="cannot be read"):
        load_signing_key(tmp_path / "missing.key")


def test_codec_argument_checks() -> None:
    with pytest.raises(ValueError, match="sysid"):
        MavCodec(0, 1)
    with pytest.raises(ValueError, match="32 bytes"):
        MavCodec(1, 1, signing_key=b"short")


def test_px4_custom_mode_and_type_masks() -> None:
    assert px4_custom_mode(6) == 6 << 16 == 393216  # OFFBOARD
    assert px4_mode_parts(px4_custom_mode(4, 3)) == (4, 3)  # AUTO.LOITER
    vel = type_mask_fields(TYPE_MASK_VELOCITY)
    assert vel == {"position": False, "velocity": True, "acceleration": False, "yaw": False}
    assert type_mask_fields(TYPE_MASK_VELOCITY_YAW)["yaw"] is True
    assert mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED == 1


def _genuine_stream(n: int) -> tuple[MavCodec, list[bytes]]:
    tx = MavCodec(1, 1)
    f = tx.factory
    frames = []
    for k in range(n):
        if k % 3 == 0:
            msg = f.local_position_ned_encode(20 * k, 1.0 * k, -2.0, -3.0, 0.1, 0.2, 0.3)
        elif k % 3 == 1:
            msg = f.heartbeat_encode(2, 12, 129, 6 << 16, 4)
        else:
            msg = f.attitude_encode(20 * k, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
        frames.append(tx.encode(msg))
    return tx, frames


_garbage = st.lists(
    st.one_of(st.binary(min_size=1, max_size=40), st.sampled_from([b"\xfd", b"\xfe", b"\xfd\xff"])),
    max_size=4,
).map(b"".join)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    garbage=st.lists(_garbage, min_size=13, max_size=13),
    cuts=st.lists(st.integers(min_value=1, max_value=120), min_size=1, max_size=40),
)
def test_stream_property_garbage_and_chunking_lose_no_genuine_frame(garbage, cuts) -> None:
    """Property: garbage (with stray magic bytes) between the frames of a TCP stream, cut
    into arbitrary reads, costs no genuine frame once the stream has moved on."""
    _, frames = _genuine_stream(12)
    # the tail garbage is followed by enough genuine bytes (> 280) to resolve any stray candidate
    _, flush = _genuine_stream(15)
    data = b"".join(g + fr for g, fr in zip(garbage, frames, strict=False)) + garbage[-1]
    data += b"".join(flush)
    rx = MavCodec(2, 1)
    got, pos, k = [], 0, 0
    while pos < len(data):
        step = cuts[k % len(cuts)]
        got += rx.decode_stream(data[pos : pos + step])
        pos, k = pos + step, k + 1
    seqs = [m.get_seq() for m in got if m.get_header().srcSystem == 1]
    # every genuine frame, in order, the flush (a second sender restarting at seq 0) too
    assert seqs == list(range(12)) + list(range(15))


@settings(max_examples=150, deadline=None)
@given(pre=_garbage, mid=_garbage, post=_garbage)
def test_datagram_property_garbage_around_frames_loses_none(pre, mid, post) -> None:
    _, (a, b) = _genuine_stream(2)
    rx = MavCodec(2, 1)
    got = rx.decode_datagram(pre + a + mid + b + post)
    assert [m.get_seq() for m in got if m.get_header().srcSystem == 1] == [0, 1]
    assert rx.counters.bad_data <= 3
