"""The companion's mission phases: connect, configure, mode, arm, take off, fly, end.

:class:`Mission` receives the :class:`~dpafsa.hil.companion.session.Session`
(the vehicles, through MAVLink), the
:class:`~dpafsa.hil.companion.shaper.SetpointShaper` and the problem whose
:class:`~dpafsa.control.controller.FormationController` it flies (steps 2-6
of :mod:`dpafsa.hil.companion.companion`).  Each phase pumps the session until
its condition holds, and raises :class:`FlightAborted` with a one-line message
when a vehicle refuses or a wait times out.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from dpafsa.hil.companion.config import AUTOPILOT_NAMES, CompanionConfig, FlightAborted, M
from dpafsa.hil.companion.session import Session
from dpafsa.hil.companion.shaper import SetpointShaper
from dpafsa.hil.frames import ned_to_enu
from dpafsa.hil.mavlink.modes import (
    AUTOPILOT_ARDUPILOT,
    AUTOPILOT_PX4,
    hold_mode_params,
    offboard_mode_params,
)


class Mission:
    """Steps 2-6 of the companion's state machine, on a session.

    Parameters
    ----------
    session : the open MAVLink session.
    shaper : accelerations -> velocity setpoints.
    problem : :class:`dpafsa.sim.Problem` with ``dt_s`` = the control period.
    cfg : the companion's options.
    rng : Generator of the controller.
    observer : callable or None, ``observer(t, p, v, slot_of, leader_p, alive, u)``
        once per control cycle, inside it (see :class:`~dpafsa.hil.companion.companion.Companion`).
    """

    def __init__(
        self,
        session: Session,
        shaper: SetpointShaper,
        problem: Any,
        cfg: CompanionConfig,
        *,
        rng: np.random.Generator,
        observer=None,
    ) -> None:
        self.session = session
        self.observer = observer
        self.shaper = shaper
        self.problem = problem
        self.cfg = cfg
        self.rng = rng
        self.n = problem.n_vehicles
        self.dt = session.dt
        self.v_max = float(problem.dynamics.v_max_mps)
        self.a_max = float(problem.dynamics.a_max_mps2)
        self.wall0 = time.monotonic()
        self.hold_xy: np.ndarray | None = None
        self.ctrl = None

    def check_health(self, t_tick: float, age: np.ndarray) -> np.ndarray:
        """Mark vehicles lost (telemetry age, EMERGENCY, disarmed in flight); re-request lost modes.

        Returns the alive mask (N,).  Used once the vehicles are armed.
        """
        ses = self.session
        now = time.monotonic()
        ages = age.tolist()
        for ln in ses.links:
            if ln.lost:
                continue
            problem = ses.health_problem(ln, ages[ln.idx], now=now)
            if problem is not None:
                ses.mark_lost(ln, problem)
            elif (
                not ses.in_offboard(ln)
                and t_tick >= ln.next_mode_request_t
                and (ses.autopilot != AUTOPILOT_PX4 or t_tick - ln.stream_since >= 1.2)
            ):
                # a failsafe took the vehicle out of OFFBOARD/GUIDED: ask again, once a second
                ln.next_mode_request_t = t_tick + 1.0
                ln.mode_requests += 1
                ses.counters["mode_recoveries"] += 1
                ses.event(ln, "mode lost", "requesting the offboard mode again")
                ses.command(ln, M.MAV_CMD_DO_SET_MODE, *offboard_mode_params(ses.autopilot))
        return np.array([not ln.lost for ln in ses.links])

    def connect(self) -> None:
        ses = self.session
        ses.log(
            f"companion sysid {self.cfg.sysid}/{self.cfg.compid}: "
            f"waiting for {self.n} vehicle heartbeats"
        )
        try:
            ses.wait(
                lambda: all(ln.sysid is not None for ln in ses.links),
                self.cfg.connect_timeout_s,
                "vehicle heartbeats",
            )
        except FlightAborted as exc:
            silent = [ln for ln in ses.links if ln.sysid is None]
            hint = ""
            sig = sum(
                ln.codec.counters.bad_signature + ln.codec.counters.unsigned_rejected
                for ln in silent
            )
            if sig:
                hint = f"; {sig} packets had a bad or no signature: check --signing-key-file"
            elif any(ln.codec.counters.rx_datagrams for ln in silent):
                hint = "; packets arrived but none was an autopilot heartbeat"
            raise FlightAborted(
                f"{exc} from " + ", ".join(ln.spec.url() for ln in silent) + hint
            ) from None
        kinds = {ln.autopilot for ln in ses.links}
        for ln in ses.links:
            if ln.autopilot not in AUTOPILOT_NAMES:
                raise FlightAborted(
                    f"{ln.name} reports autopilot type {ln.autopilot}; supported: "
                    f"PX4 ({AUTOPILOT_PX4}), ArduPilot ({AUTOPILOT_ARDUPILOT})"
                )
        if len(kinds) != 1:
            raise FlightAborted(
                "vehicles run different autopilots (PX4 and ArduPilot); fly them separately"
            )
        ses.autopilot = kinds.pop()
        ses.event(None, "connected", f"{self.n} x {AUTOPILOT_NAMES[ses.autopilot]}")

    def configure(self) -> None:
        ses = self.session
        lpn_hz = self.cfg.lpn_rate_hz or max(self.cfg.rate_hz, 30.0)
        rates = {
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: lpn_hz,
            M.MAVLINK_MSG_ID_ATTITUDE: 10.0,
            M.MAVLINK_MSG_ID_HIGHRES_IMU: 10.0,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
            M.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
            M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
        }
        deaf: set[int] = set()  # vehicles that did not answer the first request: do not insist
        for mid, hz in rates.items():
            pends = [
                (ln, ses.command(ln, M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz))
                for ln in ses.links
                if ln.idx not in deaf
            ]
            if not pends:
                break
            ses.await_acks(pends, f"message interval {mid} at {hz:g} Hz", fatal=False)
            deaf |= {ln.idx for ln, p in pends if p.result is None}
        # LOCAL_POSITION_NED is the controller's only input: it must flow
        ses.wait(
            lambda: all(ln.lpn_t is not None for ln in ses.links),
            self.cfg.connect_timeout_s,
            "LOCAL_POSITION_NED from every vehicle",
        )
        if self.cfg.origin == "auto":
            deadline = time.monotonic() + max(3.0, 2 * self.cfg.command_timeout_s)
            for ln in ses.links:
                ses.command(ln, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
            while time.monotonic() < deadline and any(ln.origin_enu is None for ln in ses.links):
                ses.pump(0.005)
            for ln in ses.links:
                if ln.origin_enu is None:
                    ln.origin_enu = np.zeros(3)
                    ln.origin_source = "assumed at home (no GPS_GLOBAL_ORIGIN)"
                    ses.event(ln, "origin", ln.origin_source)
        else:
            for ln in ses.links:
                ln.origin_enu = np.zeros(3)
                ln.origin_source = "shared (--origin shared)"
        # align the vehicles' clocks: instances sharing one simulator clock differ by
        # less than a telemetry period, separately booted autopilots by seconds
        ref = max(ln.lpn_t for ln in ses.links)
        for ln in ses.links:
            off = ln.lpn_t - ref
            ln.clock_offset_s = 0.0 if abs(off) < 1.0 else off
        ses.clock_s = max(ln.lpn_t - ln.clock_offset_s for ln in ses.links)

    def hold_tick(self, t_tick: float) -> None:
        """Pre-mission stream: hold the current position (zero velocity on the ground)."""
        ses = self.session
        p, v, age = ses.state_enu(t_tick)
        if ses.phase == "takeoff":
            self.check_health(t_tick, age)
        vel = np.zeros((ses.n, 3))
        if self.hold_xy is not None:
            up = p[:, 2] > 0.5
            vel[up] = np.clip(1.0 * (self.hold_xy[up] - p[up]), -self.v_max, self.v_max)
        ses.send_velocities(ses.alive_links(), vel, t_tick)

    def start_stream_and_mode(self, attempts: int = 3) -> None:
        ses = self.session
        ses.tick_fn = self.hold_tick
        ses.next_tick = None
        mode = offboard_mode_params(ses.autopilot)
        name = "OFFBOARD" if ses.autopilot == AUTOPILOT_PX4 else "GUIDED"
        todo = list(ses.links)
        for attempt in range(1, attempts + 1):
            if ses.autopilot == AUTOPILOT_PX4:
                # PX4 accepts OFFBOARD only after > 1 s of setpoints at > 2 Hz: wait for
                # 1.5 s of an unbroken stream (a busy host can break it at --speed)
                waiting = tuple(todo)
                ses.wait_vehicle_time(
                    lambda waiting=waiting: all(
                        ses.clock_s - ln.stream_since >= 1.5 for ln in waiting
                    ),
                    30.0,
                    "the pre-offboard setpoint stream",
                )
            pends = [(ln, ses.command(ln, M.MAV_CMD_DO_SET_MODE, *mode)) for ln in todo]
            last = attempt == attempts
            problems = ses.await_acks(pends, f"mode {name}", fatal=last)
            todo = [ln for ln, p in pends if p.result != M.MAV_RESULT_ACCEPTED]
            if not todo:
                break
            ses.event(None, "retry", f"{len(problems)} vehicle(s) refused {name}; trying again")
        ses.wait(
            lambda: all(ses.in_offboard(ln) for ln in ses.links),
            10.0,
            f"{name} in the heartbeats",
        )
        ses.event(None, "mode", f"all vehicles in {name}")

    def arm(self, rounds: int = 3) -> None:
        """Arm every vehicle; arm again any that disarmed before all were armed.

        PX4 disarms a vehicle that has not taken off 10 s after arming
        (COM_DISARM_PRFLT), ArduPilot likewise (DISARM_DELAY).  On a lossy link
        one vehicle's ARM may need retries for long enough that the first vehicles
        disarm again (seen in CI at --speed 5 with 2 % loss: the retries' wall-clock
        timeouts are 5x longer in vehicle time), so waiting for all armed flags at
        once could never end.  A vehicle still disarmed two heartbeats after its
        ARM was acknowledged is armed again, at most ``rounds`` times in all.
        """
        ses = self.session
        todo = list(ses.links)
        for rnd in range(1, rounds + 1):
            pends = [(ln, ses.command(ln, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)) for ln in todo]
            ses.await_acks(pends, "arming")
            hb0 = {ln.idx: ln.hb_count for ln in ses.links}

            def settled(hb0=hb0) -> bool:
                return all(ln.armed for ln in ses.links) or any(
                    not ln.armed and ln.hb_count >= hb0[ln.idx] + 2 for ln in ses.links
                )

            ses.wait(settled, 10.0, "armed flag in the heartbeats")
            todo = [ln for ln in ses.links if not ln.armed]
            if not todo:
                break
            if rnd == rounds:
                raise FlightAborted(
                    f"{len(todo)} vehicle(s) did not stay armed after {rounds} arming rounds: "
                    + ", ".join(ln.name for ln in todo)
                )
            ses.event(None, "retry", f"{len(todo)} vehicle(s) disarmed again; arming them again")
        ses.event(None, "armed", "all vehicles armed")

    def takeoff_targets(self) -> np.ndarray:
        prob = self.problem
        if self.cfg.takeoff == "initial":
            z = np.array(prob.p0[:, 2], dtype=np.float64)
        else:
            lp, _ = prob.leader.state(0.0)
            z = np.full(self.n, float(lp[2]))
        return np.maximum(z, 1.0)

    def takeoff(self) -> None:
        ses = self.session
        z_t = self.takeoff_targets()
        climb = self.cfg.climb_speed_mps or min(self.v_max, 5.0)
        p, _, _ = ses.state_enu(ses.clock_s)
        self.hold_xy = np.column_stack([p[:, :2], z_t])
        if ses.autopilot == AUTOPILOT_ARDUPILOT:
            pends = []
            for ln in ses.links:
                if p[ln.idx, 2] - ln.origin_enu[2] > 1.0:
                    continue  # already flying (e.g. --spawn air): GUIDED setpoints take it there
                rel = float(z_t[ln.idx] - ln.origin_enu[2])
                pends.append(
                    (
                        ln,
                        ses.command(
                            ln, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, rel
                        ),
                    )
                )
            if pends:
                ses.await_acks(pends, "takeoff")
            ses.tick_fn = self.hold_tick
        else:

            def climb_tick(t_tick: float) -> None:
                p, _, age = ses.state_enu(t_tick)
                self.check_health(t_tick, age)
                err = self.hold_xy - p
                # climb at `climb`, then brake within half the acceleration limit
                dz = np.abs(err[:, 2])
                vz = np.minimum(np.minimum(climb, 1.5 * dz), np.sqrt(self.a_max * dz))
                vel = np.column_stack(
                    [0.8 * err[:, 0], 0.8 * err[:, 1], np.copysign(vz, err[:, 2])]
                )
                ses.send_velocities(ses.alive_links(), vel, t_tick)

            ses.tick_fn = climb_tick

        def reached() -> bool:
            if not ses.alive_links():
                raise FlightAborted("all vehicles lost during takeoff")
            for ln in ses.alive_links():
                if ln.lpn_t is None:
                    return False
                pe = ned_to_enu(ln.p_ned) + ln.origin_enu
                if abs(pe[2] - z_t[ln.idx]) > 0.3 or np.linalg.norm(ln.v_ned) > 0.3:
                    return False
            return True

        limit = float(np.max(z_t)) / min(climb, 2.5) * 2.0 + 30.0
        ses.wait_vehicle_time(reached, limit, "every vehicle at its takeoff altitude")
        ses.event(None, "takeoff", "all vehicles at altitude: mission starts")

    def warm_up(self) -> None:
        """Run a throw-away controller, shaper and the compiled session kernels once: JIT
        compilation or cache loading (numba) must not stall a live cycle."""
        from dpafsa.control.controller import FormationController

        ses = self.session
        t0 = time.perf_counter()
        ses.batch_rx.warm_up()  # and the setpoint framing
        ses.state_enu(0.0)  # (no telemetry yet: zero states, no counter moves)
        scratch_shaper = SetpointShaper(mode="integrated", v_max_mps=self.v_max)
        v0 = np.zeros((self.n, 3))
        scratch_shaper.velocity_setpoints(v0, v0, self.dt, np.ones(self.n, dtype=bool))
        scratch = FormationController(self.problem, rng=np.random.default_rng(0))
        p = np.array(self.problem.p0, dtype=np.float64)
        alive = np.ones(self.n, dtype=bool)
        period = max(self.problem.alloc_period_s, self.dt)
        for k in range(3):  # first allocation, warm-started ones
            scratch.step(k * period, p, np.zeros_like(p), alive)
        scratch.recorded_leader(*self.problem.leader.state(0.0), p, np.zeros_like(p), alive)
        if self.n > 1:  # and a reallocation after a loss
            alive[-1] = False
            scratch.step(3 * period, p, np.zeros_like(p), alive)
        ses.event(None, "controller ready", f"warm-up {1e3 * (time.perf_counter() - t0):.0f} ms")

    def fly(self) -> tuple[dict[str, list], list[float], list[float]]:
        ses = self.session
        from dpafsa.control.controller import FormationController

        prob = self.problem
        ctrl = FormationController(prob, rng=self.rng)
        self.ctrl = ctrl
        rec: dict[str, list] = {k: [] for k in ("t", "p", "v", "u", "lp", "lv", "slot", "alive")}
        alloc_times: list[float] = []
        cycle: list[float] = []
        ses.t_start = math.ceil(ses.clock_s / self.dt) * self.dt
        ses.next_tick = ses.t_start
        done = {"flag": False}
        last_tick = {"t": None}
        t_end = prob.t_end_s

        def mission_tick(t_tick: float) -> None:
            w0 = time.perf_counter()
            t = t_tick - ses.t_start
            p, v, age = ses.state_enu(t_tick)
            alive = self.check_health(t_tick, age)
            if not alive.any():
                done["flag"] = True
                return
            if t > t_end + 1e-9:
                done["flag"] = True
                return
            if ses.stop:
                done["flag"] = True
                return
            for ln in ses.links:  # dead vehicles' last known state, frozen
                if ln.lost and rec["p"]:
                    p[ln.idx], v[ln.idx] = rec["p"][-1][ln.idx], 0.0
            out = ctrl.step(t, p, v, alive)
            if out.reallocated:
                alloc_times.append(out.alloc_time_s)
            u = np.where(alive[:, None], np.asarray(out.u, dtype=np.float64), 0.0)
            # a late tick (missed ticks) held the previous setpoint longer: lead by the real
            # interval, at most three periods, so the average acceleration stays u
            held = (
                self.dt
                if last_tick["t"] is None
                else min(max(t_tick - last_tick["t"], self.dt), 3 * self.dt)
            )
            last_tick["t"] = t_tick
            v_sp = self.shaper.velocity_setpoints(v, u, held, alive)
            ses.send_velocities(ses.alive_links(), v_sp, t_tick)
            # the leader (or, metrics.reference: tracked, the reference Eq. 8 tracked)
            lp, lv = ctrl.recorded_leader(*prob.leader.state(t), p, v, alive)
            rec["t"].append(t)
            rec["p"].append(p)
            rec["v"].append(v)
            rec["u"].append(u)
            rec["lp"].append(np.asarray(lp, dtype=np.float64))
            rec["lv"].append(np.asarray(lv, dtype=np.float64))
            rec["slot"].append(np.asarray(out.slot_of, dtype=np.int64))
            rec["alive"].append(alive)
            if self.observer is not None:
                self.observer(t, p, v, rec["slot"][-1], rec["lp"][-1], alive, u)
            cycle.append(time.perf_counter() - w0)

        ses.tick_fn = mission_tick
        ses.event(
            None,
            "mission",
            f"flying {prob.name or 'scenario'} for {t_end:g} s at {self.cfg.rate_hz:g} Hz",
        )
        while not done["flag"]:
            ses.pump(0.002)
            if time.monotonic() - ses.clock_wall > self.cfg.all_lost_wall_s:
                for ln in ses.alive_links():
                    ses.mark_lost(ln, f"no telemetry for {self.cfg.all_lost_wall_s:g} s (wall)")
                break
            if (
                self.cfg.max_wall_s is not None
                and time.monotonic() - self.wall0 > self.cfg.max_wall_s
            ):
                ses.event(None, "wall-time limit", f"{self.cfg.max_wall_s:g} s")
                break
        ses.tick_fn = None
        return rec, alloc_times, cycle

    def end(self) -> list[str]:
        ses = self.session
        ses.ending = True  # the end action runs even after a stop request
        alive = ses.alive_links()
        if not alive:
            return []
        if self.cfg.end == "hold":
            mode = hold_mode_params(ses.autopilot)
            pends = [(ln, ses.command(ln, M.MAV_CMD_DO_SET_MODE, *mode)) for ln in alive]
            problems = ses.await_acks(pends, "hold mode", fatal=False)
            ses.event(None, "end", "vehicles holding position")
            return problems
        pends = [
            (ln, ses.command(ln, M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, 0))
            for ln in alive
        ]
        problems = ses.await_acks(pends, "landing", fatal=False)
        top = max((-ln.p_ned[2] for ln in alive), default=0.0)
        try:
            ses.wait_vehicle_time(
                lambda: all(not ln.armed for ln in alive), top / 0.5 + 30.0, "landing and disarm"
            )
            ses.event(None, "end", "all vehicles landed and disarmed")
        except FlightAborted as exc:
            problems.append(str(exc))
        return problems
