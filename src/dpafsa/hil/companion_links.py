"""MAVLink plumbing of the companion: events, sending, heartbeats, commands, receiving.

:class:`LinkIO` is a mixin of :class:`dpafsa.hil.companion.Companion`; it uses
the state the companion's ``__init__`` sets (``links``, ``counters``,
``events``, ...).  Split from the companion by responsibility.
"""

from __future__ import annotations

import math
import select
import time
from typing import Any

import numpy as np

from dpafsa.hil.companion_types import (
    _CMD_NAMES,
    _RESULT_NAMES,
    _TICK_EPS_S,
    AUTOPILOT_NAMES,
    PEER_MOVE_SILENCE_S,
    FlightAborted,
    M,
    _Link,
    _Pending,
)
from dpafsa.hil.frames import geodetic_to_enu
from dpafsa.hil.mavlink import (
    AUTOPILOT_INVALID,
)


class LinkIO:
    """Events, MAVLink send/receive, command retries and ACK waits (a Companion mixin)."""

    def _event(self, link: _Link | None, kind: str, detail: str = "") -> None:
        if len(self.events) >= 2000:
            self.counters["events_dropped"] = self.counters.get("events_dropped", 0) + 1
            return
        t = (
            None
            if self._t_start is None or self._clock_s is None
            else self._clock_s - self._t_start
        )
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

    def _send(self, link: _Link, msg: Any) -> None:
        data = link.codec.encode(msg)
        if link.transport.send(data):
            link.codec.counters.tx_datagrams += 1

    def _heartbeats(self) -> None:
        now = time.monotonic()
        due = (
            (now - self._last_hb_wall >= 1.0)
            if self._clock_s is None
            else (self._clock_s - self._last_hb_clock >= 1.0 or now - self._last_hb_wall >= 2.0)
        )
        if not due:
            return
        self._last_hb_wall = now
        if self._clock_s is not None:
            self._last_hb_clock = self._clock_s
        for ln in self.links:
            msg = ln.codec.factory.heartbeat_encode(
                M.MAV_TYPE_ONBOARD_CONTROLLER, AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE
            )
            self._send(ln, msg)

    def _command(self, link: _Link, command: int, *params: float) -> _Pending:
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        pend = _Pending(command, p, time.monotonic())
        link.pending[command] = pend
        self._send_command(link, pend, 0)
        return pend

    def _send_command(self, link: _Link, pend: _Pending, confirmation: int) -> None:
        msg = link.codec.factory.command_long_encode(
            link.sysid or 0, link.compid, pend.command, confirmation, *pend.params
        )
        self._send(link, msg)

    def _update_speed(self) -> None:
        """Estimate vehicle-clock seconds per wall second (the simulator's --speed) over ~1 s."""
        ref = self._speed_ref
        if ref is None:
            self._speed_ref = (self._clock_s, self._clock_wall)
            return
        dw = self._clock_wall - ref[1]
        if dw >= 1.0:
            rate = (self._clock_s - ref[0]) / dw
            if rate > 0:
                self._speed_est = (
                    rate if self._speed_est_n == 0 else 0.7 * self._speed_est + 0.3 * rate
                )
                self._speed_est_n += 1
            self._speed_ref = (self._clock_s, self._clock_wall)

    def _retry_commands(self) -> None:
        now = time.monotonic()
        for ln in self.links:
            for pend in ln.pending.values():
                if pend.done or now - pend.sent_wall < self.cfg.command_timeout_s:
                    continue
                if pend.tries > self.cfg.command_retries:
                    pend.done = True  # result stays None: timed out
                    continue
                pend.sent_wall = now
                self._send_command(ln, pend, pend.tries)
                pend.tries += 1

    # ------------------------------------------------------------------ receiving
    def _track_seq(self, ln: _Link, seq: int) -> None:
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

    def _handle(self, ln: _Link, msg: Any, addr: object) -> None:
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
                self._event(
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
                self._event(ln, "vehicle moved", str(addr))
            else:
                c.ignored += 1
                return
        self._track_seq(ln, hdr.seq)
        ln.msg_counts[mtype] = ln.msg_counts.get(mtype, 0) + 1
        if mtype == "LOCAL_POSITION_NED":
            vals = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
            if not all(math.isfinite(x) and abs(x) < 1e6 for x in vals):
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
            ln.p_ned = np.array(vals[:3])
            ln.v_ned = np.array(vals[3:])
            aligned = t - ln.clock_offset_s
            if self._clock_s is None or aligned > self._clock_s:
                self._clock_s = aligned
                self._clock_wall = ln.lpn_wall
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
                self._event(ln, "statustext", text)

    def _receive(self, timeout_s: float) -> None:
        fds = [ln.transport.fileno() for ln in self.links if ln.transport.fileno() >= 0]
        if timeout_s > 0 and fds:
            try:
                select.select(fds, [], [], timeout_s)
            except (OSError, ValueError):
                time.sleep(timeout_s)
        elif timeout_s > 0:
            time.sleep(timeout_s)
        for ln in self.links:
            ln.transport.poll()
            for data, addr in ln.transport.recv():
                msgs = (
                    ln.codec.decode_stream(data)
                    if ln.transport.stream
                    else ln.codec.decode_datagram(data)
                )
                for msg in msgs:
                    try:
                        self._handle(ln, msg, addr)
                    except FlightAborted:
                        raise
                    except Exception:  # noqa: BLE001 - a strange message never stops the flight
                        ln.codec.counters.bad_data += 1

    def _pump(self, timeout_s: float = 0.01) -> None:
        """One iteration of the I/O loop: receive, heartbeats, command retries, control ticks."""
        self._receive(timeout_s)
        self._heartbeats()
        self._retry_commands()
        if self._tick_fn is not None and self._clock_s is not None:
            if self._next_tick is None:
                self._next_tick = math.floor(self._clock_s / self.dt) * self.dt
            if self._clock_s + _TICK_EPS_S >= self._next_tick:
                behind = int((self._clock_s - self._next_tick) / self.dt)
                if behind > 0:
                    self.counters["missed_ticks"] += behind
                    self._next_tick += behind * self.dt
                t_tick = self._next_tick
                self._next_tick += self.dt
                self.counters["ticks"] += 1
                self._tick_fn(t_tick)

    def _wait(self, cond, timeout_wall_s: float, what: str) -> None:
        t0 = time.monotonic()
        while not cond():
            if self._stop and not self._ending:
                raise FlightAborted(f"interrupted while waiting for {what}")
            if time.monotonic() - t0 > timeout_wall_s:
                raise FlightAborted(f"timed out after {timeout_wall_s:.0f} s waiting for {what}")
            self._pump(0.005)

    def _wait_vehicle_time(self, cond, timeout_vehicle_s: float, what: str) -> None:
        t0 = self._clock_s
        w0 = time.monotonic()
        while not cond():
            if self._stop and not self._ending:
                raise FlightAborted(f"interrupted while waiting for {what}")
            if (
                self._clock_s is not None
                and t0 is not None
                and self._clock_s - t0 > timeout_vehicle_s
            ):
                raise FlightAborted(
                    f"timed out after {timeout_vehicle_s:.0f} s (vehicle time) waiting for {what}"
                )
            if (
                time.monotonic() - self._clock_wall > self.cfg.all_lost_wall_s
                and time.monotonic() - w0 > 1
            ):
                raise FlightAborted(
                    f"no telemetry for {self.cfg.all_lost_wall_s:.0f} s while waiting for {what}"
                )
            self._pump(0.002)

    def _await_acks(
        self, pends: list[tuple[_Link, _Pending]], what: str, *, fatal: bool = True
    ) -> list[str]:
        """Wait for every COMMAND_ACK; refusals raise (``fatal``) or are returned."""
        timeout = self.cfg.command_timeout_s * (self.cfg.command_retries + 1) + 1.0
        self._wait(lambda: all(p.done for _, p in pends), timeout, f"{what} acknowledgements")
        problems = []
        for ln, p in pends:
            if p.result == M.MAV_RESULT_ACCEPTED:
                continue
            res = (
                "no COMMAND_ACK" if p.result is None else _RESULT_NAMES.get(p.result, str(p.result))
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
                f"{ln.name} refused {what} ({_CMD_NAMES.get(p.command, p.command)}): {res}{why}"
            )
        for text in problems:
            self._event(None, "refused", text)
        if problems and fatal:
            more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
            raise FlightAborted(problems[0] + more)
        return problems
