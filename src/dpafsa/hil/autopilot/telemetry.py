"""Telemetry side of a simulated autopilot: heartbeats, AUTOPILOT_VERSION, the streams.

:class:`TelemetryStreamer` is owned by :class:`~dpafsa.hil.autopilot.simulator.VehicleSimulator`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dpafsa.hil.autopilot.config import (
    DEFAULT_RATES_HZ,
    EARTH_MAG_NED_GAUSS,
    MAX_RATE_HZ,
    STREAM_IDS,
    M,
    SimulatorView,
    VehicleState,
)
from dpafsa.hil.frames import enu_to_geodetic, enu_to_ned
from dpafsa.hil.mavlink.modes import (
    MODE_FLAG_ARMED,
    MODE_FLAG_CUSTOM,
    PX4_MAIN_AUTO,
    px4_mode_parts,
)


class TelemetryStreamer:
    """Heartbeats, autopilot version, sensor and state streams at their rates.

    Owned by a :class:`~dpafsa.hil.autopilot.simulator.VehicleSimulator`
    (``sim``); it keeps the stream schedule: ``period`` and ``due`` (N, M)
    [s, vehicle time] of each vehicle's and message's stream (``mids``).
    """

    def __init__(self, sim: SimulatorView) -> None:
        self.sim = sim
        n = sim.n
        self.mids = list(STREAM_IDS)
        self.col = {mid: j for j, mid in enumerate(self.mids)}
        self.period = np.tile(np.array([1.0 / DEFAULT_RATES_HZ[m] for m in self.mids]), (n, 1))
        # stagger the vehicles' streams a little, as separate autopilots would be
        self.due = (np.arange(n)[:, None] * 0.0013) % self.period

    def set_interval(self, i: int, mid: int, interval_us: float) -> str | None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for vehicle ``i``: None if done, else why not.

        ``interval_us`` -1 stops the stream, 0 restores the default rate.
        """
        j = self.col[mid]
        us = interval_us
        if us == -1:
            self.period[i, j] = math.inf
        elif us == 0:
            self.period[i, j] = 1.0 / DEFAULT_RATES_HZ[mid]
        elif math.isfinite(us) and 1e6 / MAX_RATE_HZ <= us <= 1e8:
            self.period[i, j] = us * 1e-6
        else:
            return f"interval {us} us out of range (>= {1e6 / MAX_RATE_HZ:.0f} us, 0 or -1)"
        self.due[i, j] = self.sim.t if math.isfinite(self.period[i, j]) else math.inf
        return None

    def send_autopilot_version(self, veh: VehicleState) -> None:
        sim = self.sim
        caps = (
            M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        )
        if sim.cfg.signing_key is not None:
            caps |= M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | getattr(
                M, "MAV_PROTOCOL_CAPABILITY_SIGNING", 0
            )
        sw = (
            (1 << 24) | (15 << 16) | (0 << 8) | 255
            if sim.cfg.profile == "px4"
            else (4 << 24) | (5 << 16)
        )
        msg = veh.codec.factory.autopilot_version_encode(
            caps, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x26AC, 0x0011, 1000 + veh.sysid
        )
        sim.send(veh, msg)

    def heartbeat(self, veh: VehicleState) -> Any:
        sim = self.sim
        base = MODE_FLAG_CUSTOM | (MODE_FLAG_ARMED if veh.armed else 0)
        if sim.in_offboard(veh) or (
            sim.cfg.profile == "px4" and px4_mode_parts(veh.mode)[0] == PX4_MAIN_AUTO
        ):
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if veh.failed:
            status = M.MAV_STATE_EMERGENCY
        elif veh.armed:
            status = M.MAV_STATE_ACTIVE
        else:
            status = M.MAV_STATE_STANDBY
        return veh.codec.factory.heartbeat_encode(
            M.MAV_TYPE_QUADROTOR, sim.autopilot, base, veh.mode, status
        )

    def snapshot(self) -> dict[str, np.ndarray]:
        """Everything the telemetry of this instant needs, computed once for all vehicles."""
        sim = self.sim
        dyn = sim.dyn
        att, rates = dyn.attitude()
        return {
            "p_loc": enu_to_ned(dyn.p - sim.origins),
            "v_ned": enu_to_ned(dyn.v),
            "att": att,
            "rates": rates,
        }

    def send_stream(
        self, veh: VehicleState, mid: int, snap: dict[str, np.ndarray] | None = None
    ) -> None:
        sim = self.sim
        if snap is None:
            snap = self.snapshot()
        i = veh.idx
        f = veh.codec.factory
        t = sim.t
        tb = int(t * 1000) & 0xFFFFFFFF
        dyn = sim.dyn
        p_loc = snap["p_loc"][i]
        v_ned = snap["v_ned"][i]
        att, rates = snap["att"][i], snap["rates"][i]
        rng = sim.noise_rng
        cfg = sim.cfg
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            msg = self.heartbeat(veh)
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
            mag = r.T @ EARTH_MAG_NED_GAUSS + 0.005 * z[6:9]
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
            batt = sim.battery[i]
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
            msg = f.system_time_encode(sim.boot_unix_us + int(t * 1e6), tb)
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
        sim.send(veh, msg)

    def send_due(self) -> None:
        sim = self.sim
        t = sim.t
        due = self.due
        if not (due <= t).any():
            return
        rows, cols = np.nonzero(due <= t)
        snap = self.snapshot()
        mids = self.mids
        for i, j in zip(rows.tolist(), cols.tolist(), strict=True):
            self.send_stream(sim.vehicles[i], mids[j], snap)
            nxt = due[i, j] + self.period[i, j]
            due[i, j] = nxt if nxt > t else t + self.period[i, j]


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
