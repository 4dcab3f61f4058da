"""MAVLink 2 codec: framing, rejection counters, signing, mode encodings (dpafsa.hil.mavlink)."""

from __future__ import annotations

import pytest

from dpafsa.hil.mavlink import (
    TYPE_MASK_VELOCITY,
    TYPE_MASK_VELOCITY_YAW,
    MavCodec,
    load_signing_key,
    mavlink,
    px4_custom_mode,
    px4_mode_parts,
    split_frames,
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


def test_split_frames_stream_mode_keeps_partial_frame() -> None:
    tx = MavCodec(1, 1)
    a = _hb(tx)
    frames, n_bad, consumed = split_frames(a + a[:5], stream=True)
    assert len(frames) == 1 and n_bad == 0 and consumed == len(a)
    rx = MavCodec(2, 1)
    assert len(rx.decode_stream(a[:4])) == 0
    assert len(rx.decode_stream(a[4:] + a)) == 2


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
