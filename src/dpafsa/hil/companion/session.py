"""The companion's MAVLink session: links, counters, events, send/receive, commands, ACK waits.

A :class:`Session` owns one :class:`~dpafsa.hil.companion.link_state.VehicleLink`
per vehicle and the vehicles' aligned clock (``clock_s``: the newest
LOCAL_POSITION_NED ``time_boot_ms``).  :meth:`Session.pump` is one turn of the
I/O loop: receive, heartbeats, command retries, and the control tick
(``tick_fn``) whenever the vehicle clock crosses the next tick time.  The
mission phases (:mod:`dpafsa.hil.companion.mission`) drive it.
"""

from __future__ import annotations

import math
import select
import time
from typing import Any

import numpy as np
from numba import njit

from dpafsa.hil.companion.config import (
    AUTOPILOT_NAMES,
    COMMAND_NAMES,
    LOST_STATES,
    PEER_MOVE_SILENCE_S,
    RESULT_NAMES,
    TICK_EPS_S,
    CompanionConfig,
    FlightAborted,
    M,
)
from dpafsa.hil.companion.link_state import PendingCommand, VehicleLink
from dpafsa.hil.companion.shaper import guard_setpoints
from dpafsa.hil.frames import enu_to_ned, geodetic_to_enu, ned_to_enu
from dpafsa.hil.mavlink.batch import (
    BATCH_MIN_FRAMES,
    BatchDecoder,
    MessageLayout,
    decode_datagrams,
    encode_payloads,
)
from dpafsa.hil.mavlink.codec import MavCodec
from dpafsa.hil.mavlink.modes import (
    AUTOPILOT_INVALID,
    TYPE_MASK_VELOCITY,
    TYPE_MASK_VELOCITY_YAW,
    is_offboard,
)
from dpafsa.hil.mavlink.transports import open_transport


