"""Options, result and protocol constants of the companion (:mod:`dpafsa.hil.companion`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dpafsa.hil.frames import DEFAULT_HOME, GeoPoint
from dpafsa.hil.mavlink.dialect import mavlink
from dpafsa.hil.mavlink.modes import AUTOPILOT_ARDUPILOT, AUTOPILOT_PX4
from dpafsa.hil.mavlink.ports import LinkSpec
from dpafsa.types import Status, Trajectory

M = mavlink
RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}
COMMAND_NAMES = {
    M.MAV_CMD_DO_SET_MODE: "DO_SET_MODE",
    M.MAV_CMD_COMPONENT_ARM_DISARM: "ARM_DISARM",
    M.MAV_CMD_NAV_TAKEOFF: "NAV_TAKEOFF",
    M.MAV_CMD_NAV_LAND: "NAV_LAND",
    M.MAV_CMD_SET_MESSAGE_INTERVAL: "SET_MESSAGE_INTERVAL",
    M.MAV_CMD_REQUEST_MESSAGE: "REQUEST_MESSAGE",
}
AUTOPILOT_NAMES = {AUTOPILOT_PX4: "px4", AUTOPILOT_ARDUPILOT: "ardupilot"}
LOST_STATES = (M.MAV_STATE_EMERGENCY, M.MAV_STATE_POWEROFF, M.MAV_STATE_FLIGHT_TERMINATION)
TICK_EPS_S = 1e-6


#: what ``hil fly`` prints (stderr) when mission time starts; ``hil demo`` waits for it
MISSION_START_LINE = "hil fly: mission t = 0 at vehicle time {t:.6f} s since boot"


class FlightAborted(Exception):
    """Internal: the flight cannot go on (a refusal, a timeout); carries a one-line message."""


#: a vehicle may move to a new UDP address only after this much silence [s, wall time]
PEER_MOVE_SILENCE_S = 2.0


@dataclass(frozen=True)
class CompanionConfig:
    """Options of :class:`Companion`.

    links : one :class:`dpafsa.hil.mavlink.ports.LinkSpec` per vehicle (vehicle order).
    rate_hz : setpoint stream and control rate, 10-50 Hz (vehicle time).
    telemetry_timeout_s : LOCAL_POSITION_NED older than this marks a vehicle
        lost [s, vehicle time].
    connect_timeout_s, command_timeout_s : wall-clock waits for heartbeats
        and for each COMMAND_ACK (``command_retries`` resends).
    takeoff : ``initial`` (each vehicle climbs to its scenario start altitude,
        so the flight starts where ``dpafsa run`` starts) or ``formation``
        (all climb to the leader's altitude at t = 0).
    end : ``hold`` or ``land`` after the scenario.
    yaw : send type_mask 2503 (velocity + yaw, holding the initial heading)
        instead of 3527 (velocity only).
    origin : ``auto`` (each vehicle's GPS_GLOBAL_ORIGIN places its local frame
        relative to ``home``) or ``shared`` (all local frames start at home).
    vel_tau_s : assumed time constant of the autopilot's velocity loop; the
        setpoint leads by ``T_lead = dt / (1 - exp(-dt / tau))`` (``dt`` if 0).
    t_end_s : mission length override (None: the scenario's).
    """

    links: tuple[LinkSpec, ...]
    rate_hz: float = 50.0
    sysid: int = 250
    compid: int = M.MAV_COMP_ID_ONBOARD_COMPUTER
    signing_key: bytes | None = None
    telemetry_timeout_s: float = 1.0
    connect_timeout_s: float = 30.0
    command_timeout_s: float = 1.0
    command_retries: int = 3
    all_lost_wall_s: float = 5.0
    takeoff: str = "initial"
    climb_speed_mps: float | None = None
    end: str = "hold"
    yaw: bool = False
    home: GeoPoint = DEFAULT_HOME
    origin: str = "auto"
    vel_tau_s: float = 0.0
    setpoint: str = "integrated"
    ref_tau_s: float = 5.0
    ref_max_dev_mps: float = 2.0
    lpn_rate_hz: float | None = None
    t_end_s: float | None = None
    max_wall_s: float | None = None

    def __post_init__(self) -> None:
        if not self.links:
            raise ValueError("links: need at least one vehicle link")
        if not (10.0 <= self.rate_hz <= 50.0):
            raise ValueError(f"--rate must be in [10, 50] Hz, got {self.rate_hz}")
        for name, val in (("sysid", self.sysid), ("compid", self.compid)):
            if not (1 <= int(val) <= 255):
                raise ValueError(f"--{name} must be in 1..255, got {val}")
        if not (0.05 <= self.telemetry_timeout_s <= 60.0):
            raise ValueError(
                f"--telemetry-timeout must be in [0.05, 60] s, got {self.telemetry_timeout_s}"
            )
        if self.takeoff not in ("initial", "formation"):
            raise ValueError(f"--takeoff must be initial or formation, got {self.takeoff!r}")
        if self.end not in ("hold", "land"):
            raise ValueError(f"--end must be hold or land, got {self.end!r}")
        if self.origin not in ("auto", "shared"):
            raise ValueError(f"--origin must be auto or shared, got {self.origin!r}")
        if self.setpoint not in ("integrated", "measured"):
            raise ValueError(f"--setpoint must be integrated or measured, got {self.setpoint!r}")
        if not (self.ref_tau_s > 0 and self.ref_max_dev_mps > 0):
            raise ValueError("ref_tau_s and ref_max_dev_mps must be > 0")
        if not (0.0 <= self.vel_tau_s <= 5.0):
            raise ValueError(f"--vel-tau must be in [0, 5] s, got {self.vel_tau_s}")
        if self.climb_speed_mps is not None and not (self.climb_speed_mps > 0):
            raise ValueError("--climb-speed must be > 0")
        if self.t_end_s is not None and not (self.t_end_s > 0):
            raise ValueError("--t-end must be > 0")
        if self.command_retries < 0 or self.command_timeout_s <= 0 or self.connect_timeout_s <= 0:
            raise ValueError("command/connect timeouts must be > 0 and retries >= 0")


@dataclass(frozen=True)
class FlightResult:
    """Outcome of :meth:`Companion.fly`.

    status : ``Status.OK`` (flown, possibly with lost vehicles: see ``lost``) or
        ``Status.FAILED`` (refused, timed out, all vehicles lost).
    trajectory : recorded from received telemetry at every control tick
        (mission time, scenario ENU frame), or None if the mission never began.
    cycle_time_s : (K,) wall time of each control cycle (state -> setpoints sent).
    link_stats : one dict per vehicle (rates, loss, rejected packets, ...).
    lost : {vehicle: {"t_s": mission time, "reason": ...}}.
    """

    status: Status
    message: str
    trajectory: Trajectory | None
    alloc_times_s: np.ndarray
    cycle_time_s: np.ndarray
    autopilot: str
    link_stats: list[dict[str, Any]]
    lost: dict[int, dict[str, Any]]
    events: list[dict[str, Any]]
    counters: dict[str, int]
    mission_start_boot_s: float | None = None
    speed_estimate: float | None = None
    wall_time_s: float = 0.0
    safety: dict[str, Any] | None = None

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary (no arrays)."""
        ct = self.cycle_time_s
        return {
            "status": str(self.status),
            "message": self.message,
            "autopilot": self.autopilot,
            "mission_start_boot_s": self.mission_start_boot_s,
            "speed_estimate": self.speed_estimate,
            "wall_time_s": self.wall_time_s,
            "cycle_ms_median": float(np.median(ct) * 1e3) if len(ct) else None,
            "cycle_ms_p99": float(np.percentile(ct, 99) * 1e3) if len(ct) else None,
            "cycle_ms_max": float(np.max(ct) * 1e3) if len(ct) else None,
            "n_cycles": int(len(ct)),
            "safety_filter": self.safety or {},
            "counters": dict(self.counters),
            "lost": {str(k): v for k, v in self.lost.items()},
            "links": self.link_stats,
            "events": self.events,
        }
