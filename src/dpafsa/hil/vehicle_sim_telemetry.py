"""Telemetry side of the vehicle simulator: heartbeats, AUTOPILOT_VERSION, the streams.

:class:`TelemetryStreams` is a mixin of :class:`dpafsa.hil.vehicle_sim.VehicleSimulator`.
Split by responsibility.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dpafsa.hil.frames import enu_to_geodetic, enu_to_ned
from dpafsa.hil.mavlink import (
    MODE_FLAG_ARMED,
    MODE_FLAG_CUSTOM,
    PX4_MAIN_AUTO,
    px4_mode_parts,
)
from dpafsa.hil.vehicle_sim_config import (
    _EARTH_MAG_NED_GAUSS,
    M,
    _Vehicle,
)


class TelemetryStreams:
    """Heartbeats, autopilot version, sensor and state streams at their rates (a mixin)."""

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
