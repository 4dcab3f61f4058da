"""Command side of a simulated autopilot: modes, COMMAND_LONG/INT and ACKs, setpoints.

:class:`CommandHandler` is owned by :class:`~dpafsa.hil.autopilot.simulator.VehicleSimulator`
and answers the messages each vehicle receives, with the profile's rules
(PX4 or ArduCopter).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dpafsa.hil.autopilot.config import (
    ACK,
    ACK_NAMES,
    DEFAULT_RATES_HZ,
    PX4_STREAM_GAP_S,
    PX4_TAKEOFF_DEFAULT_M,
    M,
    SimulatorView,
    VehicleState,
)
from dpafsa.hil.frames import ned_to_enu
from dpafsa.hil.mavlink.modes import (
    APM_BRAKE,
    APM_GUIDED,
    APM_LAND,
    APM_LOITER,
    APM_STABILIZE,
    MODE_FLAG_CUSTOM,
    PX4_MAIN_AUTO,
    PX4_MAIN_OFFBOARD,
    PX4_MODE_NAMES,
    PX4_SUB_AUTO_LAND,
    PX4_SUB_AUTO_TAKEOFF,
    px4_custom_mode,
    px4_mode_parts,
    type_mask_fields,
)


class CommandHandler:
    """What a simulated autopilot does with the messages it receives.

    Owned by a :class:`~dpafsa.hil.autopilot.simulator.VehicleSimulator`
    (``sim``), whose vehicles, clock, dynamics and telemetry it acts on.
    """

    def __init__(self, sim: SimulatorView) -> None:
        self.sim = sim

    # ------------------------------------------------------------------ replies
    def ack(self, veh: VehicleState, command: int, result: int, src: tuple[int, int]) -> None:
        sim = self.sim
        sim.send(veh, veh.codec.factory.command_ack_encode(command, result, 0, 0, src[0], src[1]))
        key = f"{command}:{ACK_NAMES.get(result, result)}"
        veh.commands[key] = veh.commands.get(key, 0) + 1

    def refuse(self, veh: VehicleState, command: int, result: int, src, text: str) -> None:
        sim = self.sim
        veh.refusals.append(f"t={sim.t:.2f} cmd {command}: {ACK_NAMES.get(result, result)}: {text}")
        sim.event(veh, "refused", f"command {command}: {text}")
        sim.statustext(veh, M.MAV_SEVERITY_CRITICAL, text)
        self.ack(veh, command, result, src)

    # ------------------------------------------------------------------ commands
    def handle_command(self, veh: VehicleState, msg: Any, src: tuple[int, int]) -> None:
        sim = self.sim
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
            self.ack(veh, cmd, ACK["denied"], src)
            return
        if needed:
            p[needed:6] = [x if math.isfinite(x) and abs(x) < 1e9 else 0.0 for x in p[needed:6]]
        i = veh.idx
        cfg = sim.cfg
        if veh.failed:
            self.ack(veh, cmd, ACK["failed"], src)
            return
        if cmd == M.MAV_CMD_DO_SET_MODE:
            if not (int(p[0]) & MODE_FLAG_CUSTOM):
                self.refuse(veh, cmd, ACK["unsupported"], src, "only custom modes are supported")
                return
            if cfg.profile == "px4":
                main, sub = int(p[1]), int(p[2])
                if (main, sub) not in PX4_MODE_NAMES or (main, sub) == (PX4_MAIN_AUTO, 0):
                    self.refuse(
                        veh,
                        cmd,
                        ACK["denied"],
                        src,
                        f"PX4 mode main {main} sub {sub} not available",
                    )
                    return
                if main == PX4_MAIN_OFFBOARD and not sim.stream_ok(veh):
                    self.refuse(
                        veh,
                        cmd,
                        ACK["denied"],
                        src,
                        "Offboard refused: no setpoint stream (> 2 Hz for > 1 s)",
                    )
                    return
                sim.set_mode(veh, px4_custom_mode(main, sub), "commanded")
                takeoff = (main, sub) == (PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF)
                veh.takeoff_z = (
                    max(sim.dyn.p[i, 2], 0.0) + PX4_TAKEOFF_DEFAULT_M if takeoff else None
                )
                veh.landing = (main, sub) == (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND)
            else:
                mode = int(p[1])
                if mode not in (APM_STABILIZE, APM_GUIDED, APM_LOITER, APM_LAND, APM_BRAKE):
                    self.refuse(
                        veh, cmd, ACK["denied"], src, f"ArduCopter mode {mode} not available"
                    )
                    return
                sim.set_mode(veh, mode, "commanded")
                veh.landing = mode == APM_LAND
                veh.takeoff_z = None
            self.ack(veh, cmd, ACK["accepted"], src)
        elif cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = int(round(p[1])) == 21196
            if p[0] >= 0.5:
                if veh.armed:
                    self.ack(veh, cmd, ACK["accepted"], src)
                    return
                if cfg.profile == "px4" and sim.in_offboard(veh) and not sim.stream_ok(veh):
                    self.refuse(
                        veh, cmd, ACK["denied"], src, "Arming denied: no offboard setpoints"
                    )
                    return
                if cfg.profile == "ardupilot" and veh.mode not in (
                    APM_STABILIZE,
                    APM_GUIDED,
                    APM_LOITER,
                ):
                    self.refuse(veh, cmd, ACK["failed"], src, "Arm: mode not armable")
                    return
                if not bool(sim.dyn.on_ground()[i]) and not force:
                    self.refuse(veh, cmd, ACK["denied"], src, "Arming denied: not landed")
                    return
                veh.armed, veh.armed_at, veh.airborne = True, sim.t, False
                sim.event(veh, "armed")
                self.ack(veh, cmd, ACK["accepted"], src)
            else:
                if veh.armed and veh.airborne and not force:
                    self.refuse(veh, cmd, ACK["denied"], src, "Disarming denied: not landed")
                    return
                veh.armed = False
                sim.event(veh, "disarmed", "commanded")
                self.ack(veh, cmd, ACK["accepted"], src)
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            if not veh.armed:
                self.refuse(veh, cmd, ACK["denied"], src, "Takeoff denied: disarmed")
                return
            if cfg.profile == "px4":
                z_t = (
                    (p[6] - cfg.home.alt_m - veh.origin_enu[2]) if math.isfinite(p[6]) else math.nan
                )
                if not math.isfinite(z_t) or z_t <= sim.dyn.p[i, 2]:
                    z_t = sim.dyn.p[i, 2] + PX4_TAKEOFF_DEFAULT_M
                sim.set_mode(veh, px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF), "takeoff")
            else:
                if veh.mode != APM_GUIDED:
                    self.refuse(veh, cmd, ACK["failed"], src, "Takeoff: mode must be GUIDED")
                    return
                if not math.isfinite(p[6]) or p[6] <= 0:
                    self.refuse(veh, cmd, ACK["failed"], src, "Takeoff: altitude must be > 0")
                    return
                z_t = veh.origin_enu[2] + p[6]
            veh.takeoff_z = float(min(z_t, 500.0))
            sim.event(veh, "takeoff", f"to z = {veh.takeoff_z:.1f} m")
            self.ack(veh, cmd, ACK["accepted"], src)
        elif cmd == M.MAV_CMD_NAV_LAND:
            if cfg.profile == "px4":
                sim.set_mode(veh, px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND), "land")
            else:
                sim.set_mode(veh, APM_LAND, "land")
            veh.landing = True
            self.ack(veh, cmd, ACK["accepted"], src)
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid, us = int(p[0]), p[1]
            if mid not in DEFAULT_RATES_HZ or mid == M.MAVLINK_MSG_ID_HEARTBEAT:
                self.refuse(veh, cmd, ACK["unsupported"], src, f"message {mid} cannot be streamed")
                return
            problem = sim.telemetry.set_interval(i, mid, us)
            if problem is not None:
                self.refuse(veh, cmd, ACK["denied"], src, problem)
                return
            self.ack(veh, cmd, ACK["accepted"], src)
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0])
            if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                self.ack(veh, cmd, ACK["accepted"], src)
                sim.telemetry.send_autopilot_version(veh)
            elif mid in DEFAULT_RATES_HZ:
                self.ack(veh, cmd, ACK["accepted"], src)
                sim.telemetry.send_stream(veh, mid)
            else:
                self.ack(veh, cmd, ACK["unsupported"], src)
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self.ack(veh, cmd, ACK["accepted"], src)
            sim.telemetry.send_autopilot_version(veh)
        else:
            self.ack(veh, cmd, ACK["unsupported"], src)

    def handle_setpoint(self, veh: VehicleState, msg: Any) -> None:
        sim = self.sim
        cfg = sim.cfg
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
        if sim.t - veh.sp_last > PX4_STREAM_GAP_S:
            veh.sp_stream_start = sim.t
        veh.sp_last = sim.t
        veh.setpoints += 1
        if not sim.in_offboard(veh) or (cfg.profile == "ardupilot" and veh.takeoff_z is not None):
            veh.ignored_setpoints += 1
            return
        yaw = float(sim.dyn.yaw_ned[veh.idx])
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
                p_enu = p_enu + sim.dyn.p[veh.idx]
            else:
                p_enu = p_enu + veh.origin_enu
            veh.sp_pos_enu = p_enu
            veh.sp_vel_enu = None
        if used["yaw"]:
            veh.sp_yaw_ned = float(msg.yaw)

    def handle(self, veh: VehicleState, msg: Any) -> None:
        sim = self.sim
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
            self.handle_command(veh, msg, src)
        elif mtype == "SET_POSITION_TARGET_LOCAL_NED":
            if not veh.failed:
                self.handle_setpoint(veh, msg)
        elif mtype == "SET_MODE":
            fake = M.MAVLink_command_long_message(
                veh.sysid,
                1,
                M.MAV_CMD_DO_SET_MODE,
                0,
                float(msg.base_mode),
                float(px4_mode_parts(msg.custom_mode)[0])
                if sim.cfg.profile == "px4"
                else float(msg.custom_mode),
                float(px4_mode_parts(msg.custom_mode)[1]),
                0,
                0,
                0,
                0,
            )
            self.handle_command(veh, fake, src)
        elif mtype == "TIMESYNC":
            if msg.tc1 == 0:
                now_ns = int(sim.t * 1e9)
                sim.send(veh, veh.codec.factory.timesync_encode(now_ns, msg.ts1))
        elif mtype == "HEARTBEAT":
            pass
        else:
            c.ignored += 1
