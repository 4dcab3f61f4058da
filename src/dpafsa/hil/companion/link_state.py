"""What the companion knows about one vehicle link, from its telemetry only."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from dpafsa.hil.mavlink.codec import MavCodec
from dpafsa.hil.mavlink.modes import MODE_FLAG_ARMED
from dpafsa.hil.mavlink.ports import LinkSpec
from dpafsa.hil.mavlink.transports import Transport


@dataclass
class PendingCommand:
    """A COMMAND_LONG waiting for its COMMAND_ACK (``result`` None: timed out)."""

    command: int
    params: tuple[float, ...]
    sent_wall: float
    tries: int = 1
    result: int | None = None
    done: bool = False


@dataclass
class VehicleLink:
    """Everything the companion knows about one vehicle (from its telemetry only)."""

    idx: int
    spec: LinkSpec
    transport: Transport
    codec: MavCodec
    sysid: int | None = None
    compid: int = 1
    autopilot: int | None = None
    base_mode: int = 0
    custom_mode: int = 0
    system_status: int = 0
    hb_count: int = 0
    lpn_t: float | None = None  # vehicle's time_boot of the latest LOCAL_POSITION_NED [s]
    lpn_wall: float = 0.0
    p_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))
    v_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))
    lpn_first_t: float | None = None
    lpn_gaps: list[float] = field(default_factory=list)
    origin_enu: np.ndarray | None = None
    origin_source: str = ""
    clock_offset_s: float = 0.0
    msg_counts: dict[str, int] = field(default_factory=dict)
    last_seq: int | None = None
    peer_seen_wall: float = -1e9  # monotonic time of the last valid packet from the current peer
    seq_lost: int = 0
    seq_dup: int = 0
    seq_late: int = 0
    seq_received: int = 0
    pending: dict[int, PendingCommand] = field(default_factory=dict)
    statustext: deque = field(default_factory=lambda: deque(maxlen=20))
    lost: bool = False
    setpoints_sent: int = 0
    last_sp_t: float = -math.inf
    stream_since: float = math.inf
    mode_requests: int = 0
    next_mode_request_t: float = -math.inf

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MODE_FLAG_ARMED)

    @property
    def name(self) -> str:
        return f"vehicle {self.idx} (sysid {self.sysid if self.sysid is not None else '?'})"
