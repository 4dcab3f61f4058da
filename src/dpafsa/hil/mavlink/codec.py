"""MAVLink 2 encoding, framing, decoding and signing for the HIL links.

This module (with the rest of :mod:`dpafsa.hil`) is the only place that
imports pymavlink.  It uses the *common* dialect in its MAVLink 2 form.

Decoding is done per datagram with an explicit framer instead of pymavlink's
byte-stream parser: a UDP datagram is a unit, so garbage or a truncated
packet in one datagram can never swallow the start of the next one, and every
rejected run of bytes is counted.  A candidate frame that fails its CRC rejects
only its first byte (scanning resumes right after it), so on a TCP stream too
a stray magic byte costs no genuine frame.  Signatures (MAVLink 2 message signing) are checked
here rather than by pymavlink because pymavlink records a stream's timestamp
*before* it verifies the signature, which lets one forged packet with a large
timestamp lock out the genuine sender.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from dpafsa.hil.mavlink.dialect import mavlink

__all__ = [
    "MavCodec",
    "LinkCounters",
    "load_signing_key",
    "signing_timestamp_now",
]

_V1, _V2 = 0xFE, 0xFD
_SIGNED = 0x01
_SIG_LEN = 13
_EPOCH_2015_S = 1420070400.0


def signing_timestamp_now() -> int:
    """MAVLink 2 signing timestamp: units of 10 microseconds since 2015-01-01 UTC."""
    return int((time.time() - _EPOCH_2015_S) * 1e5)


def load_signing_key(path: str | os.PathLike[str]) -> bytes:
    """Read a 32-byte MAVLink 2 signing key.

    The file holds either exactly 32 raw bytes, or 64 hexadecimal digits
    (surrounding whitespace allowed).
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ValueError(f"signing key file {str(p)!r} cannot be read: {exc.strerror}") from None
    if len(raw) == 32:
        return raw
    text = raw.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise ValueError(
        f"signing key file {str(p)!r} must contain 32 raw bytes or 64 hex digits "
        f"(got {len(raw)} bytes)"
    )


@dataclass
class LinkCounters:
    """Traffic and rejection counters of one MAVLink link (one side)."""

    rx_datagrams: int = 0
    rx_bytes: int = 0
    rx_messages: int = 0  # decoded and accepted
    bad_data: int = 0  # garbage runs, bad CRC/length, truncated frames
    unknown_msgid: int = 0
    unsigned_rejected: int = 0
    bad_signature: int = 0
    replay_rejected: int = 0
    unexpected_sysid: int = 0
    wrong_target: int = 0
    ignored: int = 0  # valid messages this side has no use for
    signed_unchecked: int = 0  # signed messages accepted without a key (signing is off here)
    tx_datagrams: int = 0
    tx_messages: int = 0
    tx_bytes: int = 0
    fault_dropped: int = 0  # lost by the fault injector (simulator side)
    fault_duplicated: int = 0
    fault_reordered: int = 0

    def to_dict(self) -> dict[str, int]:
        return asdict(self)

    def add(self, other: LinkCounters) -> None:
        for k, v in asdict(other).items():
            setattr(self, k, getattr(self, k) + v)

    @property
    def rejected(self) -> int:
        return (
            self.bad_data
            + self.unknown_msgid
            + self.unsigned_rejected
            + self.bad_signature
            + self.replay_rejected
            + self.unexpected_sysid
            + self.wrong_target
        )


def _frame_length(buf: bytes | bytearray, i: int) -> int | None:
    """Length of the MAVLink frame starting at ``buf[i]`` or None if the header is incomplete."""
    n = len(buf) - i
    magic = buf[i]
    if magic == _V2:
        if n < 3:
            return None
        return 10 + buf[i + 1] + 2 + (_SIG_LEN if buf[i + 2] & _SIGNED else 0)
    if n < 2:
        return None
    return 6 + buf[i + 1] + 2


