"""Mission phases of the companion: modes, connect, configure, arm, take off, fly, end.

:class:`MissionPhases` is a mixin of :class:`dpafsa.hil.companion.Companion`
(steps 2-6 of its state machine).  Split from the companion by responsibility.
"""

from __future__ import annotations

import gc
import math
import time

import numpy as np

from dpafsa.hil.companion_types import (
    AUTOPILOT_NAMES,
    FlightAborted,
    M,
    _Link,
)
from dpafsa.hil.frames import ned_to_enu
from dpafsa.hil.mavlink import (
    APM_GUIDED,
    APM_LAND,
    APM_LOITER,
    AUTOPILOT_ARDUPILOT,
    AUTOPILOT_PX4,
    MODE_FLAG_CUSTOM,
    PX4_MAIN_AUTO,
    PX4_MAIN_OFFBOARD,
    PX4_SUB_AUTO_LOITER,
)


class MissionPhases:
    """Steps 2-6 of the companion's state machine (a Companion mixin)."""

    # ------------------------------------------------------------------ modes
    def _offboard_mode(self) -> tuple[float, float, float]:
        if self.autopilot == AUTOPILOT_PX4:
            return (float(MODE_FLAG_CUSTOM), float(PX4_MAIN_OFFBOARD), 0.0)
        return (float(MODE_FLAG_CUSTOM), float(APM_GUIDED), 0.0)

    def _in_offboard(self, ln: _Link) -> bool:
        if self.autopilot == AUTOPILOT_PX4:
            return (ln.custom_mode >> 16) & 0xFF == PX4_MAIN_OFFBOARD
        return ln.custom_mode == APM_GUIDED

    # ------------------------------------------------------------------ phases
    def _connect(self) -> None:
        self.log(
            f"companion sysid {self.cfg.sysid}/{self.cfg.compid}: "
            f"waiting for {self.n} vehicle heartbeats"
        )
        try:
            self._wait(
                lambda: all(ln.sysid is not None for ln in self.links),
                self.cfg.connect_timeout_s,
                "vehicle heartbeats",
            )
        except FlightAborted as exc:
            silent = [ln for ln in self.links if ln.sysid is None]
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
        kinds = {ln.autopilot for ln in self.links}
        for ln in self.links:
            if ln.autopilot not in AUTOPILOT_NAMES:
                raise FlightAborted(
                    f"{ln.name} reports autopilot type {ln.autopilot}; supported: "
                    f"PX4 ({AUTOPILOT_PX4}), ArduPilot ({AUTOPILOT_ARDUPILOT})"
                )
        if len(kinds) != 1:
            raise FlightAborted(
                "vehicles run different autopilots (PX4 and ArduPilot); fly them separately"
            )
        self.autopilot = kinds.pop()
        self._event(None, "connected", f"{self.n} x {AUTOPILOT_NAMES[self.autopilot]}")

    def _configure(self) -> None:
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
                (ln, self._command(ln, M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz))
                for ln in self.links
                if ln.idx not in deaf
            ]
            if not pends:
                break
            self._await_acks(pends, f"message interval {mid} at {hz:g} Hz", fatal=False)
            deaf |= {ln.idx for ln, p in pends if p.result is None}
        # LOCAL_POSITION_NED is the controller's only input: it must flow
        self._wait(
            lambda: all(ln.lpn_t is not None for ln in self.links),
            self.cfg.connect_timeout_s,
            "LOCAL_POSITION_NED from every vehicle",
        )
        if self.cfg.origin == "auto":
            deadline = time.monotonic() + max(3.0, 2 * self.cfg.command_timeout_s)
            for ln in self.links:
                self._command(ln, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)
            while time.monotonic() < deadline and any(ln.origin_enu is None for ln in self.links):
                self._pump(0.005)
            for ln in self.links:
                if ln.origin_enu is None:
                    ln.origin_enu = np.zeros(3)
                    ln.origin_source = "assumed at home (no GPS_GLOBAL_ORIGIN)"
                    self._event(ln, "origin", ln.origin_source)
        else:
            for ln in self.links:
                ln.origin_enu = np.zeros(3)
                ln.origin_source = "shared (--origin shared)"
        # align the vehicles' clocks: instances sharing one simulator clock differ by
        # less than a telemetry period, separately booted autopilots by seconds
        ref = max(ln.lpn_t for ln in self.links)
        for ln in self.links:
            off = ln.lpn_t - ref
            ln.clock_offset_s = 0.0 if abs(off) < 1.0 else off
        self._clock_s = max(ln.lpn_t - ln.clock_offset_s for ln in self.links)

    def _hold_tick(self, t_tick: float) -> None:
        """Pre-mission stream: hold the current position (zero velocity on the ground)."""
        p, v, age = self._state_enu(t_tick)
        if self._phase == "takeoff":
            self._check_health(t_tick, age)
        for ln in self._alive_links():
            vel = np.zeros(3)
            if self._hold_xy is not None and p[ln.idx, 2] > 0.5:
                vel = np.clip(1.0 * (self._hold_xy[ln.idx] - p[ln.idx]), -self.v_max, self.v_max)
            self._send_velocity(ln, vel, t_tick)

    def _start_stream_and_mode(self, attempts: int = 3) -> None:
        self._tick_fn = self._hold_tick
        self._next_tick = None
        mode = self._offboard_mode()
        name = "OFFBOARD" if self.autopilot == AUTOPILOT_PX4 else "GUIDED"
        todo = list(self.links)
        for attempt in range(1, attempts + 1):
            if self.autopilot == AUTOPILOT_PX4:
                # PX4 accepts OFFBOARD only after > 1 s of setpoints at > 2 Hz: wait for
                # 1.5 s of an unbroken stream (a busy host can break it at --speed)
                waiting = tuple(todo)
                self._wait_vehicle_time(
                    lambda waiting=waiting: all(
                        self._clock_s - ln.stream_since >= 1.5 for ln in waiting
                    ),
                    30.0,
                    "the pre-offboard setpoint stream",
                )
            pends = [(ln, self._command(ln, M.MAV_CMD_DO_SET_MODE, *mode)) for ln in todo]
            last = attempt == attempts
            problems = self._await_acks(pends, f"mode {name}", fatal=last)
            todo = [ln for ln, p in pends if p.result != M.MAV_RESULT_ACCEPTED]
            if not todo:
                break
            self._event(None, "retry", f"{len(problems)} vehicle(s) refused {name}; trying again")
        self._wait(
            lambda: all(self._in_offboard(ln) for ln in self.links),
            10.0,
            f"{name} in the heartbeats",
        )
        self._event(None, "mode", f"all vehicles in {name}")

    def _arm(self, rounds: int = 3) -> None:
        """Arm every vehicle; arm again any that disarmed before all were armed.

        PX4 disarms a vehicle that has not taken off 10 s after arming
        (COM_DISARM_PRFLT), ArduPilot likewise (DISARM_DELAY).  On a lossy link
        one vehicle's ARM may need retries for long enough that the first vehicles
        disarm again (seen in CI at --speed 5 with 2 % loss: the retries' wall-clock
        timeouts are 5x longer in vehicle time), so waiting for all armed flags at
        once could never end.  A vehicle still disarmed two heartbeats after its
        ARM was acknowledged is armed again, at most ``rounds`` times in all.
        """
        todo = list(self.links)
        for rnd in range(1, rounds + 1):
            pends = [(ln, self._command(ln, M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)) for ln in todo]
            self._await_acks(pends, "arming")
            hb0 = {ln.idx: ln.hb_count for ln in self.links}

            def settled(hb0=hb0) -> bool:
                return all(ln.armed for ln in self.links) or any(
                    not ln.armed and ln.hb_count >= hb0[ln.idx] + 2 for ln in self.links
                )

            self._wait(settled, 10.0, "armed flag in the heartbeats")
            todo = [ln for ln in self.links if not ln.armed]
            if not todo:
                break
            if rnd == rounds:
                raise FlightAborted(
                    f"{len(todo)} vehicle(s) did not stay armed after {rounds} arming rounds: "
                    + ", ".join(ln.name for ln in todo)
                )
            self._event(None, "retry", f"{len(todo)} vehicle(s) disarmed again; arming them again")
        self._event(None, "armed", "all vehicles armed")

    def _takeoff_targets(self) -> np.ndarray:
        prob = self.problem
        if self.cfg.takeoff == "initial":
            z = np.array(prob.p0[:, 2], dtype=np.float64)
        else:
            lp, _ = prob.leader.state(0.0)
            z = np.full(self.n, float(lp[2]))
        return np.maximum(z, 1.0)

    def _takeoff(self) -> None:
        z_t = self._takeoff_targets()
        climb = self.cfg.climb_speed_mps or min(self.v_max, 5.0)
        p, _, _ = self._state_enu(self._clock_s)
        self._hold_xy = np.column_stack([p[:, :2], z_t])
        if self.autopilot == AUTOPILOT_ARDUPILOT:
            pends = []
            for ln in self.links:
                if p[ln.idx, 2] - ln.origin_enu[2] > 1.0:
                    continue  # already flying (e.g. --spawn air): GUIDED setpoints take it there
                rel = float(z_t[ln.idx] - ln.origin_enu[2])
                pends.append(
                    (
                        ln,
                        self._command(
                            ln, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, rel
                        ),
                    )
                )
            if pends:
                self._await_acks(pends, "takeoff")
            self._tick_fn = self._hold_tick
        else:

            def climb_tick(t_tick: float) -> None:
                p, _, age = self._state_enu(t_tick)
                self._check_health(t_tick, age)
                for ln in self._alive_links():
                    err = self._hold_xy[ln.idx] - p[ln.idx]
                    # climb at `climb`, then brake within half the acceleration limit
                    vz = min(climb, 1.5 * abs(err[2]), math.sqrt(self.a_max * abs(err[2])))
                    vel = np.array([0.8 * err[0], 0.8 * err[1], math.copysign(vz, err[2])])
                    self._send_velocity(ln, vel, t_tick)

            self._tick_fn = climb_tick

        def reached() -> bool:
            if not self._alive_links():
                raise FlightAborted("all vehicles lost during takeoff")
            for ln in self._alive_links():
                if ln.lpn_t is None:
                    return False
                pe = ned_to_enu(ln.p_ned) + ln.origin_enu
                if abs(pe[2] - z_t[ln.idx]) > 0.3 or np.linalg.norm(ln.v_ned) > 0.3:
                    return False
            return True

        limit = float(np.max(z_t)) / min(climb, 2.5) * 2.0 + 30.0
        self._wait_vehicle_time(reached, limit, "every vehicle at its takeoff altitude")
        self._event(None, "takeoff", "all vehicles at altitude: mission starts")

    def _velocity_setpoints(
        self, v: np.ndarray, u: np.ndarray, held_s: float, alive: np.ndarray
    ) -> np.ndarray:
        """Turn the controller's accelerations u (N, 3) into velocity setpoints (N, 3) ENU.

        ``measured``: ``v_sp = v_meas + u * T_lead`` -- each setpoint is a small step
        from the latest measured velocity.  ``integrated`` (default): a velocity
        reference integrates u (``v_ref += u * dt``) and is pulled slowly (time
        constant ``ref_tau_s``) towards the measured velocity, and never further
        from it than ``ref_max_dev_mps``.  The first form loses most of u when the
        measurement is older than the step (telemetry period, latency, the
        autopilot's lag all eat into ``u * dt``); the second keeps the average
        acceleration equal to u whatever the lag, like the double integrator of Eq. 1.
        The pull is slow on purpose: an autopilot whose velocity loop lags by delta
        (drag against a P loop) biases the swarm by about ``delta / (ref_tau_s * k_u1)``
        per vehicle, which the chain topology (Eq. 9) accumulates.
        """
        if self.cfg.setpoint == "measured":
            return v + u * self._lead(held_s)
        if self._v_ref is None:
            self._v_ref = v.copy()
        ref = self._v_ref
        fresh = ~alive | ~np.isfinite(ref).all(axis=1)
        ref[fresh] = v[fresh]
        ref += u * held_s
        ref += (1.0 - math.exp(-held_s / self.cfg.ref_tau_s)) * (v - ref)
        dev = ref - v
        n = np.linalg.norm(dev, axis=1, keepdims=True)
        lim = self.cfg.ref_max_dev_mps
        ref[:] = np.where(n > lim, v + dev * (lim / np.maximum(n, 1e-12)), ref)
        sp = np.linalg.norm(ref, axis=1, keepdims=True)
        ref[:] = np.where(sp > self.v_max, ref * (self.v_max / np.maximum(sp, 1e-12)), ref)
        return ref.copy()

    def _warm_up(self) -> None:
        """Run a throw-away controller once: JIT compilation (numba) must not stall a live cycle."""
        from dpafsa.control.controller import FormationController

        t0 = time.perf_counter()
        scratch = FormationController(self.problem, rng=np.random.default_rng(0))
        p = np.array(self.problem.p0, dtype=np.float64)
        alive = np.ones(self.n, dtype=bool)
        period = max(self.problem.alloc_period_s, self.dt)
        for k in range(3):  # first allocation, warm-started ones
            scratch.step(k * period, p, np.zeros_like(p), alive)
        if self.n > 1:  # and a reallocation after a loss
            alive[-1] = False
            scratch.step(3 * period, p, np.zeros_like(p), alive)
        self._event(None, "controller ready", f"warm-up {1e3 * (time.perf_counter() - t0):.0f} ms")

    def _mission(self) -> tuple[dict[str, list], list[float], list[float]]:
        from dpafsa.control.controller import FormationController

        prob = self.problem
        ctrl = FormationController(prob, rng=self.rng)
        self._ctrl = ctrl
        rec: dict[str, list] = {k: [] for k in ("t", "p", "v", "u", "lp", "lv", "slot", "alive")}
        alloc_times: list[float] = []
        cycle: list[float] = []
        self._t_start = math.ceil(self._clock_s / self.dt) * self.dt
        self._next_tick = self._t_start
        done = {"flag": False}
        last_tick = {"t": None}
        t_end = prob.t_end_s

        def mission_tick(t_tick: float) -> None:
            w0 = time.perf_counter()
            t = t_tick - self._t_start
            p, v, age = self._state_enu(t_tick)
            alive = self._check_health(t_tick, age)
            if not alive.any():
                done["flag"] = True
                return
            if t > t_end + 1e-9:
                done["flag"] = True
                return
            if self._stop:
                done["flag"] = True
                return
            for ln in self.links:  # dead vehicles' last known state, frozen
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
            v_sp = self._velocity_setpoints(v, u, held, alive)
            for ln in self.links:
                if not ln.lost:
                    self._send_velocity(ln, v_sp[ln.idx], t_tick)
            lp, lv = prob.leader.state(t)
            rec["t"].append(t)
            rec["p"].append(p)
            rec["v"].append(v)
            rec["u"].append(u)
            rec["lp"].append(np.asarray(lp, dtype=np.float64))
            rec["lv"].append(np.asarray(lv, dtype=np.float64))
            rec["slot"].append(np.asarray(out.slot_of, dtype=np.int64))
            rec["alive"].append(alive)
            cycle.append(time.perf_counter() - w0)

        gc.freeze()  # long-lived set-up objects out of the collector's way during the flight
        self._tick_fn = mission_tick
        self._event(
            None,
            "mission",
            f"flying {prob.name or 'scenario'} for {t_end:g} s at {self.cfg.rate_hz:g} Hz",
        )
        while not done["flag"]:
            self._pump(0.002)
            if time.monotonic() - self._clock_wall > self.cfg.all_lost_wall_s:
                for ln in self._alive_links():
                    self._mark_lost(ln, f"no telemetry for {self.cfg.all_lost_wall_s:g} s (wall)")
                break
            if (
                self.cfg.max_wall_s is not None
                and time.monotonic() - self._wall0 > self.cfg.max_wall_s
            ):
                self._event(None, "wall-time limit", f"{self.cfg.max_wall_s:g} s")
                break
        self._tick_fn = None
        return rec, alloc_times, cycle

    def _end(self) -> list[str]:
        self._ending = True  # the end action runs even after a stop request
        alive = self._alive_links()
        if not alive:
            return []
        if self.cfg.end == "hold":
            if self.autopilot == AUTOPILOT_PX4:
                mode = (float(MODE_FLAG_CUSTOM), float(PX4_MAIN_AUTO), float(PX4_SUB_AUTO_LOITER))
            else:
                mode = (float(MODE_FLAG_CUSTOM), float(APM_LOITER), 0.0)
            pends = [(ln, self._command(ln, M.MAV_CMD_DO_SET_MODE, *mode)) for ln in alive]
            problems = self._await_acks(pends, "hold mode", fatal=False)
            self._event(None, "end", "vehicles holding position")
            return problems
        pends = [
            (ln, self._command(ln, M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, 0))
            for ln in alive
        ]
        problems = self._await_acks(pends, "landing", fatal=False)
        top = max((-ln.p_ned[2] for ln in alive), default=0.0)
        try:
            self._wait_vehicle_time(
                lambda: all(not ln.armed for ln in alive), top / 0.5 + 30.0, "landing and disarm"
            )
            self._event(None, "end", "all vehicles landed and disarmed")
        except FlightAborted as exc:
            problems.append(str(exc))
        _ = APM_LAND  # ArduCopter's NAV_LAND switches to LAND (9) itself
        return problems
