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
jumping, so physics and protocol stay consistent.  Between steps the simulator
sleeps; what arrived meanwhile is read at the start of the next step, before its
autopilot step (a command is answered within one step, ``1 / physics_hz``).
"""

from __future__ import annotations

import math
import select
import time
from typing import Any

import numpy as np

from dpafsa.hil.autopilot.commands import CommandHandler
from dpafsa.hil.autopilot.config import (
    APM_GUIDED_TIMEOUT_S,
    AUTO_DISARM_S,
    HOLD_KP,
    MAX_EVENTS,
    PEER_MOVE_SILENCE_S,
    PX4_OFFBOARD_LOSS_S,
    PX4_STREAM_GAP_S,
    PX4_STREAM_MIN_S,
    M,
    SimConfig,
    VehicleState,
)
from dpafsa.hil.autopilot.dynamics import make_dynamics
from dpafsa.hil.autopilot.faults import FaultSpec, FaultyChannel
from dpafsa.hil.autopilot.telemetry import TelemetryStreamer
from dpafsa.hil.mavlink.codec import LinkCounters, MavCodec
from dpafsa.hil.mavlink.modes import (
    APM_LOITER,
    APM_STABILIZE,
    AUTOPILOT_ARDUPILOT,
    AUTOPILOT_PX4,
    PX4_MAIN_AUTO,
    PX4_MAIN_POSCTL,
    PX4_SUB_AUTO_LOITER,
    PX4_SUB_AUTO_TAKEOFF,
    is_offboard,
    mode_name,
    px4_custom_mode,
    px4_mode_parts,
)
from dpafsa.hil.mavlink.ports import autopilot_links
from dpafsa.hil.mavlink.transports import open_transport

__all__ = ["VehicleSimulator"]


class VehicleSimulator:
    """N simulated autopilots behind MAVLink links.

    Parameters
    ----------
    cfg : :class:`~dpafsa.hil.autopilot.config.SimConfig`.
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
        self.vehicles: list[VehicleState] = []
        self.t = 0.0
        try:
            for i, (spec, peer) in enumerate(links):
                tr = open_transport(spec, peer)
                # the local frame starts where the vehicle's estimator started: on the ground
                origin = ground[i].copy() if cfg.local_origin == "spawn" else np.zeros(3)
                veh = VehicleState(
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
        self.origins = np.array([v.origin_enu for v in self.vehicles])
        self.autopilot = AUTOPILOT_PX4 if cfg.profile == "px4" else AUTOPILOT_ARDUPILOT
        self.events: list[dict[str, Any]] = []
        self.events_dropped = 0
        self.steps = 0
        self.slowdowns = 0
        self._wall_start = 0.0
        self._v_cmd = np.zeros((n, 3))
        self.battery = np.ones(n)
        self._stop = False
        self._fail_pending = dict(cfg.fail_at_s)
        self.boot_unix_us = int(time.time() * 1e6)
        self._truth_t: list[float] = []
        self._truth_p: list[np.ndarray] = []
        self._next_truth = 0.0
        self.commands = CommandHandler(self)
        self.telemetry = TelemetryStreamer(self)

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

    def event(self, veh: VehicleState | None, kind: str, detail: str = "") -> None:
        if len(self.events) >= MAX_EVENTS:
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

    def in_offboard(self, veh: VehicleState) -> bool:
        """Whether the vehicle is in PX4 OFFBOARD / ArduCopter GUIDED."""
        return is_offboard(self.autopilot, veh.mode)

    def set_mode(self, veh: VehicleState, mode: int, why: str = "") -> None:
        if mode != veh.mode:
            veh.mode = mode
            self.event(veh, "mode", f"{self.mode_name(mode)}{' (' + why + ')' if why else ''}")
        if not self.in_offboard(veh):
            veh.sp_vel_enu = veh.sp_pos_enu = None
        veh.hold_enu = self.dyn.p[veh.idx].copy()

    def mode_name(self, mode: int) -> str:
        return mode_name(self.autopilot, mode)

    def send(self, veh: VehicleState, msg: Any) -> None:
        data = veh.codec.encode(msg)
        if veh.out_ch is not None:
            veh.out_ch.submit(self.t, data)
        elif veh.transport.send(data):
            veh.codec.counters.tx_datagrams += 1

    def statustext(self, veh: VehicleState, severity: int, text: str) -> None:
        self.send(veh, veh.codec.factory.statustext_encode(severity, text.encode()[:50]))

    def stream_ok(self, veh: VehicleState) -> bool:
        """PX4's rule: setpoints at > 2 Hz for > 1 s before OFFBOARD."""
        return (
            self.t - veh.sp_last <= PX4_STREAM_GAP_S
            and self.t - veh.sp_stream_start >= PX4_STREAM_MIN_S
        )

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
                self.event(veh, "FAILED", "motors stopped, vehicle in EMERGENCY")
                self.statustext(veh, M.MAV_SEVERITY_EMERGENCY, "Motor failure: emergency")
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
            offboard = self.in_offboard(veh)
            if px4 and offboard and t - veh.sp_last > PX4_OFFBOARD_LOSS_S:
                veh.failsafes += 1
                self.set_mode(
                    veh,
                    px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER),
                    "failsafe: offboard setpoints lost",
                )
                self.statustext(veh, M.MAV_SEVERITY_WARNING, "Failsafe: offboard lost, Hold")
                offboard = False
                main, sub = PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER
            if veh.takeoff_z is not None and not veh.landing:
                dz = veh.takeoff_z - p[2]
                v[2] = float(np.clip(1.5 * dz, -cfg.climb_speed_mps, cfg.climb_speed_mps))
                v[:2] = HOLD_KP * (veh.hold_enu[:2] - p[:2])
                if abs(dz) < 0.1:
                    veh.takeoff_z = None
                    veh.hold_enu = np.array([p[0], p[1], p[2] + dz])
                    self.event(veh, "takeoff complete", f"z = {p[2]:.1f} m")
                    if px4 and (main, sub) == (PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF):
                        self.set_mode(
                            veh, px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER), "takeoff done"
                        )
                        veh.hold_enu = np.array([p[0], p[1], p[2] + dz])
            elif veh.landing:
                speed = cfg.land_speed_mps if p[2] < 5.0 else max(cfg.land_speed_mps, 1.5)
                v[2] = -speed
                v[:2] = HOLD_KP * (veh.hold_enu[:2] - p[:2])
            elif offboard:
                age = t - veh.sp_last
                if not px4 and age > APM_GUIDED_TIMEOUT_S and veh.sp_vel_enu is not None:
                    # ArduCopter: stop if no new velocity command for 3 s
                    veh.sp_vel_enu = None
                    veh.failsafes += 1
                    veh.hold_enu = p.copy()
                    self.event(veh, "guided timeout", "no setpoint for 3 s, stopping")
                if veh.sp_vel_enu is not None:
                    v = veh.sp_vel_enu.copy()
                elif veh.sp_pos_enu is not None:
                    v = HOLD_KP * (veh.sp_pos_enu - p)
                else:
                    v = HOLD_KP * (veh.hold_enu - p)
                if veh.sp_yaw_ned is not None and cfg.dynamics == "point-mass":
                    dyn.yaw_ned[i] = veh.sp_yaw_ned
            else:  # hold / loiter / brake / position mode without sticks
                v = HOLD_KP * (veh.hold_enu - p)
            self._v_cmd[i] = v
            if on_ground[i]:
                if veh.airborne and (v[2] <= 0.0 or veh.landing):
                    if veh.landed_since is None:
                        veh.landed_since = t
                        self.event(veh, "landed")
                    if t - veh.landed_since > (2.0 if px4 else 1.0):
                        veh.armed, veh.landing, veh.airborne = False, False, False
                        veh.landed_since = None
                        self.event(veh, "disarmed", "auto-disarm after landing")
                elif not veh.airborne and v[2] <= 0.05 and t - veh.armed_at > AUTO_DISARM_S:
                    veh.armed = False
                    self.event(veh, "disarmed", "auto-disarm: no takeoff within 10 s")
                    self.statustext(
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

    def _ingest(self, veh: VehicleState, data: bytes, addr: object) -> None:
        if veh.transport.stream:
            msgs = veh.codec.decode_stream(data)
        else:
            msgs = veh.codec.decode_datagram(data)
        if msgs and addr is not None and not veh.transport.stream:
            self._learn_peer(veh, msgs, addr)
        for m in msgs:
            try:
                self.commands.handle(veh, m)
            except Exception as exc:  # noqa: BLE001 - a bad message never stops the vehicles
                veh.codec.counters.bad_data += 1
                self.event(veh, "message error", f"{m.get_type()}: {type(exc).__name__}: {exc}")

    def _learn_peer(self, veh: VehicleState, msgs: list, addr: object) -> None:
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
                        self.event(veh, "peer moved", str(addr))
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
                self.event(None, "wall-time limit reached")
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
                self.battery -= thrust * h / 1800.0
                self.telemetry.send_due()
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
                # sleep to the next step (or delayed datagram), not until a datagram
                # arrives: what arrives now is ingested at the same clock t by the next
                # step's _receive, before its autopilot step, so waking for each datagram
                # changes nothing the vehicles do -- it only answers commands up to one
                # step earlier, and on a shared host it preempts the sender (the
                # companion's cycle) once per setpoint datagram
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
