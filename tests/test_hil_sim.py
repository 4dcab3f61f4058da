"""The vehicle simulator: dynamics, PX4/ArduPilot protocol rules, telemetry, signing."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from test_hil_helpers import RawClient, SimThread, free_base

from dpafsa.hil.autopilot.config import SimConfig
from dpafsa.hil.autopilot.dynamics import PointMassDynamics, make_dynamics
from dpafsa.hil.frames import DEFAULT_HOME, enu_to_geodetic
from dpafsa.hil.mavlink.dialect import mavlink
from dpafsa.hil.mavlink.modes import TYPE_MASK_VELOCITY, px4_custom_mode

M = mavlink
SPAWN = np.array([[0.0, 0.0, 10.0], [20.0, 5.0, 10.0]])


# ------------------------------------------------------------------------ dynamics
def test_point_mass_respects_acceleration_and_speed_limits() -> None:
    d = PointMassDynamics(
        np.array([[0.0, 0.0, 10.0]]), v_max_mps=5.0, a_max_mps2=2.0, vel_tau_s=0.0
    )
    thrust = np.array([True])
    acc = []
    for _ in range(300):
        d.step(np.array([[100.0, 0.0, 0.0]]), thrust, 0.01)
        acc.append(np.linalg.norm(d.a))
    assert max(acc) <= 2.0 + 1e-9
    assert np.linalg.norm(d.v) == pytest.approx(5.0)
    roll, pitch, _ = d.attitude()[0][0]
    assert abs(pitch) < 1e-6 and abs(roll) < 1e-6  # not accelerating any more: level


def test_point_mass_tracks_setpoint_with_lag_and_stays_on_ground() -> None:
    d = PointMassDynamics(np.zeros((2, 3)), v_max_mps=10.0, a_max_mps2=50.0, vel_tau_s=0.05)
    d.step(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, -1.0]]), np.array([True, True]), 0.05)
    np.testing.assert_allclose(d.p, 0.0)  # on the ground: no sliding, no digging in
    for _ in range(100):
        d.step(np.array([[0.0, 0.0, 2.0], [1.0, 0.0, 2.0]]), np.array([True, True]), 0.01)
    np.testing.assert_allclose(d.v, [[0.0, 0.0, 2.0], [1.0, 0.0, 2.0]], atol=1e-6)
    # motors off: falls and stops on the ground
    for _ in range(500):
        d.step(np.zeros((2, 3)), np.array([False, True]), 0.01)
    assert d.p[0, 2] == 0.0 and d.p[1, 2] > 1.0


def test_point_mass_ignores_non_finite_commands() -> None:
    d = make_dynamics("point-mass", np.array([[0.0, 0.0, 5.0]]), v_max_mps=5.0, a_max_mps2=3.0)
    d.step(np.array([[np.nan, np.inf, 1.0]]), np.array([True]), 0.01)
    assert np.all(np.isfinite(d.p)) and np.all(np.isfinite(d.v))


def test_quadrotor_dynamics_tracks_velocity() -> None:
    pytest.importorskip("rotorpy")
    d = make_dynamics("quadrotor", np.array([[0.0, 0.0, 0.0]]), v_max_mps=5.0, a_max_mps2=3.0)
    for _ in range(300):  # 3 s climb at 1 m/s, then 2 s east at 2 m/s
        d.step(np.array([[0.0, 0.0, 1.0]]), np.array([True]), 0.01)
    assert 2.0 < d.p[0, 2] < 3.2
    for _ in range(200):
        d.step(np.array([[2.0, 0.0, 0.0]]), np.array([True]), 0.01)
    assert d.v[0, 0] == pytest.approx(2.0, abs=0.3)
    assert abs(d.att[0, 0]) < 0.5 and np.all(np.isfinite(d.att))


def test_unknown_dynamics_and_bad_config() -> None:
    with pytest.raises(ValueError, match="unknown dynamics"):
        make_dynamics("jet", np.zeros((1, 3)), v_max_mps=1.0, a_max_mps2=1.0)
    with pytest.raises(ValueError, match="same ground point"):
        SimConfig(spawn_enu=np.array([[0.0, 0, 5], [0.2, 0, 9]]), v_max_mps=5, a_max_mps2=3)
    with pytest.raises(ValueError, match="--speed"):
        SimConfig(spawn_enu=SPAWN, v_max_mps=5, a_max_mps2=3, speed=0)


# ------------------------------------------------------------------------ protocol
def _cfg(profile: str, base: int, **kw) -> SimConfig:
    return SimConfig(
        spawn_enu=SPAWN,
        v_max_mps=8.0,
        a_max_mps2=4.0,
        profile=profile,
        speed=4.0,
        base_port=base,
        **kw,
    )


def _setpoint(
    cl: RawClient, sysid: int, v_ned, mask: int = TYPE_MASK_VELOCITY, target: int | None = None
):
    cl.send(
        cl.f.set_position_target_local_ned_encode(
            0,
            sysid if target is None else target,
            1,
            M.MAV_FRAME_LOCAL_NED,
            mask,
            0,
            0,
            0,
            *v_ned,
            0,
            0,
            0,
            0,
            0,
        )
    )


def _stream(cl: RawClient, sim, v_ned, vehicle_s: float, sysid: int = 1) -> None:
    t_end = sim.t + vehicle_s
    while sim.t < t_end:
        _setpoint(cl, sysid, v_ned)
        cl.poll(0.005)


@pytest.mark.network
def test_px4_profile_rules() -> None:
    base = free_base("px4", 2)
    cl = RawClient(base)
    try:
        with SimThread(_cfg("px4", base)) as st:
            sim = st.sim
            hb = cl.wait_for("HEARTBEAT")
            assert hb.autopilot == M.MAV_AUTOPILOT_PX4 and hb.type == M.MAV_TYPE_QUADROTOR
            assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
            assert hb.get_header().srcSystem == 1 and hb.get_header().srcComponent == 1
            # message interval: accepted, and the stream follows it
            ack = cl.command(
                1, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1e6 / 50
            )
            assert ack.result == M.MAV_RESULT_ACCEPTED and ack.target_system == 255
            t0, n0 = sim.t, sum(m.get_type() == "LOCAL_POSITION_NED" for m in cl.msgs)
            while sim.t - t0 < 2.0:
                cl.poll()
            n1 = sum(m.get_type() == "LOCAL_POSITION_NED" for m in cl.msgs)
            assert 85 <= (n1 - n0) <= 115  # ~50 Hz of vehicle time
            assert (
                cl.command(1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 10.0).result
                == M.MAV_RESULT_DENIED
            )
            assert cl.command(1, 31000).result == M.MAV_RESULT_UNSUPPORTED
            # OFFBOARD without a setpoint stream is refused (and said why)
            ack = cl.command(1, M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
            assert ack.result == M.MAV_RESULT_DENIED
            texts = [m.text for m in cl.msgs if m.get_type() == "STATUSTEXT"]  # sent before the ack
            assert any(
                "Offboard refused" in (t.decode() if isinstance(t, bytes) else t) for t in texts
            )
            # > 1 s of setpoints at > 2 Hz: accepted, armed, climbing
            _stream(cl, sim, (0.0, 0.0, 0.0), 1.2)
            assert (
                cl.command(1, M.MAV_CMD_DO_SET_MODE, 1 | 128, 6, 0).result == M.MAV_RESULT_ACCEPTED
            )
            assert cl.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
            hb = cl.wait_for("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            assert hb.custom_mode == px4_custom_mode(6)
            _stream(cl, sim, (0.0, 0.0, -2.0), 2.0)
            lpn = cl.wait_for("LOCAL_POSITION_NED")
            assert lpn.z < -2.0 and lpn.vz < -1.5  # NED: up is negative
            assert (
                cl.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_DENIED
            )  # in the air
            # a NaN setpoint is dropped and counted, a setpoint for sysid 9 is not ours
            _setpoint(cl, 1, (math.nan, 0.0, 0.0))
            _setpoint(cl, 1, (0.0, 0.0, 0.0), target=9)
            cl.poll(0.1)
            # silence: PX4 fails safe to Hold (AUTO.LOITER) 1 s (vehicle time) after the last
            # valid setpoint; event-based: the failsafe's own time against that setpoint's
            hb = cl.wait_for(
                "HEARTBEAT", lambda m: m.custom_mode == px4_custom_mode(4, 3), timeout_s=3.0
            )
            t0 = sim.vehicles[0].sp_last
            fs = [e["t_s"] for e in sim.events if "failsafe" in e.get("detail", "")]
            assert fs and 1.0 < fs[0] - t0 <= 1.0 + 2 * sim.h + 1e-6
            veh = sim.vehicles[0]
            assert veh.bad_setpoints == 1 and veh.failsafes == 1
            assert veh.codec.counters.wrong_target == 1
    finally:
        cl.close()
    stats = st.stats
    assert stats["vehicles"][0]["commands"]["176:denied"] == 1
    assert stats["vehicles"][0]["refusals"]


@pytest.mark.network
def test_ardupilot_profile_guided_takeoff_and_timeout() -> None:
    base = free_base("ardupilot", 2)
    cl = RawClient(base)
    try:
        with SimThread(_cfg("ardupilot", base)) as st:
            sim = st.sim
            hb = cl.wait_for("HEARTBEAT")
            assert (
                hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.custom_mode == 0
            )  # STABILIZE
            # takeoff needs GUIDED and armed
            assert (
                cl.command(1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5).result
                == M.MAV_RESULT_DENIED
            )
            assert cl.command(1, M.MAV_CMD_DO_SET_MODE, 1, 4).result == M.MAV_RESULT_ACCEPTED
            assert cl.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
            assert (
                cl.command(1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5).result
                == M.MAV_RESULT_ACCEPTED
            )
            cl.wait_for(
                "LOCAL_POSITION_NED", lambda m: m.z < -4.9 and abs(m.vz) < 0.2, timeout_s=10
            )
            # a velocity setpoint is followed, then 3 s without one stops the vehicle
            _stream(cl, sim, (2.0, 0.0, 0.0), 1.5)
            assert sim.dyn.v[0, 1] == pytest.approx(2.0, abs=0.2)  # north = ENU y
            t0 = sim.t
            while sim.t - t0 < 3.6:
                cl.poll()
            assert np.linalg.norm(sim.dyn.v[0]) < 0.5
            assert sim.vehicles[0].mode == 4  # still GUIDED
            assert any(e["event"] == "guided timeout" for e in sim.events)
            assert cl.command(1, M.MAV_CMD_DO_SET_MODE, 1, 99).result == M.MAV_RESULT_DENIED
    finally:
        cl.close()


@pytest.mark.network
def test_telemetry_contents_gps_imu_origin() -> None:
    base = free_base("px4", 2)
    cl = RawClient(base)
    try:
        with SimThread(_cfg("px4", base, gps_sigma_m=0.3)):
            gpi = cl.wait_for("GLOBAL_POSITION_INT")
            raw = cl.wait_for("GPS_RAW_INT")
            imu = cl.wait_for("HIGHRES_IMU")
            org = cl.wait_for("GPS_GLOBAL_ORIGIN")
            cl.wait_for("SYS_STATUS")
            st_ = cl.wait_for("SYSTEM_TIME")
            lpn = cl.wait_for("LOCAL_POSITION_NED")
    finally:
        cl.close()
    lla = enu_to_geodetic(np.array([0.0, 0.0, 0.0]), DEFAULT_HOME)
    assert gpi.lat == pytest.approx(lla[0] * 1e7, abs=2) and gpi.relative_alt == 0
    assert raw.fix_type == 3 and abs(raw.lat - lla[0] * 1e7) < 100  # noise of ~0.3 m ~ 30e-7 deg
    assert imu.zacc == pytest.approx(-9.8, abs=0.3)  # on the ground: specific force up
    assert org.latitude == pytest.approx(lla[0] * 1e7, abs=1)
    assert lpn.x == pytest.approx(0.0, abs=1e-6)  # local frame starts at the vehicle
    assert st_.time_unix_usec > 1.6e15


@pytest.mark.network
def test_vehicle_clock_runs_at_speed(monkeypatch) -> None:
    """The vehicle clock advances ``speed`` x the wall clock, and its telemetry carries it.

    Event-based: the simulator reads a wall clock this test moves by hand (in steps
    small enough never to trigger its slow-down rule), so the host's load cannot
    change the outcome; only a clock law other than ``t = speed * wall`` can.
    """
    from dpafsa.hil.autopilot import simulator as simulator_module

    class HandClock:
        now = 1000.0
        reads = 0

        def monotonic(self) -> float:
            self.reads += 1
            return self.now

        def time(self) -> float:
            return time.time()

        def sleep(self, s: float) -> None:
            time.sleep(min(s, 0.001))

    clock = HandClock()
    monkeypatch.setattr(simulator_module, "time", clock)
    base = free_base("px4", 2)
    cl = RawClient(base)
    speed, step_wall, steps = 4.0, 0.02, 50  # 0.08 s of vehicle time per step < max lag 0.1 s
    try:
        with SimThread(_cfg("px4", base)) as st:
            sim, h = st.sim, st.sim.h
            deadline = time.monotonic() + 10.0
            while clock.reads == 0 and time.monotonic() < deadline:
                time.sleep(0.001)  # until the run loop has read its start time (wall0)
            time.sleep(0.05)
            for k in range(1, steps + 1):
                clock.now += step_wall
                target = speed * step_wall * k
                deadline = time.monotonic() + 10.0
                while sim.t + h <= target - 1e-9 and time.monotonic() < deadline:
                    time.sleep(0.0005)
            t_end, slowdowns = sim.t, sim.slowdowns
            cl.wait_for("LOCAL_POSITION_NED")
            while cl.poll(0.05):  # what the vehicles sent until now
                pass
            last_ms = max(m.time_boot_ms for m in cl.msgs if m.get_type() == "LOCAL_POSITION_NED")
    finally:
        cl.close()
    assert slowdowns == 0
    assert t_end == pytest.approx(speed * step_wall * steps, abs=h + 1e-9)
    assert last_ms * 1e-3 <= t_end + 1e-9 and last_ms * 1e-3 > t_end - 0.1  # 30 Hz stream


@pytest.mark.network
def test_signing_rejects_unsigned_commands() -> None:
    key = bytes(range(1, 33))
    base = free_base("px4", 2)
    plain = RawClient(base, key=key, sign=False)  # checks the vehicle's signature, does not sign
    try:
        with SimThread(_cfg("px4", base, signing_key=key)) as st:
            hb = plain.wait_for("HEARTBEAT")
            assert hb.get_header() is not None
            plain.send(
                plain.f.command_long_encode(
                    1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
                )
            )
            c = st.sim.vehicles[0].codec.counters
            deadline = time.monotonic() + 10.0  # the simulator thread reads it when it can
            while c.unsigned_rejected < 1 and time.monotonic() < deadline:
                plain.poll(0.05)
            assert c.unsigned_rejected >= 1 and c.rx_messages == 0
            with pytest.raises(AssertionError):  # and it was not answered
                plain.wait_for("COMMAND_ACK", timeout_s=0.5)
            plain.codec = type(plain.codec)(255, 190, signing_key=key)  # now sign
            assert (
                plain.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
            )
            wrong = type(plain.codec)(255, 190, signing_key=bytes(32))
            plain.send_raw(
                wrong.encode(wrong.factory.command_long_encode(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0))
            )
            deadline = time.monotonic() + 10.0  # the simulator thread reads it when it can
            while c.bad_signature < 1 and time.monotonic() < deadline:
                plain.poll(0.05)
            assert c.bad_signature >= 1
            assert st.sim.vehicles[0].armed  # the forged disarm was not obeyed
    finally:
        plain.close()
