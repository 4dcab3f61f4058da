"""Batch MAVLink 2 codec for the fleet's hot messages: one numpy pass per control cycle.

A companion flying N vehicles receives about 85 telemetry messages per vehicle
and second and sends one setpoint per vehicle and cycle; decoding and encoding
them one by one in pymavlink costs tens of microseconds each.  Here the few
message types of that traffic are framed, checked and (un)packed for all
vehicles at once:

- :func:`crc_x25_rows`: CRC-16/MCRF4XX (MAVLink's X.25 checksum) of many frames
  in one table-driven pass over byte positions (frames sorted by length, so
  each position updates a prefix of the rows);
- :class:`BatchDecoder`: datagrams that hold exactly one unsigned MAVLink 2
  frame of a known hot message id are checked (length, CRC with the message's
  CRC_EXTRA) and unpacked by message type into :class:`FastMessage` objects
  that read like pymavlink's (``get_type()``, ``get_header()``, fields as
  attributes, same Python values).  Anything else -- garbage, several or
  truncated frames, a failed CRC, signed frames, other message ids -- is *not*
  decoded here: the caller hands that datagram to
  :class:`~dpafsa.hil.mavlink.codec.MavCodec`, whose framer rejects and counts it
  exactly as before;
- :func:`encode_frames`: many messages of one type into MAVLink 2 frames, byte
  for byte what pymavlink's ``pack`` writes (payload trailing zeros trimmed).

Message layouts (field order, types, CRC_EXTRA) come from pymavlink's own
message classes (:data:`dpafsa.hil.mavlink.dialect.mavlink`), so there is one
definition of each message.  Signing is not done here: a signed link goes
through :class:`~dpafsa.hil.mavlink.codec.MavCodec`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from dpafsa.hil.mavlink.codec import MavCodec
from dpafsa.hil.mavlink.dialect import mavlink

_V2 = 0xFD
_HEADER_LEN = 10  # magic, len, incompat, compat, seq, sysid, compid, msgid (3)
_CRC_LEN = 2

#: what the companion receives in bulk (its telemetry streams); all else is decoded by pymavlink
HOT_RX_MESSAGES = (
    "HEARTBEAT",
    "LOCAL_POSITION_NED",
    "ATTITUDE",
    "HIGHRES_IMU",
    "GLOBAL_POSITION_INT",
    "GPS_RAW_INT",
    "SYS_STATUS",
    "EXTENDED_SYS_STATE",
    "SYSTEM_TIME",
)

#: below this many frames one numpy pass costs more than pymavlink frame by frame
#: (measured: a fixed ~45-65 us per pass against ~10 us per frame), so smaller
#: batches take the per-frame path; the two give the same bytes and messages
BATCH_MIN_FRAMES = 8

_STRUCT_TO_NUMPY = {
    "B": "u1",
    "b": "i1",
    "H": "<u2",
    "h": "<i2",
    "I": "<u4",
    "i": "<i4",
    "Q": "<u8",
    "q": "<i8",
    "f": "<f4",
    "d": "<f8",
}


def _crc_table() -> np.ndarray:
    """Table of the MCRF4XX byte step: ``crc' = (crc >> 8) ^ T[(crc ^ byte) & 0xFF]``."""
    tmp = np.arange(256, dtype=np.uint32)
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return (((tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF).astype(np.uint32)


_CRC_TABLE = _crc_table()


@njit(cache=True)
def _crc_bytes(data: np.ndarray, start: int, stop: int, crc: int, table: np.ndarray) -> int:
    """Feed ``data[start:stop]`` to a running CRC-16/MCRF4XX."""
    for j in range(start, stop):
        crc = (crc >> 8) ^ table[(crc ^ data[j]) & 0xFF]
    return crc


@njit(cache=True)
def _crc_rows_kernel(rows: np.ndarray, nbytes: np.ndarray, table: np.ndarray) -> np.ndarray:
    out = np.empty(rows.shape[0], dtype=np.uint32)
    for k in range(rows.shape[0]):
        out[k] = _crc_bytes(rows[k], 0, nbytes[k], 0xFFFF, table)
    return out


@njit(cache=True)
def _check_frames_kernel(
    flat: np.ndarray,
    starts: np.ndarray,
    crc_extra_of: np.ndarray,
    table: np.ndarray,
    payload: np.ndarray,
    ok: np.ndarray,
) -> None:
    """CRC-check the single-frame datagrams ``flat[starts[k]:starts[k+1]]`` and copy
    each payload into ``payload[k]`` (zero-padded, as MAVLink 2 trims trailing zeros)."""
    for k in range(starts.shape[0] - 1):
        s = starts[k]
        e = starts[k + 1]
        plen = flat[s + 1]
        mid = flat[s + 7] | (flat[s + 8] << 8) | (flat[s + 9] << 16)
        crc = _crc_bytes(flat, s + 1, s + 10 + plen, 0xFFFF, table)
        crc = (crc >> 8) ^ table[(crc ^ crc_extra_of[mid]) & 0xFF]
        ok[k] = crc == (flat[e - 2] | (flat[e - 1] << 8))
        for j in range(plen):
            payload[k, j] = flat[s + 10 + j]


@njit(cache=True)
def _frame_kernel(
    raw: np.ndarray,
    seq: np.ndarray,
    sysid: int,
    compid: int,
    msgid: int,
    crc_extra: int,
    table: np.ndarray,
    out: np.ndarray,
    ends: np.ndarray,
) -> None:
    """MAVLink 2 frames (unsigned) of the payloads ``raw`` (K, size) into ``out`` (K, W):
    payload trailing zeros trimmed (one byte stays), header, CRC with ``crc_extra``;
    ``ends[k]`` is the length of frame k."""
    size = raw.shape[1]
    for r in range(raw.shape[0]):
        plen = size
        while plen > 1 and raw[r, plen - 1] == 0:
            plen -= 1
        o = out[r]
        o[0] = _V2
        o[1] = plen
        o[2] = 0
        o[3] = 0
        o[4] = seq[r] & 0xFF
        o[5] = sysid
        o[6] = compid
        o[7] = msgid & 0xFF
        o[8] = (msgid >> 8) & 0xFF
        o[9] = (msgid >> 16) & 0xFF
        for j in range(plen):
            o[_HEADER_LEN + j] = raw[r, j]
        crc = _crc_bytes(o, 1, _HEADER_LEN + plen, 0xFFFF, table)
        crc = (crc >> 8) ^ table[(crc ^ crc_extra) & 0xFF]
        o[_HEADER_LEN + plen] = crc & 0xFF
        o[_HEADER_LEN + plen + 1] = crc >> 8
        ends[r] = _HEADER_LEN + plen + _CRC_LEN


def crc_x25_rows(rows: np.ndarray, nbytes: np.ndarray) -> np.ndarray:
    """CRC-16/MCRF4XX (initial 0xFFFF, no final xor) of ``rows[k, :nbytes[k]]`` for every k.

    rows : (K, W) uint8; nbytes : (K,) int, each <= W.  Returns (K,) uint32 (16-bit values).
    """
    rows = np.ascontiguousarray(rows, dtype=np.uint8)
    nbytes = np.asarray(nbytes, dtype=np.int64)
    if rows.shape[0] and int(nbytes.max()) > rows.shape[1]:
        raise ValueError("nbytes exceeds the row width")
    return _crc_rows_kernel(rows, nbytes, _CRC_TABLE)


@dataclass(frozen=True)
class MessageLayout:
    """Wire layout of one MAVLink message (from pymavlink's class for it).

    dtype : numpy structured dtype of the full payload, fields in wire order.
    fieldnames : fields in wire order (as ``dtype.names``).
    size : full payload length [bytes] (MAVLink 2 may send fewer: trailing zeros).
    """

    msgid: int
    name: str
    crc_extra: int
    size: int
    dtype: np.dtype
    fieldnames: tuple[str, ...]

    @classmethod
    def of(cls, name: str) -> MessageLayout:
        msgclass = mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{name}")]
        fmt = msgclass.unpacker.format
        fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
        codes = fmt.lstrip("<")
        if any(not c.isalpha() for c in codes):
            raise ValueError(f"{name}: array fields are not supported by the batch codec")
        names = tuple(msgclass.ordered_fieldnames)
        dtype = np.dtype([(n, _STRUCT_TO_NUMPY[c]) for n, c in zip(names, codes, strict=True)])
        if dtype.itemsize != msgclass.unpacker.size:
            raise ValueError(f"{name}: layout size {dtype.itemsize} != {msgclass.unpacker.size}")
        return cls(
            msgid=int(msgclass.id),
            name=str(msgclass.msgname),
            crc_extra=int(msgclass.crc_extra),
            size=int(dtype.itemsize),
            dtype=dtype,
            fieldnames=names,
        )


class FastHeader:
    """The header fields the companion reads (as pymavlink's ``MAVLink_header``)."""

    __slots__ = ("msgId", "seq", "srcComponent", "srcSystem")

    def __init__(self, msgid: int, seq: int, sysid: int, compid: int) -> None:
        self.msgId = msgid
        self.seq = seq
        self.srcSystem = sysid
        self.srcComponent = compid


class FastMessage:
    """A decoded message that reads like a pymavlink message: fields as attributes."""

    def __init__(self, name: str, header: FastHeader, fields: dict) -> None:
        self.__dict__.update(fields)
        self._name = name
        self._header = header

    def get_type(self) -> str:
        return self._name

    def get_header(self) -> FastHeader:
        return self._header

    def get_msgId(self) -> int:  # noqa: N802 - pymavlink's name
        return self._header.msgId


class BatchDecoder:
    """Check and unpack single-frame datagrams of the hot message types in one pass.

    Parameters
    ----------
    names : the message types decoded here (default :data:`HOT_RX_MESSAGES`).
    """

    def __init__(self, names: tuple[str, ...] = HOT_RX_MESSAGES) -> None:
        self.layouts = {lay.msgid: lay for lay in (MessageLayout.of(n) for n in names)}
        self._max_len = {mid: lay.size for mid, lay in self.layouts.items()}
        self._max_size = max(self._max_len.values())
        self._crc_extra_of = np.zeros(max(self.layouts) + 1, dtype=np.uint32)
        for mid, lay in self.layouts.items():
            self._crc_extra_of[mid] = lay.crc_extra

    def warm_up(self) -> None:
        """Compile (or load) the kernels now: the first live cycle must not wait for numba."""
        hb = MessageLayout.of("HEARTBEAT")
        frames = encode_frames(
            hb, {f: np.ones(1) for f in hb.fieldnames}, seq=np.zeros(1), sysid=1, compid=1
        )
        self.decode(frames)

    def eligible(self, data: bytes) -> bool:
        """Whether ``data`` can be one unsigned frame of a hot message (header check only)."""
        n = len(data)
        if n < _HEADER_LEN + _CRC_LEN or data[0] != _V2 or data[2] != 0:
            return False
        plen = data[1]
        if n != _HEADER_LEN + plen + _CRC_LEN:
            return False
        mid = data[7] | data[8] << 8 | data[9] << 16
        size = self._max_len.get(mid)
        return size is not None and plen <= size

    def decode(self, frames: list[bytes]) -> list[FastMessage | None]:
        """Decode frames that passed :meth:`eligible`; None where the CRC is wrong."""
        k = len(frames)
        if k == 0:
            return []
        flat = np.frombuffer(b"".join(frames), dtype=np.uint8)
        starts = np.zeros(k + 1, dtype=np.int64)
        np.cumsum([len(f) for f in frames], out=starts[1:])
        payload = np.zeros((k, self._max_size), dtype=np.uint8)
        ok = np.zeros(k, dtype=np.bool_)
        _check_frames_kernel(flat, starts, self._crc_extra_of, _CRC_TABLE, payload, ok)
        head = starts[:-1]
        mid = flat[head + 7].astype(np.int64) | flat[head + 8].astype(np.int64) << 8
        mid |= flat[head + 9].astype(np.int64) << 16
        seq = flat[head + 4].tolist()
        sysid = flat[head + 5].tolist()
        compid = flat[head + 6].tolist()
        out: list[FastMessage | None] = [None] * k
        for m in np.unique(mid[ok]).tolist():
            lay = self.layouts[m]
            sel = np.flatnonzero(ok & (mid == m))
            rows = np.ascontiguousarray(payload[sel, : lay.size])
            values = rows.view(lay.dtype).reshape(-1).tolist()
            names = lay.fieldnames
            for i, vals in zip(sel.tolist(), values, strict=True):
                hdr = FastHeader(m, seq[i], sysid[i], compid[i])
                out[i] = FastMessage(lay.name, hdr, dict(zip(names, vals, strict=True)))
        return out


def decode_datagrams(
    decoder: BatchDecoder,
    received: list[tuple[MavCodec, bytes, bool]],
    *,
    min_batch: int = BATCH_MIN_FRAMES,
) -> list[list]:
    """Decode what a fleet's links received, the hot messages in one batch.

    Parameters
    ----------
    decoder : the batch decoder.
    received : (codec of the link, bytes, whether the link is a byte stream), in
        arrival order.

    Returns
    -------
    One list of accepted messages per item, as ``codec.decode_datagram`` (or
    ``decode_stream``) would return them, with the same counters: a datagram
    holding exactly one unsigned frame of a hot message with a valid CRC is
    decoded here (:class:`FastMessage`), every other one by its codec's framer.
    min_batch : fewer candidates than this are left to the framer too (faster then).
    """
    fast: list[bytes] = []
    slot: list[int] = []
    for codec, data, stream in received:
        if not stream and not codec.signing and decoder.eligible(data):
            slot.append(len(fast))
            fast.append(data)
        else:
            slot.append(-1)
    if len(fast) < min_batch:
        fast, slot = [], [-1] * len(slot)
    decoded = decoder.decode(fast)
    out: list[list] = []
    for (codec, data, stream), k in zip(received, slot, strict=True):
        msg = decoded[k] if k >= 0 else None
        if msg is not None:
            codec.count_rx(len(data))
            out.append([msg])
        elif stream:
            out.append(codec.decode_stream(data))
        else:  # a failed CRC too: the framer rejects and counts it
            out.append(codec.decode_datagram(data))
    return out


def encode_frames(
    layout: MessageLayout,
    fields: dict[str, np.ndarray],
    *,
    seq: np.ndarray,
    sysid: int,
    compid: int,
) -> list[bytes]:
    """K MAVLink 2 frames (unsigned) of one message type, as pymavlink would pack them.

    Parameters
    ----------
    layout : the message's :class:`MessageLayout`.
    fields : field name -> (K,) values (every field of the message; cast to its type).
    seq : (K,) sequence numbers (0-255) of the frames.
    sysid, compid : the sender's ids.
    """
    k = len(seq)
    pay = np.zeros(k, dtype=layout.dtype)
    for name in layout.fieldnames:
        pay[name] = fields[name]
    return encode_payloads(
        layout, pay.view(np.uint8).reshape(k, layout.size), seq=seq, sysid=sysid, compid=compid
    )


def encode_payloads(
    layout: MessageLayout,
    payloads: np.ndarray,
    *,
    seq: np.ndarray,
    sysid: int,
    compid: int,
) -> list[bytes]:
    """:func:`encode_frames` of payloads already in wire layout: ``payloads`` (K,
    ``layout.size``) uint8, row k the full payload of frame k (e.g. the bytes of a
    structured array of ``layout.dtype`` kept between cycles, whose constant fields
    are written once)."""
    k = len(seq)
    if payloads.dtype != np.uint8 or payloads.shape != (k, layout.size):
        raise ValueError(
            f"payloads: expected ({k}, {layout.size}) uint8 rows of {layout.name}, "
            f"got {payloads.shape} of {payloads.dtype}"
        )
    w = _HEADER_LEN + layout.size + _CRC_LEN
    buf = np.empty((k, w), dtype=np.uint8)
    ends = np.empty(k, dtype=np.int64)
    seq = np.asarray(seq, dtype=np.int64)
    _frame_kernel(
        payloads, seq, sysid, compid, layout.msgid, layout.crc_extra, _CRC_TABLE, buf, ends
    )
    flat = buf.tobytes()
    return [flat[i * w : i * w + e] for i, e in enumerate(ends.tolist())]
