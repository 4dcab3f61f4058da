"""Options, per-vehicle autopilot state and protocol constants of the vehicle simulator."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from dpafsa.hil.autopilot.faults import FaultSpec, FaultyChannel
from dpafsa.hil.frames import DEFAULT_HOME, GeoPoint
from dpafsa.hil.mavlink.codec import MavCodec
from dpafsa.hil.mavlink.dialect import mavlink
from dpafsa.hil.mavlink.transports import Transport

M = mavlink
ACK = {
    "accepted": M.MAV_RESULT_ACCEPTED,
    "temporarily_rejected": M.MAV_RESULT_TEMPORARILY_REJECTED,
    "denied": M.MAV_RESULT_DENIED,
    "unsupported": M.MAV_RESULT_UNSUPPORTED,
    "failed": M.MAV_RESULT_FAILED,
}
ACK_NAMES = {v: k for k, v in ACK.items()}

#: default telemetry rates [Hz of vehicle time]; SET_MESSAGE_INTERVAL changes them.
DEFAULT_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 30.0,
    M.MAVLINK_MSG_ID_HIGHRES_IMU: 50.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 0.2,
}
STREAM_IDS = tuple(DEFAULT_RATES_HZ)
MAX_RATE_HZ = 200.0

PX4_OFFBOARD_LOSS_S = 1.0  # COM_OF_LOSS_T
PX4_STREAM_MIN_S = 1.0  # setpoints for more than 1 s ...
PX4_STREAM_GAP_S = 0.5  # ... at more than 2 Hz
APM_GUIDED_TIMEOUT_S = 3.0
AUTO_DISARM_S = 10.0  # COM_DISARM_PRFLT / DISARM_DELAY
PX4_TAKEOFF_DEFAULT_M = 2.5  # MIS_TAKEOFF_ALT
HOLD_KP = 1.0  # 1/s, position-hold gain of the simulated autopilot
EARTH_MAG_NED_GAUSS = np.array([0.21, 0.015, 0.43])
MAX_EVENTS = 2000


#: a UDP peer may move to a new address only after this much silence [s, vehicle time]
PEER_MOVE_SILENCE_S = 2.0


@dataclass(frozen=True)
class SimConfig:
    """Configuration of :class:`VehicleSimulator`.

    spawn_enu : (N, 3) start positions [m] in the scenario's ENU frame.
    spawn : ``ground`` (vehicles start landed and disarmed below ``spawn_enu``;
        the ground points must be at least 1 m apart) or ``air`` (vehicles start
        armed, hovering in a hold mode at ``spawn_enu``, like a SIL start).
    v_max_mps, a_max_mps2 : limits of the simulated velocity loop.
    speed : vehicle-clock seconds per wall second (``--speed``).
    base_port : companion base port of the profile's layout (None: default).
    local_origin : ``spawn`` (each vehicle's LOCAL_POSITION_NED origin is its
        own spawn point, like separate PX4/ArduPilot instances; GPS_GLOBAL_ORIGIN
        tells where) or ``shared`` (all origins at ``home``).
    faults : one :class:`FaultSpec` per vehicle link (applied both ways).
    fail_at_s : {vehicle index: vehicle time it fails (motors stop, EMERGENCY)}.
    duration_s : stop after this much vehicle time (None: until stopped).
    """

    spawn_enu: np.ndarray
    v_max_mps: float
    a_max_mps2: float
    profile: str = "px4"
    dynamics: str = "point-mass"
    spawn: str = "ground"
    vel_tau_s: float = 0.02
    speed: float = 1.0
    physics_hz: float = 100.0
    host: str = "127.0.0.1"
    base_port: int | None = None
    transport: str = "udp"
    home: GeoPoint = DEFAULT_HOME
    local_origin: str = "spawn"
    gps_sigma_m: float = 0.5
    imu_accel_sigma_mps2: float = 0.05
    imu_gyro_sigma_rps: float = 0.005
    lpn_sigma_m: float = 0.0
    climb_speed_mps: float = 2.5
    land_speed_mps: float = 1.0
    faults: tuple[FaultSpec, ...] = ()
    fail_at_s: dict[int, float] = field(default_factory=dict)
    signing_key: bytes | None = None
    duration_s: float | None = None

    def __post_init__(self) -> None:
        sp = np.asarray(self.spawn_enu, dtype=np.float64)
        if sp.ndim != 2 or sp.shape[1] != 3 or len(sp) < 1 or len(sp) > 254:
            raise ValueError(f"spawn_enu must have shape (N, 3) with 1 <= N <= 254, got {sp.shape}")
        if not np.all(np.isfinite(sp)):
            raise ValueError("spawn_enu must be finite")
        if self.spawn not in ("ground", "air"):
            raise ValueError(f"--spawn must be ground or air, got {self.spawn!r}")
        if self.spawn == "ground" and len(sp) > 1:
            d = np.linalg.norm(sp[:, None, :2] - sp[None, :, :2], axis=-1)
            d[np.diag_indices(len(sp))] = np.inf
            i, j = np.unravel_index(int(np.argmin(d)), d.shape)
            if d[i, j] < 1.0:
                raise ValueError(
                    f"vehicles {min(i, j)} and {max(i, j)} would spawn on the same ground point "
                    f"({sp[i, 0]:g}, {sp[i, 1]:g}); use --spawn air"
                )
        if self.spawn == "air" and np.any(sp[:, 2] < 0.5):
            raise ValueError("--spawn air needs every start altitude >= 0.5 m")
        if self.profile not in ("px4", "ardupilot"):
            raise ValueError(f"--profile must be px4 or ardupilot, got {self.profile!r}")
        if not (0.01 <= self.speed <= 100.0):
            raise ValueError(f"--speed must be in [0.01, 100], got {self.speed}")
        if not (20.0 <= self.physics_hz <= 2000.0):
            raise ValueError(f"physics_hz must be in [20, 2000], got {self.physics_hz}")
        if self.local_origin not in ("spawn", "shared"):
            raise ValueError(f"--local-origin must be spawn or shared, got {self.local_origin!r}")
        if self.faults and len(self.faults) != len(sp):
            raise ValueError(
                f"faults: need one FaultSpec per vehicle ({len(sp)}), got {len(self.faults)}"
            )
        for i, t in self.fail_at_s.items():
            if not (0 <= int(i) < len(sp)) or not (t >= 0):
                raise ValueError(f"--fail-vehicle: bad vehicle {i} or time {t}")
        for name in ("gps_sigma_m", "imu_accel_sigma_mps2", "imu_gyro_sigma_rps", "lpn_sigma_m"):
            if not (getattr(self, name) >= 0):
                raise ValueError(f"{name} must be >= 0")
        if not (self.climb_speed_mps > 0 and self.land_speed_mps > 0):
            raise ValueError("climb and land speeds must be > 0")

    @property
    def n_vehicles(self) -> int:
        return int(np.asarray(self.spawn_enu).shape[0])


@dataclass
class VehicleState:
    """Autopilot state of one simulated vehicle (protocol side)."""

    idx: int
    sysid: int
    codec: MavCodec
    transport: Transport
    origin_enu: np.ndarray  # local NED origin of this vehicle, in scenario ENU
    out_ch: FaultyChannel | None = None
    in_ch: FaultyChannel | None = None
    armed: bool = False
    mode: int = 0
    failed: bool = False
    airborne: bool = False
    armed_at: float = 0.0
    landed_since: float | None = None
    sp_vel_enu: np.ndarray | None = None
    sp_pos_enu: np.ndarray | None = None
    sp_yaw_ned: float | None = None
    sp_last: float = -math.inf
    sp_stream_start: float = -math.inf
    hold_enu: np.ndarray | None = None
    takeoff_z: float | None = None
    landing: bool = False
    setpoints: int = 0
    bad_setpoints: int = 0
    clamped_setpoints: int = 0
    ignored_setpoints: int = 0
    type_masks: dict[int, int] = field(default_factory=dict)
    commands: dict[str, int] = field(default_factory=dict)
    refusals: list[str] = field(default_factory=list)
    failsafes: int = 0
    peer_identity: tuple[int, int] | None = None
    peer_seen_t: float = -1e9  # vehicle time of the last valid packet from the current peer
    peer_fixed: bool = False  # the profile's layout names the companion's address: never learn


class SimulatorView(Protocol):
    """What the simulator's command handler and telemetry streamer use of the simulator.

    :class:`~dpafsa.hil.autopilot.simulator.VehicleSimulator` provides it; the
    handler and the streamer depend on this interface, not on the class that owns them.
    """

    cfg: SimConfig
    n: int
    t: float
    dyn: Any
    telemetry: Any
    vehicles: list[VehicleState]
    origins: np.ndarray
    battery: np.ndarray
    autopilot: int
    boot_unix_us: int
    noise_rng: np.random.Generator

    def event(self, veh: VehicleState | None, kind: str, detail: str = "") -> None: ...
    def in_offboard(self, veh: VehicleState) -> bool: ...
    def set_mode(self, veh: VehicleState, mode: int, why: str = "") -> None: ...
    def send(self, veh: VehicleState, msg: Any) -> None: ...
    def statustext(self, veh: VehicleState, severity: int, text: str) -> None: ...
    def stream_ok(self, veh: VehicleState) -> bool: ...