class MavCodec:
    """Encode and decode the MAVLink 2 traffic of one link.

    Parameters
    ----------
    sysid, compid : this side's system and component id (1-255).
    signing_key : 32-byte secret key; if given, outgoing messages are signed
        and incoming messages must carry a valid signature.
    link_id : MAVLink 2 signing link id of this side's outgoing stream.
    counters : shared :class:`LinkCounters` to update (a new one by default).
    """

    def __init__(
        self,
        sysid: int,
        compid: int,
        *,
        signing_key: bytes | None = None,
        link_id: int = 0,
        counters: LinkCounters | None = None,
    ) -> None:
        for name, val in (("sysid", sysid), ("compid", compid)):
            if not (1 <= int(val) <= 255):
                raise ValueError(f"{name} must be in 1..255, got {val}")
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError(f"signing_key must be 32 bytes, got {len(signing_key)}")
        if not (0 <= int(link_id) <= 255):
            raise ValueError(f"link_id must be in 0..255, got {link_id}")
        self.sysid = int(sysid)
        self.compid = int(compid)
        self.counters = counters if counters is not None else LinkCounters()
        self._tx = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
        self._rx = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
        self._key = signing_key
        self._stream_ts: dict[tuple[int, int, int], int] = {}
        self._own_ts = signing_timestamp_now()
        if signing_key is not None:
            self._tx.signing.secret_key = signing_key
            self._tx.signing.link_id = int(link_id)
            self._tx.signing.sign_outgoing = True
            self._tx.signing.timestamp = self._own_ts
        self._tcp_rest = b""

    @property
    def signing(self) -> bool:
        return self._key is not None

    @property
    def factory(self) -> Any:
        """The pymavlink ``MAVLink`` object whose ``*_encode`` methods build messages."""
        return self._tx

    def encode(self, msg: Any) -> bytes:
        """Pack one message (built with ``codec.factory.<name>_encode``) into bytes."""
        if self._key is not None:
            now = signing_timestamp_now()
            if now > self._tx.signing.timestamp:
                self._tx.signing.timestamp = now
        buf = msg.pack(self._tx)
        self._tx.seq = (self._tx.seq + 1) % 256
        self.counters.tx_messages += 1
        self.counters.tx_bytes += len(buf)
        return bytes(buf)

    def next_seq(self) -> int:
        """Sequence number of the next outgoing frame, advanced as :meth:`encode` does.

        For frames packed elsewhere (:func:`dpafsa.hil.mavlink.batch.encode_frames`);
        count them with :meth:`count_tx`.  Not for a signing codec (its frames
        must go through :meth:`encode`).
        """
        if self._key is not None:
            raise ValueError("a signing codec packs its own frames: use encode()")
        seq = self._tx.seq
        self._tx.seq = (seq + 1) % 256
        return seq

    def count_tx(self, nbytes: int) -> None:
        """Count one frame of ``nbytes`` packed outside :meth:`encode`."""
        self.counters.tx_messages += 1
        self.counters.tx_bytes += nbytes

    def count_rx(self, nbytes: int) -> None:
        """Count one datagram of ``nbytes`` holding one accepted frame decoded elsewhere."""
        c = self.counters
        c.rx_datagrams += 1
        c.rx_bytes += nbytes
        c.rx_messages += 1

    # ------------------------------------------------------------------ decoding
    def _check_signature(self, frame: bytes, sysid: int, compid: int) -> str | None:
        """None if the signature is valid and fresh, else the rejection counter name."""
        assert self._key is not None  # guarded by the caller
        if frame[0] != _V2 or not (frame[2] & _SIGNED):
            return "unsigned_rejected"
        link_id = frame[-13]
        ts = int.from_bytes(frame[-12:-6], "little")
        digest = hashlib.sha256(self._key + frame[:-6]).digest()[:6]
        if not hmac.compare_digest(digest, frame[-6:]):
            return "bad_signature"
        key = (link_id, sysid, compid)
        last = self._stream_ts.get(key)
        if last is not None:
            if ts <= last:
                return "replay_rejected"
        elif ts + 60 * 100_000 < self._own_ts:
            # a new stream more than a minute older than our clock: a replay
            return "replay_rejected"
        self._stream_ts[key] = ts
        self._own_ts = max(self._own_ts, ts, signing_timestamp_now())
        return None

    def _parse(self, frame: bytes) -> Any:
        """pymavlink's decoding of one candidate frame (CRC checked for known ids), or None."""
        try:
            return self._rx.decode(bytearray(frame))
        except Exception:  # noqa: BLE001 - any decode failure is bad data, never a crash
            return None

    def _decode_frame(self, frame: bytes) -> tuple[str, Any]:
        """Decode one candidate frame: ``("ok", msg)``, ``("rejected", None)`` (valid frame,
        refused by the signing rules, counted), ``("unknown", None)`` or ``("bad", None)``."""
        c = self.counters
        msg = self._parse(frame)
        if msg is None:
            return "bad", None
        if msg.get_msgId() < 0:  # MAVLink_unknown / bad data: the CRC cannot be checked
            return "unknown", None
        if self._key is None:
            if frame[0] == _V2 and frame[2] & _SIGNED:
                c.signed_unchecked += 1
        else:
            hdr = msg.get_header()
            reason = self._check_signature(frame, hdr.srcSystem, hdr.srcComponent)
            if reason is not None:
                setattr(c, reason, getattr(c, reason) + 1)
                return "rejected", None
        c.rx_messages += 1
        return "ok", msg

    def _plausible_unknown(self, buf: bytes, i: int, length: int, stream: bool) -> bool | None:
        """Whether an unknown-id candidate at ``i`` can be a frame (None: not decidable yet).

        It must end at the end of ``buf`` or where another frame starts, and no
        CRC-valid frame may start inside it.  On a stream, a candidate that ends at
        the end of the bytes read so far, or holds the start of a frame not yet
        complete, waits for more bytes.
        """
        end, n = i + length, len(buf)
        if end < n and buf[end] != _V1 and buf[end] != _V2:
            return False
        undecided = stream and end == n
        for j in range(i + 1, end):
            if buf[j] == _V1 or buf[j] == _V2:
                ln = _frame_length(buf, j)
                if ln is None or j + ln > n:
                    undecided = undecided or stream
                    continue
                msg = self._parse(buf[j : j + ln])
                if msg is not None and msg.get_msgId() >= 0:
                    return False
        return None if undecided else True

    def _scan(self, buf: bytes, *, stream: bool) -> tuple[list[Any], int]:
        """Find and decode the frames in ``buf``; return the messages and the bytes consumed.

        A candidate that fails (bad CRC, truncated, undecodable) rejects only its
        first byte: scanning resumes at the next byte, as pymavlink's parser does,
        so a stray magic byte with a large length field cannot swallow the genuine
        frames behind it.  A frame with an unknown message id (its CRC cannot be
        checked) is taken as a frame only if it ends at the end of ``buf`` or where
        another frame starts.  ``bad_data`` counts runs of rejected bytes.  In
        ``stream`` mode an incomplete candidate at the end stops the scan (its bytes
        wait for the next read, at most one frame, < 280 bytes).
        """
        c = self.counters
        out: list[Any] = []
        i, n = 0, len(buf)
        in_bad = False
        while i < n:
            if buf[i] != _V1 and buf[i] != _V2:
                if not in_bad:
                    c.bad_data += 1
                    in_bad = True
                i += 1
                continue
            length = _frame_length(buf, i)
            if length is None or i + length > n:
                if stream:
                    break
                kind = "bad"
            else:
                kind, msg = self._decode_frame(buf[i : i + length])
                if kind == "unknown":
                    plausible = self._plausible_unknown(buf, i, length, stream)
                    if plausible is None:
                        break  # wait for the bytes that decide it
                    if not plausible:
                        kind = "bad"
            if kind == "bad":
                if not in_bad:
                    c.bad_data += 1
                    in_bad = True
                i += 1
                continue
            in_bad = False
            if kind == "unknown":
                c.unknown_msgid += 1
            elif kind == "ok":
                out.append(msg)
            i += length
        return out, i

    def decode_datagram(self, data: bytes) -> list[Any]:
        """Decode one UDP datagram into accepted messages; rejects are counted."""
        c = self.counters
        c.rx_datagrams += 1
        c.rx_bytes += len(data)
        return self._scan(bytes(data), stream=False)[0]

    def decode_stream(self, data: bytes) -> list[Any]:
        """Decode bytes read from a TCP stream (keeps a partial frame for the next call)."""
        c = self.counters
        c.rx_datagrams += 1
        c.rx_bytes += len(data)
        buf = self._tcp_rest + bytes(data)
        msgs, consumed = self._scan(buf, stream=True)
        self._tcp_rest = buf[consumed:]
        return msgs
