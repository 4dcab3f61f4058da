"""A host that behaves like N autopilots on MAVLink (the paper's simulator host, sec. 4.2).

Vehicle i has system id i+1, component 1 (autopilot), and the ports of its
profile (:mod:`dpafsa.hil.links`).  Each one

- sends HEARTBEAT (autopilot type, armed flag in base_mode, custom_mode) and
  telemetry streams: LOCAL_POSITION_NED, ATTITUDE, HIGHRES_IMU (simulated IMU
  with noise), GPS_RAW_INT and GLOBAL_POSITION_INT (GPS with noise around a
  home), SYS_STATUS, SYSTEM_TIME, EXTENDED_SYS_STATE, GPS_GLOBAL_ORIGIN;
- answers COMMAND_LONG/COMMAND_INT 176 DO_SET_MODE, 400 ARM_DISARM,
  22 NAV_TAKEOFF, 21 NAV_LAND, 511 SET_MESSAGE_INTERVAL, 512 REQUEST_MESSAGE,
  520 REQUEST_AUTOPILOT_CAPABILITIES with COMMAND_ACK (others: UNSUPPORTED);
- follows SET_POSITION_TARGET_LOCAL_NED (velocity and/or position) with the
  profile's rules: PX4 refuses OFFBOARD unless setpoints arrived at > 2 Hz for
  > 1 s and fails safe to Hold after 1 s without setpoints (COM_OF_LOSS_T);
  ArduCopter follows setpoints only in GUIDED and stops 3 s after the last
  velocity setpoint.

Everything runs on the simulator clock ``t`` (seconds since boot, the
vehicles' ``time_boot_ms``), which advances ``speed`` times faster than the
wall clock; fault-injection delays are in the same clock.  If the host cannot
keep up (quadrotor dynamics, many vehicles), the clock slows down instead of
jumping, so physics and protocol stay consistent.
"""

from __future__ import annotations

import math
import select
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dpafsa.hil.dynamics import make_dynamics
from dpafsa.hil.frames import DEFAULT_HOME, GeoPoint, enu_to_geodetic, enu_to_ned, ned_to_enu
from dpafsa.hil.links import FaultSpec, FaultyChannel, Transport, autopilot_links, open_transport
from dpafsa.hil.mavlink import (
    APM_BRAKE,
    APM_GUIDED,
    APM_LAND,
    APM_LOITER,
    APM_STABILIZE,
    AUTOPILOT_ARDUPILOT,
    AUTOPILOT_PX4,
    MODE_FLAG_ARMED,
    MODE_FLAG_CUSTOM,
    PX4_MAIN_AUTO,
    PX4_MAIN_OFFBOARD,
    PX4_MAIN_POSCTL,
    PX4_SUB_AUTO_LAND,
    PX4_SUB_AUTO_LOITER,
    PX4_SUB_AUTO_TAKEOFF,
    LinkCounters,
    MavCodec,
    mavlink,
    px4_custom_mode,
    px4_mode_parts,
    type_mask_fields,
)

M = mavlink
ACK = {
    "accepted": M.MAV_RESULT_ACCEPTED,
    "temporarily_rejected": M.MAV_RESULT_TEMPORARILY_REJECTED,
    "denied": M.MAV_RESULT_DENIED,
    "unsupported": M.MAV_RESULT_UNSUPPORTED,
    "failed": M.MAV_RESULT_FAILED,
}
_ACK_NAME = {v: k for k, v in ACK.items()}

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
_MAX_RATE_HZ = 200.0

PX4_OFFBOARD_LOSS_S = 1.0  # COM_OF_LOSS_T
PX4_STREAM_MIN_S = 1.0  # setpoints for more than 1 s ...
PX4_STREAM_GAP_S = 0.5  # ... at more than 2 Hz
APM_GUIDED_TIMEOUT_S = 3.0
AUTO_DISARM_S = 10.0  # COM_DISARM_PRFLT / DISARM_DELAY
PX4_TAKEOFF_DEFAULT_M = 2.5  # MIS_TAKEOFF_ALT
_HOLD_KP = 1.0  # 1/s, position-hold gain of the simulated autopilot
_EARTH_MAG_NED_GAUSS = np.array([0.21, 0.015, 0.43])
_MAX_EVENTS = 2000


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
class _Vehicle:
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


