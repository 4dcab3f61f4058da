"""The companion computer: flies a scenario through MAVLink links, one per vehicle.

State machine (each step checks every COMMAND_ACK and stops with a clear
message on a refusal):

1. open the links, send HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER) at 1 Hz;
2. wait for each vehicle's autopilot heartbeat, lock its system id, detect
   PX4 (autopilot 12) or ArduPilot (3);
3. request telemetry rates (MAV_CMD_SET_MESSAGE_INTERVAL) and each vehicle's
   local-frame origin (GPS_GLOBAL_ORIGIN), wait for fresh LOCAL_POSITION_NED;
4. start the SET_POSITION_TARGET_LOCAL_NED stream (hold), then switch mode
   (PX4 OFFBOARD, ArduCopter GUIDED), arm, take off (PX4: climb in offboard;
   ArduPilot: MAV_CMD_NAV_TAKEOFF);
5. fly the scenario with :class:`dpafsa.control.controller.FormationController`
   on the vehicles' clock (``time_boot_ms``): at each tick the state comes
   only from received telemetry, the controller's acceleration ``u`` becomes
   the velocity setpoint ``v_sp = v_meas + u * T_lead`` (``T_lead = dt`` unless
   an autopilot velocity-loop lag is given), clipped to v_max, never NaN;
6. hold (PX4 AUTO.LOITER, ArduCopter LOITER) or land.

A vehicle whose telemetry is older than ``telemetry_timeout_s`` (vehicle
time), or that reports EMERGENCY or disarms in flight, is marked lost; the
controller reallocates the others to the slots (alive mask) and the flight
goes on.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

import numpy as np

from dpafsa.hil.companion_links import LinkIO
from dpafsa.hil.companion_mission import MissionPhases
from dpafsa.hil.companion_types import (
    _LOST_STATES,
    AUTOPILOT_NAMES,
    CompanionConfig,
    FlightAborted,
    FlightResult,
    M,
    _Link,
)
from dpafsa.hil.frames import enu_to_ned, ned_to_enu
from dpafsa.hil.links import open_transport
from dpafsa.hil.mavlink import (
    AUTOPILOT_PX4,
    TYPE_MASK_VELOCITY,
    TYPE_MASK_VELOCITY_YAW,
    LinkCounters,
    MavCodec,
)
from dpafsa.types import Status, Trajectory


class Companion(LinkIO, MissionPhases):
    """A companion computer flying ``problem`` through ``cfg.links``.

    Parameters
    ----------
    problem : :class:`dpafsa.sim.Problem` (from ``scenario.build_problem``).
    cfg : :class:`CompanionConfig`; ``len(cfg.links)`` must equal N.
    rng : Generator for the controller (SA, escape).
    log : callable taking one-line progress strings.
    """

    def __init__(
        self, problem: Any, cfg: CompanionConfig, *, rng: np.random.Generator, log=None
    ) -> None:
        n = problem.n_vehicles
        if len(cfg.links) != n:
            raise ValueError(f"{len(cfg.links)} links given for {n} vehicles of the scenario")
        self.cfg = cfg
        self.dt = 1.0 / cfg.rate_hz
        t_end = cfg.t_end_s if cfg.t_end_s is not None else problem.t_end_s
        # the controller's own step (escape timing) is the companion's control period
        self.problem = replace(problem, dt_s=self.dt, t_end_s=float(t_end))
        self.rng = rng
        self.log = log or (lambda s: None)
        self.n = n
        self.v_max = float(problem.dynamics.v_max_mps)
        self.a_max = float(problem.dynamics.a_max_mps2)
        self.t_lead = self._lead(self.dt)
        self.links: list[_Link] = []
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
        self.autopilot: int | None = None
        self._clock_s: float | None = None  # aligned vehicle clock [s]
        self._clock_wall = 0.0
        self._next_tick: float | None = None
        self._tick_fn = None
        self._stop = False
        self._last_hb_wall = -math.inf
        self._last_hb_clock = -math.inf
        self._t_start: float | None = None
        self._hold_xy: np.ndarray | None = None
        self._v_ref: np.ndarray | None = None
        self._speed_est = 1.0
        self._speed_est_n = 0
        self._speed_ref: tuple[float, float] | None = None
        self._yaw_ned = np.zeros(n)
        self.lost: dict[int, dict[str, Any]] = {}
        self._phase = "setup"
        self._ending = False
        try:
            for i, spec in enumerate(cfg.links):
                tr = open_transport(spec)
                codec = MavCodec(cfg.sysid, cfg.compid, signing_key=cfg.signing_key, link_id=i)
                self.links.append(_Link(i, spec, tr, codec))
        except BaseException:
            self.close()
            raise

    def _lead(self, interval_s: float) -> float:
        """Setpoint lead ``T`` in ``v_sp = v + u T`` for a setpoint held ``interval_s``.

        With an ideal velocity loop (``vel_tau_s = 0``) ``T = interval``: the
        vehicle gains ``u * interval`` before the next setpoint.  With a
        first-order loop of time constant tau it only covers ``1 - exp(-dt/tau)``
        of the step, so the lead is stretched by that factor.
        """
        tau = self.cfg.vel_tau_s
        if tau > 0:
            return interval_s / (1.0 - math.exp(-interval_s / tau))
        return interval_s

    # ------------------------------------------------------------------ plumbing
    def request_stop(self) -> None:
        """End the mission early (the end action still runs); safe from a signal handler."""
        self._stop = True

    def close(self) -> None:
        for ln in self.links:
            try:
                ln.transport.close()
            except OSError:
                pass

    @property
    def mission_start_boot_s(self) -> float | None:
        """Vehicle time (aligned clock, s since boot) of mission t = 0; None before the mission."""
        return self._t_start

    # ------------------------------------------------------------------ state
    def _alive_links(self) -> list[_Link]:
        return [ln for ln in self.links if not ln.lost]

    def _state_enu(self, t_tick: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p, v, age) at ``t_tick`` from the latest telemetry, extrapolated with v."""
        p = np.zeros((self.n, 3))
        v = np.zeros((self.n, 3))
        age = np.full(self.n, np.inf)
        for ln in self.links:
            if ln.lpn_t is None:
                continue
            a = t_tick - (ln.lpn_t - ln.clock_offset_s)
            origin = ln.origin_enu if ln.origin_enu is not None else np.zeros(3)
            pe = ned_to_enu(ln.p_ned) + origin
            ve = ned_to_enu(ln.v_ned)
            if 0 < a <= self.cfg.telemetry_timeout_s:
                pe = pe + ve * a
                if a > 1.5 * self.dt:
                    self.counters["stale_extrapolations"] += 1
            p[ln.idx], v[ln.idx], age[ln.idx] = pe, ve, a
        return p, v, age

    def _mark_lost(self, ln: _Link, reason: str) -> None:
        if ln.lost:
            return
        ln.lost = True
        t = (
            None
            if self._t_start is None or self._clock_s is None
            else self._clock_s - self._t_start
        )
        self.lost[ln.idx] = {
            "t_s": None if t is None else round(t, 3),
            "phase": self._phase,
            "reason": reason,
        }
        self._event(ln, "LOST", reason)

    def _check_health(self, t_tick: float, age: np.ndarray) -> np.ndarray:
        """Mark vehicles lost (telemetry age, EMERGENCY, disarmed in flight); re-request lost modes.

        Returns the alive mask (N,).  Used once the vehicles are armed.
        """
        timeout = self.cfg.telemetry_timeout_s
        for ln in self.links:
            if ln.lost:
                continue
            # lost only if the vehicle's newest sample is old on the vehicle clock *and* nothing
            # came from it for as long in wall time: a companion that stalled (busy host) and
            # is still draining its sockets must not declare healthy vehicles lost
            wall_silent = time.monotonic() - ln.lpn_wall
            if age[ln.idx] > timeout and wall_silent > timeout / max(self._speed_est, 0.05):
                self._mark_lost(ln, f"telemetry timeout ({age[ln.idx]:.2f} s > {timeout:g} s)")
            elif ln.system_status in _LOST_STATES:
                self._mark_lost(ln, f"vehicle reports MAV_STATE {ln.system_status} (emergency)")
            elif not ln.armed and ln.hb_count:
                self._mark_lost(ln, "vehicle disarmed in flight")
            elif (
                not self._in_offboard(ln)
                and t_tick >= ln.next_mode_request_t
                and (self.autopilot != AUTOPILOT_PX4 or t_tick - ln.stream_since >= 1.2)
            ):
                # a failsafe took the vehicle out of OFFBOARD/GUIDED: ask again, once a second
                ln.next_mode_request_t = t_tick + 1.0
                ln.mode_requests += 1
                self.counters["mode_recoveries"] += 1
                self._event(ln, "mode lost", "requesting the offboard mode again")
                self._command(ln, M.MAV_CMD_DO_SET_MODE, *self._offboard_mode())
        return np.array([not ln.lost for ln in self.links])

    def _send_velocity(self, ln: _Link, v_enu: np.ndarray, t_tick: float) -> None:
        if not np.all(np.isfinite(v_enu)):
            self.counters["nonfinite_setpoints"] += 1
            v_enu = np.zeros(3)  # hold: never send NaN
        speed = float(np.linalg.norm(v_enu))
        if speed > self.v_max:
            self.counters["clipped_setpoints"] += 1
            v_enu = v_enu * (self.v_max / speed) * (1 - 1e-9)
        v_ned = enu_to_ned(v_enu)
        tb = int((t_tick + ln.clock_offset_s) * 1000) & 0xFFFFFFFF
        mask = TYPE_MASK_VELOCITY_YAW if self.cfg.yaw else TYPE_MASK_VELOCITY
        msg = ln.codec.factory.set_position_target_local_ned_encode(
            tb,
            ln.sysid,
            ln.compid,
            M.MAV_FRAME_LOCAL_NED,
            mask,
            0.0,
            0.0,
            0.0,
            float(v_ned[0]),
            float(v_ned[1]),
            float(v_ned[2]),
            0.0,
            0.0,
            0.0,
            float(self._yaw_ned[ln.idx]) if self.cfg.yaw else 0.0,
            0.0,
        )
        self._send(ln, msg)
        if t_tick - ln.last_sp_t > 0.4:  # the stream restarts (PX4 needs > 1 s of it again)
            ln.stream_since = t_tick
        ln.last_sp_t = t_tick
        ln.setpoints_sent += 1
        self.counters["setpoints_sent"] += 1

    # ------------------------------------------------------------------ entry point
    def fly(self) -> FlightResult:
        """Run the whole sequence; never raises for flight problems (see ``status``)."""
        self._wall0 = time.monotonic()
        lost = self.lost
        rec = None
        alloc_times: list[float] = []
        cycle: list[float] = []
        status, message = Status.OK, ""
        end_problems: list[str] = []
        try:
            self._warm_up()
            self._connect()
            self._configure()
            self._start_stream_and_mode()
            self._arm()
            self._phase = "takeoff"
            self._takeoff()
            self._phase = "mission"
            rec, alloc_times, cycle = self._mission()
            end_problems = self._end()
        except FlightAborted as exc:
            status, message = Status.FAILED, str(exc)
            self._event(None, "aborted", message)
            self._tick_fn = None
            if self._phase in ("takeoff", "mission"):  # armed vehicles: hold or land them
                try:
                    end_problems = self._end()
                except FlightAborted:
                    pass
        finally:
            self.close()
        traj = self._trajectory(rec) if rec and rec["t"] else None
        if status == Status.OK:
            if traj is None:
                status, message = Status.FAILED, "the mission produced no control cycle"
            elif len(lost) == self.n:
                status, message = Status.FAILED, "all vehicles lost"
            elif self._stop:
                message = "stopped early on request"
            else:
                message = f"flown: {len(rec['t'])} control cycles"
            if lost and status == Status.OK:
                parts = [
                    f"vehicle {k} at t={v['t_s']} s ({v['reason']})"
                    for k, v in sorted(lost.items())
                ]
                message += f"; {len(lost)} vehicle(s) lost: " + "; ".join(parts)
            if end_problems:
                message += "; end: " + "; ".join(end_problems)
        return FlightResult(
            status=status,
            message=message,
            trajectory=traj,
            alloc_times_s=np.asarray(alloc_times, dtype=np.float64),
            cycle_time_s=np.asarray(cycle, dtype=np.float64),
            autopilot=AUTOPILOT_NAMES.get(self.autopilot, "unknown"),
            link_stats=self._link_stats(),
            lost=lost,
            events=list(self.events),
            counters=dict(self.counters),
            mission_start_boot_s=self._t_start,
            speed_estimate=self._speed_est,
            wall_time_s=time.monotonic() - self._wall0,
            safety=self._ctrl.safety_summary() if getattr(self, "_ctrl", None) else None,
        )

    def _trajectory(self, rec: dict[str, list]) -> Trajectory:
        return Trajectory(
            t=np.asarray(rec["t"], dtype=np.float64),
            p=np.stack(rec["p"]),
            v=np.stack(rec["v"]),
            u=np.stack(rec["u"]),
            leader_p=np.stack(rec["lp"]),
            leader_v=np.stack(rec["lv"]),
            slot_of=np.stack(rec["slot"]).astype(np.int64),
            slots=np.array(self.problem.all_slots, dtype=np.float64),
            alive=np.stack(rec["alive"]).astype(bool),
        )

    def _link_stats(self) -> list[dict[str, Any]]:
        out = []
        for ln in self.links:
            span = (
                (ln.lpn_t - ln.lpn_first_t)
                if (ln.lpn_t is not None and ln.lpn_first_t is not None)
                else 0.0
            )
            gaps = np.asarray(ln.lpn_gaps) if ln.lpn_gaps else np.zeros(1)
            rates = {k: (n / span if span > 0 else None) for k, n in sorted(ln.msg_counts.items())}
            total = ln.seq_received + ln.seq_lost
            out.append(
                {
                    "vehicle": ln.idx,
                    "sysid": ln.sysid,
                    "url": ln.spec.url(),
                    "autopilot": AUTOPILOT_NAMES.get(ln.autopilot, ln.autopilot),
                    "origin_enu_m": None
                    if ln.origin_enu is None
                    else [float(x) for x in ln.origin_enu],
                    "origin_source": ln.origin_source,
                    "clock_offset_s": ln.clock_offset_s,
                    "messages": dict(sorted(ln.msg_counts.items())),
                    "rates_hz": rates,
                    "lpn_gap_median_s": float(np.median(gaps)),
                    "lpn_gap_max_s": float(np.max(gaps)),
                    "seq_received": ln.seq_received,
                    "seq_lost": ln.seq_lost,
                    "seq_duplicates": ln.seq_dup,
                    "seq_late": ln.seq_late,
                    "loss_fraction": (ln.seq_lost / total) if total else None,
                    "setpoints_sent": ln.setpoints_sent,
                    "mode_requests": ln.mode_requests,
                    "lost": ln.lost,
                    "counters": ln.codec.counters.to_dict(),
                    "statustext": [t for _, _, t in ln.statustext],
                }
            )
        return out


__all__ = ["Companion", "CompanionConfig", "FlightResult", "LinkCounters"]