class Session:
    """The MAVLink side of a companion flying ``n`` vehicles through ``cfg.links``.

    Parameters
    ----------
    cfg : :class:`~dpafsa.hil.companion.config.CompanionConfig`.
    v_max_mps : speed limit of the setpoints [m/s] (the scenario's).
    log : callable taking one-line progress strings.

    Public state (read by the mission phases): ``links``, ``counters``,
    ``events``, ``autopilot`` (set once connected), ``clock_s`` / ``clock_wall``
    (aligned vehicle clock [s] and the monotonic wall time it last advanced),
    ``t_start`` (vehicle time of mission t = 0), ``phase``, ``speed_est``
    (vehicle seconds per wall second), ``tick_fn`` / ``next_tick``, ``stop`` and
    ``ending``.
    """

    def __init__(self, cfg: CompanionConfig, *, v_max_mps: float, log=None) -> None:
        self.cfg = cfg
        self.v_max = float(v_max_mps)
        self.dt = 1.0 / cfg.rate_hz
        self.n = len(cfg.links)
        self.log = log or (lambda s: None)
        self.links: list[VehicleLink] = []
        self.events: list[dict[str, Any]] = []
        self.counters = {
            "setpoints_sent": 0,
            "nonfinite_setpoints": 0,
            "clipped_setpoints": 0,
            "missed_ticks": 0,
            "ticks": 0,
            "mode_recoveries": 0,
            "stale_extrapolations": 0,
        }
        self.lost: dict[int, dict[str, Any]] = {}
        self.autopilot: int | None = None
        self.clock_s: float | None = None  # aligned vehicle clock [s]
        self.clock_wall = 0.0
        self.next_tick: float | None = None
        self.tick_fn = None
        self.stop = False
        self.ending = False
        self.phase = "setup"
        self.t_start: float | None = None
        self.speed_est = 1.0
        self._speed_est_n = 0
        self._speed_ref: tuple[float, float] | None = None
        self._last_hb_wall = -math.inf
        self._last_hb_clock = -math.inf
        self.yaw_ned = np.zeros(self.n)
        self.batch_rx = BatchDecoder()
        self._spt = MessageLayout.of("SET_POSITION_TARGET_LOCAL_NED")
        # the fleet's newest LOCAL_POSITION_NED, one row per link (NED p, v; the links'
        # p_ned / v_ned are views of it) and its vehicle time [s] (nan: none yet)
        self._lpn = np.zeros((self.n, 6))
        self._lpn_t = np.full(self.n, np.nan)
        self._all_idx = list(range(self.n))
        # setpoint payloads, rows in the order of the links sent to; the fields the
        # setpoints do not use stay zero, the frame is always LOCAL_NED
        self._sp_pay = np.zeros(self.n, dtype=self._spt.dtype)
        self._sp_pay["coordinate_frame"] = M.MAV_FRAME_LOCAL_NED
        self._sp_raw = self._sp_pay.view(np.uint8).reshape(self.n, self._spt.size)
        self._sp_v = _field_block(self._sp_pay, ("vx", "vy", "vz"))
        try:
            for i, spec in enumerate(cfg.links):
                tr = open_transport(spec)
                codec = MavCodec(cfg.sysid, cfg.compid, signing_key=cfg.signing_key, link_id=i)
                self.links.append(
                    VehicleLink(i, spec, tr, codec, p_ned=self._lpn[i, :3], v_ned=self._lpn[i, 3:])
                )
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        for ln in self.links:
            try:
                ln.transport.close()
            except OSError:
                pass

    def mission_time(self) -> float | None:
        """Mission time [s] of the vehicle clock (None before the mission)."""
        if self.t_start is None or self.clock_s is None:
            return None
        return self.clock_s - self.t_start

    # ------------------------------------------------------------------ vehicles
    def alive_links(self) -> list[VehicleLink]:
        return [ln for ln in self.links if not ln.lost]

    def in_offboard(self, ln: VehicleLink) -> bool:
        """Whether the vehicle's last heartbeat says PX4 OFFBOARD / ArduCopter GUIDED."""
        return is_offboard(self.autopilot, ln.custom_mode)

    def state_enu(self, t_tick: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p, v, age) at ``t_tick`` from the latest telemetry, extrapolated with v.

        p, v : (N, 3) ENU [m, m/s] (zero for a vehicle never heard from); age : (N,)
        [s, vehicle time] of each vehicle's newest LOCAL_POSITION_NED (inf if none).
        A sample at most ``telemetry_timeout_s`` old is extrapolated to ``t_tick``.
        """
        links = self.links
        n = self.n
        offset = np.array([ln.clock_offset_s for ln in links], dtype=np.float64)
        zero = np.zeros(3)
        origin = np.array([ln.origin_enu if ln.origin_enu is not None else zero for ln in links])
        p, v, age = np.empty((n, 3)), np.empty((n, 3)), np.empty(n)
        self.counters["stale_extrapolations"] += extrapolate_states(
            ned_to_enu(self._lpn.reshape(n, 2, 3)),
            origin,
            self._lpn_t,
            offset,
            float(t_tick),
            float(self.cfg.telemetry_timeout_s),
            1.5 * self.dt,
            p,
            v,
            age,
        )
        return p, v, age

    def mark_lost(self, ln: VehicleLink, reason: str) -> None:
        if ln.lost:
            return
        ln.lost = True
        t = self.mission_time()
        self.lost[ln.idx] = {
            "t_s": None if t is None else round(t, 3),
            "phase": self.phase,
            "reason": reason,
        }
        self.event(ln, "LOST", reason)

    def health_problem(
        self, ln: VehicleLink, age_s: float, *, now: float | None = None
    ) -> str | None:
        """Why ``ln`` is to be marked lost now (telemetry age, EMERGENCY, disarmed), or None.

        Lost on age only if the newest sample is old on the vehicle clock *and*
        nothing came from it for as long in wall time: a companion that stalled
        (busy host) and is still draining its sockets must not declare healthy
        vehicles lost.  now : ``time.monotonic()`` of the check (None: read it).
        """
        timeout = self.cfg.telemetry_timeout_s
        wall_silent = (time.monotonic() if now is None else now) - ln.lpn_wall
        if age_s > timeout and wall_silent > timeout / max(self.speed_est, 0.05):
            return f"telemetry timeout ({age_s:.2f} s > {timeout:g} s)"
        if ln.system_status in LOST_STATES:
            return f"vehicle reports MAV_STATE {ln.system_status} (emergency)"
        if not ln.armed and ln.hb_count:
            return "vehicle disarmed in flight"
        return None

    def send_velocities(self, links: list[VehicleLink], v_enu: np.ndarray, t_tick: float) -> None:
        """Send one SET_POSITION_TARGET_LOCAL_NED velocity setpoint to each of ``links``.

        ``v_enu`` (N, 3) [m/s] is indexed by vehicle; non-finite rows become a
        hold (zero), rows faster than v_max are scaled onto it (both counted).
        """
        if not links:
            return
        idx = [ln.idx for ln in links]
        v_enu = np.asarray(v_enu, dtype=np.float64)
        if idx != self._all_idx:  # (every link in vehicle order: every row as it is)
            v_enu = v_enu[idx]
        v, nonfinite, clipped = guard_setpoints(v_enu, self.v_max)
        self.counters["nonfinite_setpoints"] += int(np.count_nonzero(nonfinite))
        self.counters["clipped_setpoints"] += int(np.count_nonzero(clipped))
        v_ned = enu_to_ned(v)
        mask = TYPE_MASK_VELOCITY_YAW if self.cfg.yaw else TYPE_MASK_VELOCITY
        if self.cfg.signing_key is None and len(links) >= BATCH_MIN_FRAMES:
            self._send_setpoint_frames(links, idx, v_ned, mask, t_tick)
        else:  # a few vehicles or signed frames: pymavlink packs (and signs) each
            for k, ln in enumerate(links):
                msg = ln.codec.factory.set_position_target_local_ned_encode(
                    self._time_boot_ms(ln, t_tick),
                    ln.sysid,
                    ln.compid,
                    M.MAV_FRAME_LOCAL_NED,
                    mask,
                    0.0,
                    0.0,
                    0.0,
                    float(v_ned[k, 0]),
                    float(v_ned[k, 1]),
                    float(v_ned[k, 2]),
                    0.0,
                    0.0,
                    0.0,
                    float(self.yaw_ned[ln.idx]) if self.cfg.yaw else 0.0,
                    0.0,
                )
                self.send(ln, msg)
        for ln in links:
            if t_tick - ln.last_sp_t > 0.4:  # the stream restarts (PX4 needs > 1 s of it again)
                ln.stream_since = t_tick
            ln.last_sp_t = t_tick
            ln.setpoints_sent += 1
        self.counters["setpoints_sent"] += len(links)

    @staticmethod
    def _time_boot_ms(ln: VehicleLink, t_tick: float) -> int:
        return int((t_tick + ln.clock_offset_s) * 1000) & 0xFFFFFFFF

    def _send_setpoint_frames(
        self, links: list[VehicleLink], idx: list[int], v_ned: np.ndarray, mask: int, t_tick: float
    ) -> None:
        """SET_POSITION_TARGET_LOCAL_NED to every link in one numpy pass (unsigned links)."""
        k = len(links)
        pay = self._sp_pay[:k]
        pay["time_boot_ms"] = [self._time_boot_ms(ln, t_tick) for ln in links]
        pay["target_system"] = [ln.sysid or 0 for ln in links]
        pay["target_component"] = [ln.compid for ln in links]
        pay["type_mask"] = mask
        self._sp_v[:k] = v_ned
        if self.cfg.yaw:
            pay["yaw"] = self.yaw_ned[idx]
        seq = np.array([ln.codec.next_seq() for ln in links], dtype=np.int64)
        frames = encode_payloads(
            self._spt, self._sp_raw[:k], seq=seq, sysid=self.cfg.sysid, compid=self.cfg.compid
        )
        for ln, data in zip(links, frames, strict=True):
            ln.codec.count_tx(len(data))
            if ln.transport.send(data):
                ln.codec.counters.tx_datagrams += 1

    # ------------------------------------------------------------------ events, sending

    def event(self, link: VehicleLink | None, kind: str, detail: str = "") -> None:
        if len(self.events) >= 2000:
            self.counters["events_dropped"] = self.counters.get("events_dropped", 0) + 1
            return
        t = None if self.t_start is None or self.clock_s is None else self.clock_s - self.t_start
        self.events.append(
            {
                "t_mission_s": None if t is None else round(t, 4),
                "vehicle": None if link is None else link.idx,
                "event": kind,
                "detail": detail,
            }
        )
        who = "companion" if link is None else link.name
        ts = f"t={t:8.3f}" if t is not None else "t=   -    "
        self.log(f"[{ts}] {who}: {kind}{' - ' + detail if detail else ''}")

    def send(self, link: VehicleLink, msg: Any) -> None:
        data = link.codec.encode(msg)
        if link.transport.send(data):
            link.codec.counters.tx_datagrams += 1

    def heartbeats(self) -> None:
        now = time.monotonic()
        due = (
            (now - self._last_hb_wall >= 1.0)
            if self.clock_s is None
            else (self.clock_s - self._last_hb_clock >= 1.0 or now - self._last_hb_wall >= 2.0)
        )
        if not due:
            return
        self._last_hb_wall = now
        if self.clock_s is not None:
            self._last_hb_clock = self.clock_s
        for ln in self.links:
            msg = ln.codec.factory.heartbeat_encode(
                M.MAV_TYPE_ONBOARD_CONTROLLER, AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE
            )
            self.send(ln, msg)

    def command(self, link: VehicleLink, command: int, *params: float) -> PendingCommand:
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        pend = PendingCommand(command, p, time.monotonic())
        link.pending[command] = pend
        self.send_command(link, pend, 0)
        return pend

    def send_command(self, link: VehicleLink, pend: PendingCommand, confirmation: int) -> None:
        msg = link.codec.factory.command_long_encode(
            link.sysid or 0, link.compid, pend.command, confirmation, *pend.params
        )
        self.send(link, msg)

    def _update_speed(self) -> None:
        """Estimate vehicle-clock seconds per wall second (the simulator's --speed) over ~1 s."""
        ref = self._speed_ref
        if ref is None:
            self._speed_ref = (self.clock_s, self.clock_wall)
            return
        dw = self.clock_wall - ref[1]
        if dw >= 1.0:
            rate = (self.clock_s - ref[0]) / dw
            if rate > 0:
                self.speed_est = (
                    rate if self._speed_est_n == 0 else 0.7 * self.speed_est + 0.3 * rate
                )
                self._speed_est_n += 1
            self._speed_ref = (self.clock_s, self.clock_wall)

    def retry_commands(self) -> None:
        now = time.monotonic()
        for ln in self.links:
            for pend in ln.pending.values():
                if pend.done or now - pend.sent_wall < self.cfg.command_timeout_s:
                    continue
                if pend.tries > self.cfg.command_retries:
                    pend.done = True  # result stays None: timed out
                    continue
                pend.sent_wall = now
                self.send_command(ln, pend, pend.tries)
                pend.tries += 1

    # ------------------------------------------------------------------ receiving
    def _track_seq(self, ln: VehicleLink, seq: int) -> None:
        ln.seq_received += 1
        if ln.last_seq is None:
            ln.last_seq = seq
            return
        d = (seq - ln.last_seq) % 256
        if d == 0:
            ln.seq_dup += 1
        elif d < 128:
            ln.seq_lost += d - 1
            ln.last_seq = seq
        else:  # a late (reordered) packet we had counted as lost
            ln.seq_late += 1
            ln.seq_lost = max(0, ln.seq_lost - 1)

    def _handle(self, ln: VehicleLink, msg: Any, addr: object) -> None:
        hdr = msg.get_header()
        mtype = msg.get_type()
        c = ln.codec.counters
        if ln.sysid is None:
            if mtype == "HEARTBEAT" and msg.autopilot != AUTOPILOT_INVALID:
                others = [o for o in self.links if o.sysid == hdr.srcSystem and o is not ln]
                if others:
                    raise FlightAborted(
                        f"links {others[0].idx} and {ln.idx} both reach system id {hdr.srcSystem}; "
                        "each vehicle needs its own link and system id"
                    )
                ln.sysid, ln.compid = hdr.srcSystem, hdr.srcComponent
                ln.autopilot = int(msg.autopilot)
                if not ln.transport.stream:
                    ln.transport.set_peer(addr)
                    ln.peer_seen_wall = time.monotonic()
                self.event(
                    ln,
                    "heartbeat",
                    f"autopilot {AUTOPILOT_NAMES.get(ln.autopilot, ln.autopilot)} "
                    f"via {ln.spec.url()}",
                )
            else:
                c.unexpected_sysid += 1
                return
        if hdr.srcSystem != ln.sysid:
            c.unexpected_sysid += 1
            return
        if hdr.srcComponent != ln.compid:
            c.ignored += 1
            return
        if not ln.transport.stream and addr is not None:
            now = time.monotonic()
            if getattr(ln.transport, "peer", None) == addr:
                ln.peer_seen_wall = now
            elif mtype == "HEARTBEAT" and now - ln.peer_seen_wall >= PEER_MOVE_SILENCE_S:
                # the vehicle moved to another port (a restart): follow it, but only once
                # the old address fell silent, so a replayed heartbeat cannot divert commands
                ln.transport.set_peer(addr)
                ln.peer_seen_wall = now
                self.event(ln, "vehicle moved", str(addr))
            else:
                c.ignored += 1
                return
        self._track_seq(ln, hdr.seq)
        ln.msg_counts[mtype] = ln.msg_counts.get(mtype, 0) + 1
        if mtype == "LOCAL_POSITION_NED":
            vals = x, y, z, vx, vy, vz = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
            lim = 1e6  # finite and plausible (a comparison with NaN is False)
            if not (
                -lim < x < lim
                and -lim < y < lim
                and -lim < z < lim
                and -lim < vx < lim
                and -lim < vy < lim
                and -lim < vz < lim
            ):
                c.bad_data += 1
                return
            t = msg.time_boot_ms * 1e-3
            if ln.lpn_t is not None:
                if t <= ln.lpn_t:  # old or duplicated sample: keep the newest
                    return
                if t - ln.lpn_t > 30.0:  # a clock jump no real vehicle makes: do not follow it
                    c.bad_data += 1
                    return
                ln.lpn_gaps.append(t - ln.lpn_t)
            else:
                ln.lpn_first_t = t
            ln.lpn_t = t
            ln.lpn_wall = time.monotonic()
            self._lpn[ln.idx] = vals  # ln.p_ned, ln.v_ned
            self._lpn_t[ln.idx] = t
            aligned = t - ln.clock_offset_s
            if self.clock_s is None or aligned > self.clock_s:
                self.clock_s = aligned
                self.clock_wall = ln.lpn_wall
                self._update_speed()
        elif mtype == "HEARTBEAT":
            ln.hb_count += 1
            ln.base_mode, ln.custom_mode, ln.system_status = (
                msg.base_mode,
                msg.custom_mode,
                msg.system_status,
            )
        elif mtype == "COMMAND_ACK":
            tgt = getattr(msg, "target_system", 0)
            if tgt not in (0, self.cfg.sysid):
                c.wrong_target += 1
                return
            pend = ln.pending.get(int(msg.command))
            if pend is not None and not pend.done and msg.result != M.MAV_RESULT_IN_PROGRESS:
                pend.result = int(msg.result)
                pend.done = True
        elif mtype == "GPS_GLOBAL_ORIGIN":
            lla = np.array([msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3])
            if self.cfg.origin == "auto" and np.all(np.isfinite(lla)) and abs(lla[0]) <= 90:
                o = geodetic_to_enu(lla, self.cfg.home)
                if np.linalg.norm(o) < 1e5:  # a plausible local origin, within 100 km of home
                    ln.origin_enu = o
                    ln.origin_source = "GPS_GLOBAL_ORIGIN"
        elif mtype == "STATUSTEXT":
            text = (
                msg.text.decode(errors="replace") if isinstance(msg.text, bytes) else str(msg.text)
            )
            ln.statustext.append((time.monotonic(), int(msg.severity), text))
            if msg.severity <= M.MAV_SEVERITY_WARNING:
                self.event(ln, "statustext", text)

    def receive(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` [s, wall] for datagrams, then read and handle them.

        Only the sockets ``select`` reports readable are read (and every TCP link,
        which may need to reconnect): an idle fleet costs one ``select`` per call.
        """
        fd_of = [ln.transport.fileno() for ln in self.links]
        fds = [fd for fd in fd_of if fd >= 0]
        ready: set[int] | None = None
        if fds:
            try:
                ready = set(select.select(fds, [], [], max(timeout_s, 0.0))[0])
            except (OSError, ValueError):  # e.g. more descriptors than select takes: read all
                if timeout_s > 0:
                    time.sleep(timeout_s)
        elif timeout_s > 0:
            time.sleep(timeout_s)
        # one pass for the whole fleet: the hot telemetry messages are checked and
        # unpacked together, everything else by the link's own framer (MavCodec)
        got: list[tuple[VehicleLink, object]] = []
        received: list[tuple[MavCodec, bytes, bool]] = []
        for ln, fd in zip(self.links, fd_of, strict=True):
            tr = ln.transport
            tr.poll()  # (may reconnect a TCP link: its descriptor is not the one selected)
            if ready is not None and not tr.stream and fd not in ready:
                continue
            for data, addr in tr.recv():
                got.append((ln, addr))
                received.append((ln.codec, data, tr.stream))
        if not received:
            return
        for (ln, addr), msgs in zip(got, decode_datagrams(self.batch_rx, received), strict=True):
            for msg in msgs:
                try:
                    self._handle(ln, msg, addr)
                except FlightAborted:
                    raise
                except Exception:  # noqa: BLE001 - a strange message never stops the flight
                    ln.codec.counters.bad_data += 1

    def pump(self, timeout_s: float = 0.01) -> None:
        """One iteration of the I/O loop: receive, heartbeats, command retries, control ticks."""
        self.receive(timeout_s)
        self.heartbeats()
        self.retry_commands()
        if self.tick_fn is not None and self.clock_s is not None:
            if self.next_tick is None:
                self.next_tick = math.floor(self.clock_s / self.dt) * self.dt
            if self.clock_s + TICK_EPS_S >= self.next_tick:
                behind = int((self.clock_s - self.next_tick) / self.dt)
                if behind > 0:
                    self.counters["missed_ticks"] += behind
                    self.next_tick += behind * self.dt
                t_tick = self.next_tick
                self.next_tick += self.dt
                self.counters["ticks"] += 1
                self.tick_fn(t_tick)

    def wait(self, cond, timeout_wall_s: float, what: str) -> None:
        t0 = time.monotonic()
        while not cond():
            if self.stop and not self.ending:
                raise FlightAborted(f"interrupted while waiting for {what}")
            if time.monotonic() - t0 > timeout_wall_s:
                raise FlightAborted(f"timed out after {timeout_wall_s:.0f} s waiting for {what}")
            self.pump(0.005)

    def wait_vehicle_time(self, cond, timeout_vehicle_s: float, what: str) -> None:
        t0 = self.clock_s
        w0 = time.monotonic()
        while not cond():
            if self.stop and not self.ending:
                raise FlightAborted(f"interrupted while waiting for {what}")
            if (
                self.clock_s is not None
                and t0 is not None
                and self.clock_s - t0 > timeout_vehicle_s
            ):
                raise FlightAborted(
                    f"timed out after {timeout_vehicle_s:.0f} s (vehicle time) waiting for {what}"
                )
            if (
                time.monotonic() - self.clock_wall > self.cfg.all_lost_wall_s
                and time.monotonic() - w0 > 1
            ):
                raise FlightAborted(
                    f"no telemetry for {self.cfg.all_lost_wall_s:.0f} s while waiting for {what}"
                )
            self.pump(0.002)

    def await_acks(
        self, pends: list[tuple[VehicleLink, PendingCommand]], what: str, *, fatal: bool = True
    ) -> list[str]:
        """Wait for every COMMAND_ACK; refusals raise (``fatal``) or are returned."""
        timeout = self.cfg.command_timeout_s * (self.cfg.command_retries + 1) + 1.0
        self.wait(lambda: all(p.done for _, p in pends), timeout, f"{what} acknowledgements")
        problems = []
        for ln, p in pends:
            if p.result == M.MAV_RESULT_ACCEPTED:
                continue
            res = (
                "no COMMAND_ACK" if p.result is None else RESULT_NAMES.get(p.result, str(p.result))
            )
            recent = [t for w, _, t in ln.statustext if time.monotonic() - w < 3.0]
            why = f"; autopilot says: {recent[-1]!r}" if recent else ""
            if (
                p.result is None
                and self.cfg.signing_key is None
                and ln.codec.counters.signed_unchecked
            ):
                why += (
                    "; the vehicle signs its messages and may drop unsigned commands"
                    " (--signing-key-file)"
                )
            problems.append(
                f"{ln.name} refused {what} ({COMMAND_NAMES.get(p.command, p.command)}): {res}{why}"
            )
        for text in problems:
            self.event(None, "refused", text)
        if problems and fatal:
            more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
            raise FlightAborted(problems[0] + more)
        return problems


def _field_block(rows: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    """A (K, len(names)) view of the consecutive, same-typed fields ``names`` of the
    structured array ``rows`` (K,): writing it writes those fields."""
    fields = rows.dtype.fields
    dt, off = fields[names[0]][:2]
    for j, name in enumerate(names):
        if fields[name][0] != dt or fields[name][1] != off + j * dt.itemsize:
            raise ValueError(f"{name}: not the next {dt} field after {names[0]}")
    return np.ndarray(
        (len(rows), len(names)), dtype=dt, buffer=rows, offset=off,
        strides=(rows.dtype.itemsize, dt.itemsize),
    )  # fmt: skip


@njit(cache=True)
def extrapolate_states(pv, origin, t_lpn, offset, t_tick, timeout_s, stale_s, p, v, age) -> int:
    """The states of :meth:`Session.state_enu` into ``p``, ``v`` (N, 3), ``age`` (N,).

    pv : (N, 2, 3) ENU position (local frame) and velocity of the newest sample;
    origin : (N, 3) local frame origins; t_lpn : (N,) sample times (nan: none, then
    zero state and infinite age); offset : (N,) clock offsets [s].  A sample with
    ``0 < age <= timeout_s`` is extrapolated with its velocity.  Returns how many
    of those are older than ``stale_s``.
    """
    stale = 0
    for i in range(p.shape[0]):
        t = t_lpn[i]
        if np.isnan(t):
            age[i] = np.inf
            for j in range(3):
                p[i, j] = 0.0
                v[i, j] = 0.0
            continue
        a = t_tick - (t - offset[i])
        age[i] = a
        ahead = a > 0 and a <= timeout_s
        for j in range(3):
            vj = pv[i, 1, j]
            pj = pv[i, 0, j] + origin[i, j]
            if ahead:
                pj += vj * a
            p[i, j] = pj
            v[i, j] = vj
        if ahead and a > stale_s:
            stale += 1
    return stale
