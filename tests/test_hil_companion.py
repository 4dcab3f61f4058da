"""The companion against the simulator over real loopback links (threads in one process).

Flights use the 4-vehicle test scenario, short missions and ``speed`` > 1 so
the suite stays short; the controller only ever sees received telemetry.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_hil_helpers import SimThread, free_base, mini_problem

from dpafsa.hil.autopilot.config import SimConfig
from dpafsa.hil.autopilot.faults import FaultSpec
from dpafsa.hil.companion.companion import Companion
from dpafsa.hil.companion.config import CompanionConfig
from dpafsa.hil.companion.session import Session
from dpafsa.hil.mavlink.modes import TYPE_MASK_VELOCITY
from dpafsa.hil.mavlink.ports import parse_connections
from dpafsa.types import Status

pytestmark = pytest.mark.network
SPEED = 5.0


def _fly(
    problem,
    *,
    profile="px4",
    transport="udp",
    spawn="ground",
    t_end=None,
    sim_kw=None,
    comp_kw=None,
    on_event=None,
):
    sim_kw, comp_kw = dict(sim_kw or {}), dict(comp_kw or {})
    n = problem.n_vehicles
    base = free_base(profile, n, transport)
    layout = profile if transport == "udp" else "ardupilot-tcp"
    scfg = SimConfig(
        spawn_enu=np.asarray(problem.p0),
        v_max_mps=problem.dynamics.v_max_mps,
        a_max_mps2=problem.dynamics.a_max_mps2,
        profile=profile,
        speed=sim_kw.pop("speed", SPEED),
        base_port=base,
        transport=transport,
        spawn=spawn,
        **sim_kw,
    )
    with SimThread(scfg) as st:
        events = []

        def log(line: str) -> None:
            events.append(line)
            if on_event is not None:
                on_event(line, st.sim)

        ccfg = CompanionConfig(
            links=tuple(parse_connections(f"{layout}://127.0.0.1:{base}", n)),
            rate_hz=50.0,
            t_end_s=t_end,
            connect_timeout_s=15.0,
            **comp_kw,
        )
        comp = Companion(problem, ccfg, rng=np.random.default_rng(0), log=log)
        res = comp.fly()
    return res, st.stats, events


def test_px4_flight_from_telemetry_only(tmp_path) -> None:
    cfg, problem = mini_problem(tmp_path, t_end=4.0)
    res, stats, _ = _fly(problem)
    assert res.status == Status.OK, res.message
    assert res.autopilot == "px4"
    tr = res.trajectory
    assert tr.p.shape[1:] == (4, 3) and tr.alive.all()
    assert np.median(np.diff(tr.t)) == pytest.approx(0.02, abs=1e-9)  # vehicle clock, 50 Hz
    assert 3.9 <= tr.t[-1] <= 4.02 and len(tr.t) > 80  # ticks may be missed on a busy host
    # takeoff "initial": the mission starts where `dpafsa run` starts (per-vehicle origins applied)
    np.testing.assert_allclose(tr.p[0], problem.p0, atol=0.6)
    for v in stats["vehicles"]:
        assert v["bad_setpoints"] == 0 and v["clamped_setpoints"] == 0  # never NaN, never > v_max
        assert set(v["type_masks"]) == {str(TYPE_MASK_VELOCITY)}
        assert v["commands"]["511:accepted"] >= 5  # telemetry rates requested
        assert v["commands"]["176:accepted"] >= 1 and v["commands"]["400:accepted"] == 1
        assert v["mode"] == "AUTO.LOITER"  # --end hold
    assert res.counters["nonfinite_setpoints"] == 0
    links = res.link_stats
    assert all(ln["origin_source"] == "GPS_GLOBAL_ORIGIN" for ln in links)
    assert all(40 < ln["rates_hz"]["LOCAL_POSITION_NED"] < 55 for ln in links)
    assert len(res.cycle_time_s) == len(tr.t)


def test_ardupilot_over_tcp_with_takeoff_command_and_land(tmp_path) -> None:
    _, problem = mini_problem(tmp_path, t_end=2.0)
    res, stats, events = _fly(
        problem,
        profile="ardupilot",
        transport="tcp",
        comp_kw={"end": "land"},
        sim_kw={"land_speed_mps": 4.0},
    )
    assert res.status == Status.OK, res.message
    assert res.autopilot == "ardupilot"
    for v in stats["vehicles"]:
        assert v["commands"]["22:accepted"] == 1  # MAV_CMD_NAV_TAKEOFF
        assert v["commands"]["21:accepted"] == 1  # MAV_CMD_NAV_LAND
        assert not v["armed"] and v["p_enu"][2] == pytest.approx(0.0, abs=0.05)
    assert any("landed and disarmed" in e for e in events)


def test_lost_link_vehicle_is_dropped_and_slots_reallocated(tmp_path) -> None:
    _, problem = mini_problem(tmp_path, t_end=5.0)
    fired = {}

    def on_event(line, sim):
        if "mission - flying" in line and not fired:
            fired["t"] = sim.t
            sim.schedule_link_drop(1, sim.t + 1.0)

    res, _, _ = _fly(problem, spawn="air", on_event=on_event, comp_kw={"telemetry_timeout_s": 0.5})
    assert res.status == Status.OK, res.message
    assert set(res.lost) == {1} and "telemetry timeout" in res.lost[1]["reason"]
    assert 1.0 <= res.lost[1]["t_s"] <= 3.5  # dropped at 1 s; detected within a few timeouts
    tr = res.trajectory
    k = int(np.argmax(~tr.alive[:, 1]))
    assert k > 0 and not tr.alive[k:, 1].any() and tr.alive[:, [0, 2, 3]].all()
    assert (tr.slot_of[k:, 1] == -1).all()
    for row in tr.slot_of[k:]:  # the survivors hold distinct slots
        alive_slots = row[[0, 2, 3]]
        assert len(set(alive_slots.tolist())) == 3 and (alive_slots >= 0).all()
    assert tr.t[-1] >= 4.9  # and kept flying to the end
    assert "1 vehicle(s) lost" in res.message


def test_failed_vehicle_is_detected_from_its_heartbeat(tmp_path) -> None:
    _, problem = mini_problem(tmp_path, t_end=4.0)

    def on_event(line, sim):
        if "mission - flying" in line:
            sim.schedule_failure(2, sim.t + 1.0)

    res, stats, _ = _fly(problem, spawn="air", on_event=on_event)
    assert res.status == Status.OK, res.message
    assert set(res.lost) == {2}
    assert "emergency" in res.lost[2]["reason"] or "disarmed" in res.lost[2]["reason"]
    assert stats["vehicles"][2]["failed"]


def test_ten_percent_loss_and_50ms_latency(tmp_path) -> None:
    _, problem = mini_problem(tmp_path, t_end=4.0)
    faults = tuple(FaultSpec(latency_s=0.05, loss=0.1) for _ in range(4))
    res, stats, _ = _fly(
        problem,
        spawn="air",
        sim_kw={"faults": faults},
        # 10 % loss each way fails a command round trip 19 % of the time; on a loaded
        # 2-core host (simulator and companion share one GIL here) 4 tries of 0.3 s
        # were not always enough (a CI run lost an arming ACK 4 times): give the
        # command protocol the retries a lossy radio link needs
        comp_kw={"command_timeout_s": 0.5, "command_retries": 8},
    )
    assert res.status == Status.OK, res.message
    assert not res.lost
    loss = [ln["loss_fraction"] for ln in res.link_stats]
    assert all(0.05 < x < 0.16 for x in loss), (
        loss
    )  # what the companion saw in the MAVLink seq numbers
    dropped = sum(v["counters"]["fault_dropped"] for v in stats["vehicles"])
    assert dropped > 100
    assert res.counters["stale_extrapolations"] > 0


def test_nan_from_the_controller_becomes_a_hold_setpoint(tmp_path, monkeypatch) -> None:
    from dpafsa.control import controller as ctl

    real = ctl.FormationController.step

    def poisoned(self, t_s, p, v, alive):
        out = real(self, t_s, p, v, alive)
        u = out.u.copy()
        u[0] = np.nan
        return type(out)(
            u, out.slot_of, out.reallocated, out.alloc_time_s, out.assignment, out.escaping
        )

    monkeypatch.setattr(ctl.FormationController, "step", poisoned)
    _, problem = mini_problem(tmp_path, t_end=1.0)
    res, stats, _ = _fly(problem, spawn="air")
    assert (
        res.counters["nonfinite_setpoints"] >= len(res.trajectory.t) > 10
    )  # every cycle, vehicle 0
    assert all(v["bad_setpoints"] == 0 for v in stats["vehicles"])  # nothing non-finite went out


def test_refusal_is_reported_with_vehicle_and_reason(tmp_path) -> None:
    _, problem = mini_problem(tmp_path, t_end=1.0)
    res, _, _ = _fly(problem, sim_kw={"fail_at_s": {0: 0.0}})
    assert res.status == Status.FAILED
    assert "vehicle 0 (sysid 1) refused mode OFFBOARD (DO_SET_MODE): FAILED" in res.message
    assert res.trajectory is None


def test_signing_end_to_end_and_missing_key_hint(tmp_path) -> None:
    key = bytes(range(100, 132))
    _, problem = mini_problem(tmp_path, t_end=1.0)
    res, stats, _ = _fly(
        problem, spawn="air", sim_kw={"signing_key": key}, comp_kw={"signing_key": key}
    )
    assert res.status == Status.OK, res.message
    assert all(v["counters"]["unsigned_rejected"] == 0 for v in stats["vehicles"])
    res, stats, _ = _fly(
        problem,
        spawn="air",
        sim_kw={"signing_key": key},
        comp_kw={"command_timeout_s": 0.3, "command_retries": 1},
    )
    assert res.status == Status.FAILED
    assert "no COMMAND_ACK" in res.message and "--signing-key-file" in res.message
    assert all(v["counters"]["unsigned_rejected"] > 0 for v in stats["vehicles"])


def test_config_validation() -> None:
    links = tuple(parse_connections("px4", 2))
    with pytest.raises(ValueError, match="--rate"):
        CompanionConfig(links=links, rate_hz=100.0)
    with pytest.raises(ValueError, match="--end"):
        CompanionConfig(links=links, end="crash")


@pytest.mark.slow  # ~8 s: RotorPy at 2x; the dynamics are tested alone in test_hil_sim.py
# (test_quadrotor_dynamics_tracks_velocity), the companion's flight with the point-mass above
def test_quadrotor_dynamics_flight(tmp_path) -> None:
    pytest.importorskip("rotorpy")
    _, problem = mini_problem(tmp_path, t_end=1.5)
    res, stats, _ = _fly(problem, spawn="air", sim_kw={"dynamics": "quadrotor", "speed": 2.0})
    assert res.status == Status.OK, res.message
    assert stats["dynamics"] == "quadrotor"
    tr = res.trajectory
    assert np.all(np.isfinite(tr.p)) and len(tr.t) > 30
    np.testing.assert_allclose(tr.p[0], problem.p0, atol=0.5)  # hovering where it started
    moved = np.linalg.norm(tr.p[-1] - tr.p[0], axis=1)
    assert moved.mean() > 0.5  # RotorPy's rigid bodies followed the velocity setpoints
    assert all(v["bad_setpoints"] == 0 for v in stats["vehicles"])


def test_vehicles_that_disarm_while_another_is_still_arming_are_armed_again(
    tmp_path, monkeypatch
) -> None:
    """Regression (a CI failure at --speed 5, 2 % loss): vehicle 2's ARM needed a retry,
    and before its ACK came the others had auto-disarmed (no takeoff within the
    auto-disarm time), so 'all armed' never held.  The companion now arms them again."""
    from dpafsa.hil.autopilot import simulator as vehicle_sim

    monkeypatch.setattr(vehicle_sim, "AUTO_DISARM_S", 6.0)  # vehicle time; PX4's is 10 s
    orig = Session.send_command
    dropped = []

    def lossy(self, link, pend, confirmation):
        if pend.command == 400 and link.idx == 2 and not dropped:
            dropped.append(confirmation)  # the first ARM to vehicle 2 is lost on the way
            return None
        return orig(self, link, pend, confirmation)

    monkeypatch.setattr(Session, "send_command", lossy)
    _, problem = mini_problem(tmp_path, t_end=1.0)
    # the ARM retry comes 2.5 s of wall time = 10 s of vehicle time later: after the others
    # (armed at once) have disarmed again (6 s of vehicle time = 1.5 s of wall time)
    res, stats, events = _fly(problem, sim_kw={"speed": 4.0}, comp_kw={"command_timeout_s": 2.5})
    assert dropped == [0]
    assert res.status == Status.OK, res.message
    assert any("disarmed again; arming them again" in e for e in events), events
    auto = [
        e["vehicle"]
        for e in stats["events"]
        if e["event"] == "disarmed" and "auto-disarm" in e.get("detail", "")
    ]
    assert set(auto) == {0, 1, 3}  # they did disarm, and were armed again
    for i, v in enumerate(stats["vehicles"]):
        assert v["commands"]["400:accepted"] >= (2 if i != 2 else 1)


def test_safety_filter_runs_in_the_companion(tmp_path) -> None:
    """The companion flies FormationController.step, so safety.filter acts over MAVLink too."""
    from dataclasses import replace

    from dpafsa.safety import SafetyFilter, SafetyParams

    cfg, problem = mini_problem(tmp_path, t_end=3.0)
    prm = SafetyParams(
        a_max_mps2=problem.dynamics.a_max_mps2,
        v_max_mps=problem.dynamics.v_max_mps,
        ds_uav_m=40.0,  # a margin the mini formation violates: the filter must act
        ds_obs_m=1.25,
        dt_s=0.02,
    )
    problem = replace(problem, safety=SafetyFilter(prm, problem.obstacles))
    res, _, _ = _fly(problem)
    assert res.status == Status.OK, res.message
    s = res.summary()["safety_filter"]
    # every control cycle went through the filter (how many cycles a loaded host manages
    # at 5x is not the point)
    assert s["mode"] == "decentralized" and s["steps"] >= len(res.trajectory.t) >= 30
    assert s["modified"] + s["fallbacks"] > 0


def test_companion_records_the_tracked_reference(tmp_path) -> None:
    """control.virtual_centre_weight / metrics.reference reach the companion: its trajectory's
    leader is r(t) = p_0 + w (cbar - p_0) in x-y of the states it flew with (docs/MODEL.md
    sec. 18), not the leader."""
    from dataclasses import replace

    _, problem = mini_problem(tmp_path, t_end=2.0)
    w = 0.5
    problem = replace(problem, virtual_centre_weight=w, metrics_reference="tracked")
    res, _, _ = _fly(problem)
    assert res.status == Status.OK, res.message
    tr = res.trajectory
    lead = np.stack([problem.leader.state(t)[0] for t in tr.t])
    cbar = np.stack([tr.p[k][tr.alive[k]].mean(axis=0) for k in range(len(tr.t))])
    want = lead.copy()
    want[:, :2] = lead[:, :2] + w * (cbar[:, :2] - lead[:, :2])
    np.testing.assert_allclose(tr.leader_p, want, rtol=1e-12, atol=1e-9)
    assert np.abs(tr.leader_p - lead).max() > 0.5


def test_flight_leaves_the_callers_heap_unfrozen(tmp_path) -> None:
    """The companion freezes the heap for the mission only (gc.freeze), and undoes it."""
    import gc

    start = gc.get_freeze_count()
    during: list[int] = []

    def on_event(line: str, sim) -> None:
        if "companion: mission - flying" in line:
            during.append(gc.get_freeze_count())

    _, problem = mini_problem(tmp_path, t_end=1.0)
    res, _, _ = _fly(problem, on_event=on_event)
    assert res.status == Status.OK, res.message
    assert during and during[0] > start  # frozen while flying
    assert gc.get_freeze_count() == start  # and not after