class VehicleSimulator:
    """N simulated autopilots behind MAVLink links.

    Parameters
    ----------
    cfg : :class:`SimConfig`.
    rng : numpy Generator for sensor noise and fault injection (streams are
        spawned from it per link, so runs are reproducible).
    log : callable receiving one-line event strings (None: silent).
    """

    def __init__(self, cfg: SimConfig, *, rng: np.random.Generator, log=None) -> None:
        self.cfg = cfg
        self.log = log or (lambda s: None)
        n = cfg.n_vehicles
        self.n = n
        spawn = np.array(cfg.spawn_enu, dtype=np.float64)
        if cfg.spawn == "ground":
            spawn[:, 2] = 0.0
        self.spawn = spawn
        ground = spawn.copy()
        ground[:, 2] = 0.0
        self.dyn = make_dynamics(
            cfg.dynamics,
            spawn,
            v_max_mps=cfg.v_max_mps,
            a_max_mps2=cfg.a_max_mps2,
            vel_tau_s=cfg.vel_tau_s,
        )
        self.h = 1.0 / (
            min(cfg.physics_hz, 100.0) if cfg.dynamics == "quadrotor" else cfg.physics_hz
        )
        streams = rng.spawn(2 * n + 1)  # independent, reproducible: noise + two per link
        self.noise_rng = streams[0]
        links = autopilot_links(
            cfg.profile, n, host=cfg.host, base_port=cfg.base_port, transport=cfg.transport
        )
        self.vehicles: list[_Vehicle] = []
        self.t = 0.0
        try:
            for i, (spec, peer) in enumerate(links):
                tr = open_transport(spec, peer)
                # the local frame starts where the vehicle's estimator started: on the ground
                origin = ground[i].copy() if cfg.local_origin == "spawn" else np.zeros(3)
                veh = _Vehicle(
                    idx=i,
                    sysid=i + 1,
                    codec=MavCodec(i + 1, 1, signing_key=cfg.signing_key, link_id=i),
                    transport=tr,
                    origin_enu=origin,
                    peer_fixed=peer is not None,
                )
                fs = cfg.faults[i] if cfg.faults else FaultSpec()
                if fs.active:
                    veh.out_ch = FaultyChannel(fs, streams[1 + 2 * i])
                    veh.in_ch = FaultyChannel(fs, streams[2 + 2 * i])
                veh.mode = (
                    px4_custom_mode(PX4_MAIN_POSCTL) if cfg.profile == "px4" else APM_STABILIZE
                )
                if cfg.spawn == "air":  # launched earlier, now holding at the start point
                    veh.armed, veh.airborne = True, True
                    veh.hold_enu = spawn[i].copy()
                    veh.mode = (
                        px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER)
                        if cfg.profile == "px4"
                        else APM_LOITER
                    )
                self.vehicles.append(veh)
        except BaseException:
            self.close()
            raise
        self._origins = np.array([v.origin_enu for v in self.vehicles])
        self._mids = list(STREAM_IDS)
        self._col = {mid: j for j, mid in enumerate(self._mids)}
        self._period = np.tile(np.array([1.0 / DEFAULT_RATES_HZ[m] for m in self._mids]), (n, 1))
        # stagger the vehicles' streams a little, as separate autopilots would be
        self._due = (np.arange(n)[:, None] * 0.0013) % self._period
        self.autopilot = AUTOPILOT_PX4 if cfg.profile == "px4" else AUTOPILOT_ARDUPILOT
        self.events: list[dict[str, Any]] = []
        self.events_dropped = 0
        self.steps = 0
        self.slowdowns = 0
        self._wall_start = 0.0
        self._v_cmd = np.zeros((n, 3))
        self._battery = np.ones(n)
        self._stop = False
        self._fail_pending = dict(cfg.fail_at_s)
        self._boot_unix_us = int(time.time() * 1e6)
        self._truth_t: list[float] = []
        self._truth_p: list[np.ndarray] = []
        self._next_truth = 0.0

    # ------------------------------------------------------------------ helpers
    def endpoints(self) -> list[str]:
        """Human-readable local endpoints (for the startup banner)."""
        out = []
        for v in self.vehicles:
            tr = v.transport
            if hasattr(tr, "local_address"):
                h, p = tr.local_address
                peer = getattr(tr, "peer", None)
                out.append(
                    f"sysid {v.sysid}: udp {h}:{p} -> {peer[0]}:{peer[1]}"
                    if peer
                    else f"sysid {v.sysid}: udp {h}:{p}"
                )
            else:
                out.append(
                    "sysid {}: tcp listen {}:{}".format(v.sysid, *tr.lsock.getsockname()[:2])
                )
        return out

    def _event(self, veh: _Vehicle | None, kind: str, detail: str = "") -> None:
        if len(self.events) >= _MAX_EVENTS:
            self.events_dropped += 1
            return
        e = {
            "t_s": round(self.t, 4),
            "vehicle": None if veh is None else veh.idx,
            "event": kind,
            "detail": detail,
        }
        self.events.append(e)
        who = "sim" if veh is None else f"vehicle {veh.idx} (sysid {veh.sysid})"
        self.log(f"[t={self.t:8.3f}] {who}: {kind}{' - ' + detail if detail else ''}")

    def _px4_main_sub(self, veh: _Vehicle) -> tuple[int, int]:
        return px4_mode_parts(veh.mode)

    def _in_offboard(self, veh: _Vehicle) -> bool:
        if self.cfg.profile == "px4":
            return self._px4_main_sub(veh)[0] == PX4_MAIN_OFFBOARD
        return veh.mode == APM_GUIDED

    def _set_mode(self, veh: _Vehicle, mode: int, why: str = "") -> None:
        if mode != veh.mode:
            veh.mode = mode
            self._event(veh, "mode", f"{self.mode_name(mode)}{' (' + why + ')' if why else ''}")
        if not self._in_offboard(veh):
            veh.sp_vel_enu = veh.sp_pos_enu = None
        veh.hold_enu = self.dyn.p[veh.idx].copy()

    def mode_name(self, mode: int) -> str:
        if self.cfg.profile == "px4":
            main, sub = px4_mode_parts(mode)
            names = {
                (1, 0): "MANUAL",
                (3, 0): "POSCTL",
                (6, 0): "OFFBOARD",
                (4, 2): "AUTO.TAKEOFF",
                (4, 3): "AUTO.LOITER",
                (4, 6): "AUTO.LAND",
                (4, 0): "AUTO",
            }
            return names.get((main, sub), f"main {main} sub {sub}")
        names = {0: "STABILIZE", 4: "GUIDED", 5: "LOITER", 9: "LAND", 17: "BRAKE"}
        return names.get(mode, f"mode {mode}")

    def _send(self, veh: _Vehicle, msg: Any) -> None:
        data = veh.codec.encode(msg)
        if veh.out_ch is not None:
            veh.out_ch.submit(self.t, data)
        elif veh.transport.send(data):
            veh.codec.counters.tx_datagrams += 1

    def _statustext(self, veh: _Vehicle, severity: int, text: str) -> None:
        self._send(veh, veh.codec.factory.statustext_encode(severity, text.encode()[:50]))

    def _ack(self, veh: _Vehicle, command: int, result: int, src: tuple[int, int]) -> None:
        self._send(veh, veh.codec.factory.command_ack_encode(command, result, 0, 0, src[0], src[1]))
        key = f"{command}:{_ACK_NAME.get(result, result)}"
        veh.commands[key] = veh.commands.get(key, 0) + 1

    def _refuse(self, veh: _Vehicle, command: int, result: int, src, text: str) -> None:
        veh.refusals.append(
            f"t={self.t:.2f} cmd {command}: {_ACK_NAME.get(result, result)}: {text}"
        )
        self._event(veh, "refused", f"command {command}: {text}")
        self._statustext(veh, M.MAV_SEVERITY_CRITICAL, text)
        self._ack(veh, command, result, src)

    def _stream_ok(self, veh: _Vehicle) -> bool:
        """PX4's rule: setpoints at > 2 Hz for > 1 s before OFFBOARD."""
        return (
            self.t - veh.sp_last <= PX4_STREAM_GAP_S
            and self.t - veh.sp_stream_start >= PX4_STREAM_MIN_S
        )

    # ------------------------------------------------------------------ commands
    def _handle_command(self, veh: _Vehicle, msg: Any, src: tuple[int, int]) -> None:
        cmd = int(msg.command)
        p = [
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            float(msg.z) if msg.get_type() == "COMMAND_INT" else msg.param7,
        ]
        # integer-valued parameters: a NaN or a huge value must be refused, not crash int();
        # optional ones may be NaN ("unused", as MAVSDK sends them) and then read as 0
        needed = {
            M.MAV_CMD_DO_SET_MODE: 2,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: 2,
            M.MAV_CMD_REQUEST_MESSAGE: 1,
            M.MAV_CMD_COMPONENT_ARM_DISARM: 1,
        }.get(cmd, 0)
        if not all(math.isfinite(x) and abs(x) < 1e9 for x in p[:needed]):
            self._ack(veh, cmd, ACK["denied"], src)
            return
        if needed:
            p[needed:6] = [x if math.isfinite(x) and abs(x) < 1e9 else 0.0 for x in p[needed:6]]
        i = veh.idx
        cfg = self.cfg
        if veh.failed:
            self._ack(veh, cmd, ACK["failed"], src)
            return
        if cmd == M.MAV_CMD_DO_SET_MODE:
            if not (int(p[0]) & MODE_FLAG_CUSTOM):
                self._refuse(veh, cmd, ACK["unsupported"], src, "only custom modes are supported")
                return
            if cfg.profile == "px4":
                main, sub = int(p[1]), int(p[2])
                if (main, sub) not in {(1, 0), (3, 0), (6, 0), (4, 2), (4, 3), (4, 6)}:
                    self._refuse(
                        veh,
                        cmd,
                        ACK["denied"],
                        src,
                        f"PX4 mode main {main} sub {sub} not available",
                    )
                    return
                if main == PX4_MAIN_OFFBOARD and not self._stream_ok(veh):
                    self._refuse(
                        veh,
                        cmd,
                        ACK["denied"],
                        src,
                        "Offboard refused: no setpoint stream (> 2 Hz for > 1 s)",
                    )
                    return
                self._set_mode(veh, px4_custom_mode(main, sub), "commanded")
                takeoff = (main, sub) == (PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF)
                veh.takeoff_z = (
                    max(self.dyn.p[i, 2], 0.0) + PX4_TAKEOFF_DEFAULT_M if takeoff else None
                )
                veh.landing = (main, sub) == (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND)
            else:
                mode = int(p[1])
                if mode not in (APM_STABILIZE, APM_GUIDED, APM_LOITER, APM_LAND, APM_BRAKE):
                    self._refuse(
                        veh, cmd, ACK["denied"], src, f"ArduCopter mode {mode} not available"
                    )
                    return
                self._set_mode(veh, mode, "commanded")
                veh.landing = mode == APM_LAND
                veh.takeoff_z = None
            self._ack(veh, cmd, ACK["accepted"], src)
        elif cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = int(round(p[1])) == 21196
            if p[0] >= 0.5:
                if veh.armed:
                    self._ack(veh, cmd, ACK["accepted"], src)
                    return
                if cfg.profile == "px4" and self._in_offboard(veh) and not self._stream_ok(veh):
                    self._refuse(
                        veh, cmd, ACK["denied"], src, "Arming denied: no offboard setpoints"
                    )
                    return
                if cfg.profile == "ardupilot" and veh.mode not in (
                    APM_STABILIZE,
                    APM_GUIDED,
                    APM_LOITER,
                ):
                    self._refuse(veh, cmd, ACK["failed"], src, "Arm: mode not armable")
                    return
                if not bool(self.dyn.on_ground()[i]) and not force:
                    self._refuse(veh, cmd, ACK["denied"], src, "Arming denied: not landed")
                    return
                veh.armed, veh.armed_at, veh.airborne = True, self.t, False
                self._event(veh, "armed")
                self._ack(veh, cmd, ACK["accepted"], src)
            else:
                if veh.armed and veh.airborne and not force:
                    self._refuse(veh, cmd, ACK["denied"], src, "Disarming denied: not landed")
                    return
                veh.armed = False
                self._event(veh, "disarmed", "commanded")
                self._ack(veh, cmd, ACK["accepted"], src)
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            if not veh.armed:
                self._refuse(veh, cmd, ACK["denied"], src, "Takeoff denied: disarmed")
                return
            if cfg.profile == "px4":
                z_t = (
                    (p[6] - cfg.home.alt_m - veh.origin_enu[2]) if math.isfinite(p[6]) else math.nan
                )
                if not math.isfinite(z_t) or z_t <= self.dyn.p[i, 2]:
                    z_t = self.dyn.p[i, 2] + PX4_TAKEOFF_DEFAULT_M
                self._set_mode(veh, px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF), "takeoff")
            else:
                if veh.mode != APM_GUIDED:
                    self._refuse(veh, cmd, ACK["failed"], src, "Takeoff: mode must be GUIDED")
                    return
                if not math.isfinite(p[6]) or p[6] <= 0:
                    self._refuse(veh, cmd, ACK["failed"], src, "Takeoff: altitude must be > 0")
                    return
                z_t = veh.origin_enu[2] + p[6]
            veh.takeoff_z = float(min(z_t, 500.0))
            self._event(veh, "takeoff", f"to z = {veh.takeoff_z:.1f} m")
            self._ack(veh, cmd, ACK["accepted"], src)
        elif cmd == M.MAV_CMD_NAV_LAND:
            if cfg.profile == "px4":
                self._set_mode(veh, px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND), "land")
            else:
                self._set_mode(veh, APM_LAND, "land")
            veh.landing = True
            self._ack(veh, cmd, ACK["accepted"], src)
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid, us = int(p[0]), p[1]
            if mid not in DEFAULT_RATES_HZ or mid == M.MAVLINK_MSG_ID_HEARTBEAT:
                self._refuse(veh, cmd, ACK["unsupported"], src, f"message {mid} cannot be streamed")
                return
            j = self._col[mid]
            if us == -1:
                self._period[i, j] = math.inf
            elif us == 0:
                self._period[i, j] = 1.0 / DEFAULT_RATES_HZ[mid]
            elif math.isfinite(us) and 1e6 / _MAX_RATE_HZ <= us <= 1e8:
                self._period[i, j] = us * 1e-6
            else:
                self._refuse(
                    veh,
                    cmd,
                    ACK["denied"],
                    src,
                    f"interval {us} us out of range (>= {1e6 / _MAX_RATE_HZ:.0f} us, 0 or -1)",
                )
                return
            self._due[i, j] = self.t if math.isfinite(self._period[i, j]) else math.inf
            self._ack(veh, cmd, ACK["accepted"], src)
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0])
            if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                self._ack(veh, cmd, ACK["accepted"], src)
                self._send_autopilot_version(veh)
            elif mid in DEFAULT_RATES_HZ:
                self._ack(veh, cmd, ACK["accepted"], src)
                self._send_stream(veh, mid)
            else:
                self._ack(veh, cmd, ACK["unsupported"], src)
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(veh, cmd, ACK["accepted"], src)
            self._send_autopilot_version(veh)
        else:
            self._ack(veh, cmd, ACK["unsupported"], src)

    def _handle_setpoint(self, veh: _Vehicle, msg: Any) -> None:
        cfg = self.cfg
        veh.type_masks[int(msg.type_mask)] = veh.type_masks.get(int(msg.type_mask), 0) + 1
        used = type_mask_fields(int(msg.type_mask))
        frame = int(msg.coordinate_frame)
        allowed = (
            (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED)
            if cfg.profile == "px4"
            else (
                M.MAV_FRAME_LOCAL_NED,
                M.MAV_FRAME_LOCAL_OFFSET_NED,
                M.MAV_FRAME_BODY_NED,
                M.MAV_FRAME_BODY_OFFSET_NED,
            )
        )
        vel = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64)
        pos = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
        if frame not in allowed or not (used["velocity"] or used["position"]):
            veh.bad_setpoints += 1
            return
        if (
            (used["velocity"] and not np.all(np.isfinite(vel)))
            or (used["position"] and not np.all(np.isfinite(pos)))
            or (used["yaw"] and not math.isfinite(msg.yaw))
        ):
            veh.bad_setpoints += 1
            return
        # the stream counts for PX4's "proof of life" whatever the mode
        if self.t - veh.sp_last > PX4_STREAM_GAP_S:
            veh.sp_stream_start = self.t
        veh.sp_last = self.t
        veh.setpoints += 1
        if not self._in_offboard(veh) or (cfg.profile == "ardupilot" and veh.takeoff_z is not None):
            veh.ignored_setpoints += 1
            return
        yaw = float(self.dyn.yaw_ned[veh.idx])
        if frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
            c, s = math.cos(yaw), math.sin(yaw)
            vel = np.array([c * vel[0] - s * vel[1], s * vel[0] + c * vel[1], vel[2]])
            pos = np.array([c * pos[0] - s * pos[1], s * pos[0] + c * pos[1], pos[2]])
        if used["velocity"]:
            v_enu = ned_to_enu(vel)
            if np.linalg.norm(v_enu) > cfg.v_max_mps * (1 + 1e-6):
                veh.clamped_setpoints += 1
            veh.sp_vel_enu = v_enu
            veh.sp_pos_enu = None
        else:
            p_enu = ned_to_enu(pos)
            if frame in (M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_OFFSET_NED):
                p_enu = p_enu + self.dyn.p[veh.idx]
            else:
                p_enu = p_enu + veh.origin_enu
            veh.sp_pos_enu = p_enu
            veh.sp_vel_enu = None
        if used["yaw"]:
            veh.sp_yaw_ned = float(msg.yaw)

    def _handle(self, veh: _Vehicle, msg: Any) -> None:
        mtype = msg.get_type()
        hdr = msg.get_header()
        src = (hdr.srcSystem, hdr.srcComponent)
        c = veh.codec.counters
        tgt = getattr(msg, "target_system", None)
        if tgt is not None and tgt not in (0, veh.sysid):
            c.wrong_target += 1
            return
        tcomp = getattr(msg, "target_component", None)
        if tcomp is not None and tcomp not in (0, 1):
            c.wrong_target += 1
            return
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            self._handle_command(veh, msg, src)
        elif mtype == "SET_POSITION_TARGET_LOCAL_NED":
            if not veh.failed:
                self._handle_setpoint(veh, msg)
        elif mtype == "SET_MODE":
            fake = M.MAVLink_command_long_message(
                veh.sysid,
                1,
                M.MAV_CMD_DO_SET_MODE,
                0,
                float(msg.base_mode),
                float(px4_mode_parts(msg.custom_mode)[0])
                if self.cfg.profile == "px4"
                else float(msg.custom_mode),
                float(px4_mode_parts(msg.custom_mode)[1]),
                0,
                0,
                0,
                0,
            )
            self._handle_command(veh, fake, src)
        elif mtype == "TIMESYNC":
            if msg.tc1 == 0:
                now_ns = int(self.t * 1e9)
                self._send(veh, veh.codec.factory.timesync_encode(now_ns, msg.ts1))
        elif mtype == "HEARTBEAT":
            pass
        else:
            c.ignored += 1

    # ------------------------------------------------------------------ telemetry
    def _send_autopilot_version(self, veh: _Vehicle) -> None:
        caps = (
            M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        )
        if self.cfg.signing_key is not None:
            caps |= M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | getattr(
                M, "MAV_PROTOCOL_CAPABILITY_SIGNING", 0
            )
        sw = (
            (1 << 24) | (15 << 16) | (0 << 8) | 255
            if self.cfg.profile == "px4"
            else (4 << 24) | (5 << 16)
        )
        msg = veh.codec.factory.autopilot_version_encode(
            caps, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x0011, 1000 + veh.sysid
        )
        self._send(veh, msg)

    def _heartbeat(self, veh: _Vehicle) -> Any:
        base = MODE_FLAG_CUSTOM | (MODE_FLAG_ARMED if veh.armed else 0)
        if self._in_offboard(veh) or (
            self.cfg.profile == "px4" and px4_mode_parts(veh.mode)[0] == PX4_MAIN_AUTO
        ):
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if veh.failed:
            status = M.MAV_STATE_EMERGENCY
        elif veh.armed:
            status = M.MAV_STATE_ACTIVE
        else:
            status = M.MAV_STATE_STANDBY
        return veh.codec.factory.heartbeat_encode(
            M.MAV_TYPE_QUADROTOR, self.autopilot, base, veh.mode, status
        )

    def _snapshot(self) -> dict[str, np.ndarray]:
        """Everything the telemetry of this instant needs, computed once for all vehicles."""
        dyn = self.dyn
        att, rates = dyn.attitude()
        return {
            "p_loc": enu_to_ned(dyn.p - self._origins),
            "v_ned": enu_to_ned(dyn.v),
            "att": att,
            "rates": rates,
        }

    def _send_stream(
        self, veh: _Vehicle, mid: int, snap: dict[str, np.ndarray] | None = None
    ) -> None:
        if snap is None:
            snap = self._snapshot()
        i = veh.idx
        f = veh.codec.factory
        t = self.t
        tb = int(t * 1000) & 0xFFFFFFFF
        dyn = self.dyn
        p_loc = snap["p_loc"][i]
        v_ned = snap["v_ned"][i]
        att, rates = snap["att"][i], snap["rates"][i]
        rng = self.noise_rng
        cfg = self.cfg
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            msg = self._heartbeat(veh)
        elif mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            if cfg.lpn_sigma_m > 0:
                p_loc = p_loc + rng.normal(0.0, cfg.lpn_sigma_m, 3)
            msg = f.local_position_ned_encode(tb, *p_loc.tolist(), *v_ned.tolist())
        elif mid == M.MAVLINK_MSG_ID_ATTITUDE:
            msg = f.attitude_encode(tb, *att.tolist(), *rates.tolist())
        elif mid == M.MAVLINK_MSG_ID_HIGHRES_IMU:
            roll, pitch, yaw = att
            r = _rot_ned_from_frd(roll, pitch, yaw)
            a_ned = enu_to_ned(dyn.a[i])
            z = rng.standard_normal(10)
            f_body = (
                r.T @ (a_ned - np.array([0.0, 0.0, 9.80665])) + cfg.imu_accel_sigma_mps2 * z[:3]
            )
            gyro = rates + cfg.imu_gyro_sigma_rps * z[3:6]
            mag = r.T @ _EARTH_MAG_NED_GAUSS + 0.005 * z[6:9]
            alt = cfg.home.alt_m + dyn.p[i, 2]
            press = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588 + 0.01 * z[9]
            msg = f.highres_imu_encode(
                int(t * 1e6),
                *f_body.tolist(),
                *gyro.tolist(),
                *mag.tolist(),
                press,
                0.0,
                alt,
                15.0 - 0.0065 * alt,
                0x1FFF,
                0,
            )
        elif mid == M.MAVLINK_MSG_ID_GPS_RAW_INT:
            noise = rng.normal(0.0, cfg.gps_sigma_m, 3) * np.array([1.0, 1.0, 1.5])
            lla = enu_to_geodetic(dyn.p[i] + noise, cfg.home)
            gs = float(np.hypot(v_ned[0], v_ned[1]))
            cog = (
                (math.degrees(math.atan2(v_ned[1], v_ned[0])) % 360.0) * 100 if gs > 0.2 else 65535
            )
            msg = f.gps_raw_int_encode(
                int(t * 1e6),
                3,
                int(lla[0] * 1e7),
                int(lla[1] * 1e7),
                int(lla[2] * 1000),
                80,
                120,
                int(gs * 100),
                int(cog),
                14,
                int(lla[2] * 1000),
                int(cfg.gps_sigma_m * 1000),
                int(cfg.gps_sigma_m * 1500),
                100,
                0,
                0,
            )
        elif mid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lla = enu_to_geodetic(dyn.p[i], cfg.home)
            hdg = int((math.degrees(att[2]) % 360.0) * 100)
            msg = f.global_position_int_encode(
                tb,
                int(lla[0] * 1e7),
                int(lla[1] * 1e7),
                int(lla[2] * 1000),
                int((dyn.p[i, 2] - veh.origin_enu[2]) * 1000),
                *[int(np.clip(x * 100, -32767, 32767)) for x in v_ned],
                hdg,
            )
        elif mid == M.MAVLINK_MSG_ID_SYS_STATUS:
            sensors = 0b1111 | M.MAV_SYS_STATUS_SENSOR_GPS
            c = veh.codec.counters
            rx = max(1, c.rx_messages + c.rejected)
            drop = int(min(10000, 10000 * c.rejected / rx))
            batt = self._battery[i]
            msg = f.sys_status_encode(
                sensors,
                sensors,
                0 if veh.failed else sensors,
                200,
                int(14800 + 2000 * batt),
                1500 if veh.armed else 50,
                int(100 * batt),
                drop,
                min(c.rejected, 65535),
                0,
                0,
                0,
                0,
            )
        elif mid == M.MAVLINK_MSG_ID_SYSTEM_TIME:
            msg = f.system_time_encode(self._boot_unix_us + int(t * 1e6), tb)
        elif mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            if not veh.airborne:
                landed = M.MAV_LANDED_STATE_ON_GROUND
            elif veh.landing:
                landed = M.MAV_LANDED_STATE_LANDING
            elif veh.takeoff_z is not None:
                landed = M.MAV_LANDED_STATE_TAKEOFF
            else:
                landed = M.MAV_LANDED_STATE_IN_AIR
            msg = f.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, landed)
        elif mid == M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            lla = enu_to_geodetic(veh.origin_enu, cfg.home)
            msg = f.gps_global_origin_encode(
                int(round(lla[0] * 1e7)),
                int(round(lla[1] * 1e7)),
                int(round(lla[2] * 1000)),
                int(t * 1e6),
            )
        else:  # pragma: no cover - guarded by DEFAULT_RATES_HZ
            return
        self._send(veh, msg)

    def _telemetry(self) -> None:
        t = self.t
        due = self._due
        if not (due <= t).any():
            return
        rows, cols = np.nonzero(due <= t)
        snap = self._snapshot()
        mids = self._mids
        for i, j in zip(rows.tolist(), cols.tolist(), strict=True):
            self._send_stream(self.vehicles[i], mids[j], snap)
            nxt = due[i, j] + self._period[i, j]
            due[i, j] = nxt if nxt > t else t + self._period[i, j]

    # ------------------------------------------------------------------ autopilot logic
    def _autopilot_step(self) -> np.ndarray:
        """Velocity command (N, 3) ENU and thrust mask from each vehicle's mode."""
        cfg = self.cfg
        dyn = self.dyn
        t = self.t
        thrust = np.zeros(self.n, dtype=bool)
        on_ground = dyn.on_ground()
        for veh in self.vehicles:
            i = veh.idx
            if veh.idx in self._fail_pending and t >= self._fail_pending[veh.idx]:
                del self._fail_pending[veh.idx]
                veh.failed, veh.armed = True, False
                self._event(veh, "FAILED", "motors stopped, vehicle in EMERGENCY")
                self._statustext(veh, M.MAV_SEVERITY_EMERGENCY, "Motor failure: emergency")
            if veh.failed or not veh.armed:
                self._v_cmd[i] = 0.0
                continue
            thrust[i] = True
            p = dyn.p[i]
            if veh.hold_enu is None:
                veh.hold_enu = p.copy()
            v = np.zeros(3)
            mode = veh.mode
            px4 = cfg.profile == "px4"
            main, sub = px4_mode_parts(mode) if px4 else (None, None)
            offboard = self._in_offboard(veh)
            if px4 and offboard and t - veh.sp_last > PX4_OFFBOARD_LOSS_S:
                veh.failsafes += 1
                self._set_mode(
                    veh,
                    px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER),
                    "failsafe: offboard setpoints lost",
                )
                self._statustext(veh, M.MAV_SEVERITY_WARNING, "Failsafe: offboard lost, Hold")
                offboard = False
                main, sub = PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER
            if veh.takeoff_z is not None and not veh.landing:
                dz = veh.takeoff_z - p[2]
                v[2] = float(np.clip(1.5 * dz, -cfg.climb_speed_mps, cfg.climb_speed_mps))
                v[:2] = _HOLD_KP * (veh.hold_enu[:2] - p[:2])
                if abs(dz) < 0.1:
                    veh.takeoff_z = None
                    veh.hold_enu = np.array([p[0], p[1], p[2] + dz])
                    self._event(veh, "takeoff complete", f"z = {p[2]:.1f} m")
                    if px4 and (main, sub) == (PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF):
                        self._set_mode(
                            veh, px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER), "takeoff done"
                        )
                        veh.hold_enu = np.array([p[0], p[1], p[2] + dz])
            elif veh.landing:
                speed = cfg.land_speed_mps if p[2] < 5.0 else max(cfg.land_speed_mps, 1.5)
                v[2] = -speed
                v[:2] = _HOLD_KP * (veh.hold_enu[:2] - p[:2])
            elif offboard:
                age = t - veh.sp_last
                if not px4 and age > APM_GUIDED_TIMEOUT_S and veh.sp_vel_enu is not None:
                    # ArduCopter: stop if no new velocity command for 3 s
                    veh.sp_vel_enu = None
                    veh.failsafes += 1
                    veh.hold_enu = p.copy()
                    self._event(veh, "guided timeout", "no setpoint for 3 s, stopping")
                if veh.sp_vel_enu is not None:
                    v = veh.sp_vel_enu.copy()
                elif veh.sp_pos_enu is not None:
                    v = _HOLD_KP * (veh.sp_pos_enu - p)
                else:
                    v = _HOLD_KP * (veh.hold_enu - p)
                if veh.sp_yaw_ned is not None and cfg.dynamics == "point-mass":
                    dyn.yaw_ned[i] = veh.sp_yaw_ned
            else:  # hold / loiter / brake / position mode without sticks
                v = _HOLD_KP * (veh.hold_enu - p)
            self._v_cmd[i] = v
            if on_ground[i]:
                if veh.airborne and (v[2] <= 0.0 or veh.landing):
                    if veh.landed_since is None:
                        veh.landed_since = t
                        self._event(veh, "landed")
                    if t - veh.landed_since > (2.0 if px4 else 1.0):
                        veh.armed, veh.landing, veh.airborne = False, False, False
                        veh.landed_since = None
                        self._event(veh, "disarmed", "auto-disarm after landing")
                elif not veh.airborne and v[2] <= 0.05 and t - veh.armed_at > AUTO_DISARM_S:
                    veh.armed = False
                    self._event(veh, "disarmed", "auto-disarm: no takeoff within 10 s")
                    self._statustext(
                        veh, M.MAV_SEVERITY_INFO, "Disarmed by auto preflight disarming"
                    )
            elif dyn.p[i, 2] > 0.3:
                veh.airborne = True
                veh.landed_since = None
        return thrust

    # ------------------------------------------------------------------ io
    def _receive(self) -> None:
        if self._stream_transports:
            for veh in self.vehicles:
                veh.transport.poll()
        try:
            ready, _, _ = select.select(self._fds, [], [], 0)
        except (OSError, ValueError):
            ready = self._fds
        ready_set = set(ready)
        for veh in self.vehicles:
            tr = veh.transport
            if tr.fileno() in ready_set or tr.stream:
                for data, addr in tr.recv():
                    if veh.in_ch is not None:
                        veh.in_ch.submit(self.t, (data, addr))
                    else:
                        self._ingest(veh, data, addr)
            if veh.in_ch is not None and veh.in_ch.pending():
                for data, addr in veh.in_ch.due(self.t):
                    self._ingest(veh, data, addr)

    def _ingest(self, veh: _Vehicle, data: bytes, addr: object) -> None:
        if veh.transport.stream:
            msgs = veh.codec.decode_stream(data)
        else:
            msgs = veh.codec.decode_datagram(data)
        if msgs and addr is not None and not veh.transport.stream:
            self._learn_peer(veh, msgs, addr)
        for m in msgs:
            try:
                self._handle(veh, m)
            except Exception as exc:  # noqa: BLE001 - a bad message never stops the vehicles
                veh.codec.counters.bad_data += 1
                self._event(veh, "message error", f"{m.get_type()}: {type(exc).__name__}: {exc}")

    def _learn_peer(self, veh: _Vehicle, msgs: list, addr: object) -> None:
        """UDP partner: the first system that sends us a HEARTBEAT; it may move to a new address
        (a restarted companion) but nobody else can take its place, and it moves only once the
        old address has been silent for ``PEER_MOVE_SILENCE_S`` (a replayed heartbeat from
        another socket must not divert the replies while the real companion is talking)."""
        tr = veh.transport
        if veh.peer_fixed:
            # like PX4/ArduPilot SITL: replies go to the configured companion port, whoever
            # else sends datagrams here (a replayed heartbeat must not capture the link)
            return
        if addr == tr.peer:
            veh.peer_seen_t = self.t
        for m in msgs:
            if m.get_type() != "HEARTBEAT":
                continue
            hdr = m.get_header()
            ident = (hdr.srcSystem, hdr.srcComponent)
            if veh.peer_identity is None or veh.peer_identity == ident:
                if tr.peer != addr:
                    if veh.peer_identity is not None:
                        if self.t - veh.peer_seen_t < PEER_MOVE_SILENCE_S:
                            return  # the current peer is alive: ignore the impostor
                        self._event(veh, "peer moved", str(addr))
                    tr.set_peer(addr)
                    veh.peer_seen_t = self.t
                veh.peer_identity = ident
            return
        if tr.peer is None:
            tr.set_peer(addr)

    def _flush(self) -> None:
        for veh in self.vehicles:
            if veh.out_ch is not None:
                for data in veh.out_ch.due(self.t):
                    if veh.transport.send(data):
                        veh.codec.counters.tx_datagrams += 1

    def _next_fault_due(self) -> float:
        nxt = math.inf
        for veh in self.vehicles:
            for ch in (veh.out_ch, veh.in_ch):
                if ch is not None:
                    d = ch.next_due()
                    if d is not None and d < nxt:
                        nxt = d
        return nxt

    def schedule_failure(self, vehicle: int, t_s: float | None = None) -> None:
        """Make ``vehicle`` fail at vehicle time ``t_s`` (default: now); callable while running."""
        if not (0 <= vehicle < self.n):
            raise ValueError(f"vehicle must be in 0..{self.n - 1}, got {vehicle}")
        self._fail_pending[vehicle] = self.t if t_s is None else float(t_s)

    def schedule_link_drop(
        self, vehicle: int, t_s: float | None = None, restore_s: float | None = None
    ) -> None:
        """Take the link of ``vehicle`` down from ``t_s`` (None: now) until ``restore_s``."""
        if not (0 <= vehicle < self.n):
            raise ValueError(f"vehicle must be in 0..{self.n - 1}, got {vehicle}")
        veh = self.vehicles[vehicle]
        t0 = self.t if t_s is None else float(t_s)
        for attr in ("out_ch", "in_ch"):
            ch = getattr(veh, attr)
            if ch is None:
                spec = FaultSpec(drop_at_s=t0, restore_at_s=restore_s)
                setattr(veh, attr, FaultyChannel(spec, self.noise_rng.spawn(1)[0]))
            else:
                ch.spec = ch.spec.with_updates(drop_at_s=t0, restore_at_s=restore_s)

    def stop(self) -> None:
        """Ask :meth:`run` to return (safe from a signal handler)."""
        self._stop = True

    def run(self, *, stop_event=None, max_wall_s: float | None = None) -> dict[str, Any]:
        """Run until ``duration_s`` of vehicle time, :meth:`stop`, ``stop_event`` or ``max_wall_s``.

        Returns the statistics dictionary (:meth:`stats`).
        """
        cfg = self.cfg
        h = self.h
        speed = cfg.speed
        max_lag = max(5 * h, 0.1)
        wall0 = time.monotonic()
        self._wall_start = wall0
        self._stream_transports = any(v.transport.stream for v in self.vehicles)
        self._fds = [v.transport.fileno() for v in self.vehicles if v.transport.fileno() >= 0]
        t_base, wall_base = 0.0, wall0
        while not self._stop:
            if stop_event is not None and stop_event.is_set():
                break
            now = time.monotonic()
            if max_wall_s is not None and now - wall0 > max_wall_s:
                self._event(None, "wall-time limit reached")
                break
            target = t_base + (now - wall_base) * speed
            if target - self.t > max_lag:
                # cannot keep up: slow the clock down instead of jumping
                self.slowdowns += 1
                t_base, wall_base = self.t + max_lag, now
                target = t_base
            while self.t + h <= target + 1e-12:
                self._receive()
                thrust = self._autopilot_step()
                self.dyn.step(self._v_cmd, thrust, h)
                self.t += h
                self.steps += 1
                self._battery -= thrust * h / 1800.0
                self._telemetry()
                self._flush()
                if self.t >= self._next_truth:
                    self._truth_t.append(self.t)
                    self._truth_p.append(self.dyn.p.copy())
                    self._next_truth += 0.1
                if cfg.duration_s is not None and self.t >= cfg.duration_s:
                    self._stop = True
                    break
            self._receive()
            self._flush()
            if self._stop:
                break
            nxt = min(self.t + h, self._next_fault_due())
            wait = (nxt - t_base) / speed + wall_base - time.monotonic()
            if wait > 0:
                fds = [v.transport.fileno() for v in self.vehicles if v.transport.fileno() >= 0]
                try:
                    select.select(fds, [], [], min(wait, 0.05))
                except (OSError, ValueError):
                    time.sleep(min(wait, 0.05))
        return self.stats()

    def close(self) -> None:
        for veh in getattr(self, "vehicles", []):
            try:
                veh.transport.close()
            except OSError:
                pass

    # ------------------------------------------------------------------ results
    def truth(self) -> dict[str, np.ndarray]:
        """Ground-truth positions (ENU) sampled every 0.1 s of vehicle time."""
        if not self._truth_t:
            return {"t": np.zeros(0), "p": np.zeros((0, self.n, 3))}
        return {"t": np.array(self._truth_t), "p": np.stack(self._truth_p)}

    def stats(self) -> dict[str, Any]:
        wall = max(time.monotonic() - self._wall_start, 1e-9) if self._wall_start else 0.0
        per = []
        for veh in self.vehicles:
            c = LinkCounters()
            c.add(veh.codec.counters)
            for ch in (veh.out_ch, veh.in_ch):
                if ch is not None:
                    c.fault_dropped += ch.dropped + ch.down_dropped
                    c.fault_duplicated += ch.duplicated
                    c.fault_reordered += ch.reordered
            per.append(
                {
                    "vehicle": veh.idx,
                    "sysid": veh.sysid,
                    "counters": c.to_dict(),
                    "setpoints": veh.setpoints,
                    "setpoint_rate_hz": veh.setpoints / self.t if self.t > 0 else 0.0,
                    "bad_setpoints": veh.bad_setpoints,
                    "clamped_setpoints": veh.clamped_setpoints,
                    "ignored_setpoints": veh.ignored_setpoints,
                    "type_masks": {str(k): v for k, v in veh.type_masks.items()},
                    "commands": dict(veh.commands),
                    "refusals": list(veh.refusals),
                    "failsafes": veh.failsafes,
                    "mode": self.mode_name(veh.mode),
                    "armed": veh.armed,
                    "failed": veh.failed,
                    "p_enu": self.dyn.p[veh.idx].tolist(),
                    "v_enu": self.dyn.v[veh.idx].tolist(),
                }
            )
        return {
            "profile": self.cfg.profile,
            "dynamics": self.cfg.dynamics,
            "n_vehicles": self.n,
            "sim_time_s": self.t,
            "wall_time_s": wall,
            "speed_requested": self.cfg.speed,
            "speed_achieved": self.t / wall if wall > 0 else 0.0,
            "physics_steps": self.steps,
            "slowdowns": self.slowdowns,
            "signing": self.cfg.signing_key is not None,
            "vehicles": per,
            "events": list(self.events),
            "events_dropped": self.events_dropped,
        }


def _rot_ned_from_frd(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )
