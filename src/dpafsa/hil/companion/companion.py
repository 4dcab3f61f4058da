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

import gc
import time
from dataclasses import replace
from typing import Any

import numpy as np

from dpafsa.hil.companion.config import (
    AUTOPILOT_NAMES,
    CompanionConfig,
    FlightAborted,
    FlightResult,
)
from dpafsa.hil.companion.mission import Mission
from dpafsa.hil.companion.session import Session
from dpafsa.hil.companion.shaper import SetpointShaper
from dpafsa.types import Status, Trajectory


class Companion:
    """A companion computer flying ``problem`` through ``cfg.links``.

    Composes a :class:`Session` (the MAVLink side), a :class:`SetpointShaper`
    and the :class:`Mission` phases.

    Parameters
    ----------
    problem : :class:`dpafsa.sim.Problem` (from ``scenario.build_problem``).
    cfg : :class:`CompanionConfig`; ``len(cfg.links)`` must equal N.
    rng : Generator for the controller (SA, escape).
    log : callable taking one-line progress strings.
    observer : callable or None, called once per control cycle with what the
        companion saw and sent: ``observer(t, p, v, slot_of, leader_p, alive, u)``
        (mission time [s], ENU states, the global slots, the leader's position,
        the alive mask, the input [m/s^2]); e.g. a
        :class:`dpafsa.logs.live.LivePublisher`'s ``publish_frame`` for a live
        view. It runs inside the cycle and counts in the cycle time.
    """

    def __init__(
        self,
        problem: Any,
        cfg: CompanionConfig,
        *,
        rng: np.random.Generator,
        log=None,
        observer=None,
    ) -> None:
        n = problem.n_vehicles
        if len(cfg.links) != n:
            raise ValueError(f"{len(cfg.links)} links given for {n} vehicles of the scenario")
        self.cfg = cfg
        self.n = n
        self.dt = 1.0 / cfg.rate_hz
        t_end = cfg.t_end_s if cfg.t_end_s is not None else problem.t_end_s
        # the controller's own step (escape timing) is the companion's control period
        self.problem = replace(problem, dt_s=self.dt, t_end_s=float(t_end))
        v_max = float(problem.dynamics.v_max_mps)
        self.session = Session(cfg, v_max_mps=v_max, log=log)
        self.shaper = SetpointShaper(
            mode=cfg.setpoint,
            v_max_mps=v_max,
            vel_tau_s=cfg.vel_tau_s,
            ref_tau_s=cfg.ref_tau_s,
            ref_max_dev_mps=cfg.ref_max_dev_mps,
        )
        self.mission = Mission(
            self.session, self.shaper, self.problem, cfg, rng=rng, observer=observer
        )

    # ------------------------------------------------------------------ plumbing
    def request_stop(self) -> None:
        """End the mission early (the end action still runs); safe from a signal handler."""
        self.session.stop = True

    def close(self) -> None:
        self.session.close()

    @property
    def events(self) -> list[dict[str, Any]]:
        """The flight's events so far (one dict each: mission time, vehicle, event, detail)."""
        return self.session.events

    @property
    def mission_start_boot_s(self) -> float | None:
        """Vehicle time (aligned clock, s since boot) of mission t = 0; None before the mission."""
        return self.session.t_start

    # ------------------------------------------------------------------ entry point
    def fly(self) -> FlightResult:
        """Run the whole sequence; never raises for flight problems (see ``status``).

        During the mission the heap the companion built so far is frozen
        (``gc.freeze``: the cyclic collector skips it, no long pauses in a control
        cycle) and unfrozen when the flight ends, unless the caller had frozen
        objects itself (then the heap is left as the caller set it).
        """
        ses, mission = self.session, self.mission
        mission.wall0 = time.monotonic()
        lost = ses.lost
        rec = None
        alloc_times: list[float] = []
        cycle: list[float] = []
        status, message = Status.OK, ""
        end_problems: list[str] = []
        freeze = gc.get_freeze_count() == 0
        try:
            mission.warm_up()
            mission.connect()
            mission.configure()
            mission.start_stream_and_mode()
            mission.arm()
            ses.phase = "takeoff"
            mission.takeoff()
            ses.phase = "mission"
            if freeze:
                gc.freeze()
            rec, alloc_times, cycle = mission.fly()
            end_problems = mission.end()
        except FlightAborted as exc:
            status, message = Status.FAILED, str(exc)
            ses.event(None, "aborted", message)
            ses.tick_fn = None
            if ses.phase in ("takeoff", "mission"):  # armed vehicles: hold or land them
                try:
                    end_problems = mission.end()
                except FlightAborted:
                    pass
        finally:
            if freeze:
                gc.unfreeze()
            self.close()
        traj = self._trajectory(rec) if rec and rec["t"] else None
        if status == Status.OK:
            if traj is None:
                status, message = Status.FAILED, "the mission produced no control cycle"
            elif len(lost) == self.n:
                status, message = Status.FAILED, "all vehicles lost"
            elif ses.stop:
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
            autopilot=AUTOPILOT_NAMES.get(ses.autopilot, "unknown"),
            link_stats=self._link_stats(),
            lost=lost,
            events=list(ses.events),
            counters=dict(ses.counters),
            mission_start_boot_s=ses.t_start,
            speed_estimate=ses.speed_est,
            wall_time_s=time.monotonic() - mission.wall0,
            safety=mission.ctrl.safety_summary() if mission.ctrl is not None else None,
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
        for ln in self.session.links:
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


__all__ = ["Companion"]
