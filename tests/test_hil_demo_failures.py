"""``hil demo`` compares like with like when vehicles fail.

Unit tests of the clock conversion and mirroring rules (``mirror_failures``),
the simulator's stdin commands, and one end-to-end demo (two processes on
loopback, ``--speed 5``) with a failure of each kind, each on its own vehicle:
a ``--fail-vehicle`` mirrored into the SIL reference, a scenario's own
``faults.vehicle_failures`` injected into the simulator at mission time, and a
permanent ``--drop-link``.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from test_hil_helpers import free_base, mini_scenario
from typer.testing import CliRunner

from dpafsa.hil.cli import app, parse_sim_command
from dpafsa.hil.demo import MissionStartWatch
from dpafsa.hil.failure_mirror import (
    FailureSource,
    mirror_failures,
    option_failures,
    plan_injection,
)

runner = CliRunner()


def _stats(events=(), failed=(), sim_time=30.0, n=4) -> dict:
    return {
        "sim_time_s": sim_time,
        "events": [{"t_s": t, "vehicle": i, "event": "FAILED", "detail": ""} for i, t in events],
        "vehicles": [{"vehicle": i, "failed": i in failed} for i in range(n)],
    }


# ------------------------------------------------------------------ option parsing
def test_option_failures_vehicle_time_and_drop_precedence() -> None:
    src = option_failures(
        4,
        ("1@12.5",),
        ("3@20:22",),
        ("2:loss=0.1,drop_at=15", "3:drop_at=5", "0:drop_at=7", "0:loss=0.2"),
    )
    assert src == [
        FailureSource("--fail-vehicle 1@12.5", "failure", 1, 12.5),
        # --link-fault 2 drops for good; --drop-link overrides vehicle 3's --link-fault;
        # vehicle 0's later --link-fault (no drop_at) replaces its earlier one, as in hil sim
        FailureSource("--link-fault 2:loss=0.1,drop_at=15", "link drop", 2, 15.0, None),
        FailureSource("--drop-link 3@20:22", "link drop", 3, 20.0, 22.0),
    ]
    with pytest.raises(ValueError, match="a failure has no end time"):
        option_failures(4, ("1@3:4",), (), ())
    with pytest.raises(ValueError, match="vehicle index must be in 0..3"):
        option_failures(4, ("7@3",), (), ())


def test_option_failures_match_the_simulator_fault_specs() -> None:
    from dpafsa.hil.autopilot.faults import fault_specs

    lf, dl = ("2:loss=0.1,drop_at=15", "3:drop_at=5", "0:drop_at=7", "0:loss=0.2"), ("3@20:22",)
    specs = fault_specs(4, 0, 0, 0, 0, 0, list(lf), list(dl))
    drops = {s.vehicle: (s.t_boot_s, s.restore_boot_s) for s in option_failures(4, (), dl, lf)}
    want = {
        i: (s.drop_at_s, s.restore_at_s) for i, s in enumerate(specs) if s.drop_at_s is not None
    }
    assert drops == want


# ------------------------------------------------------------------ mirroring rules
def test_mirror_converts_to_mission_time_one_failure_per_vehicle() -> None:
    sources = [
        FailureSource("--fail-vehicle 1@12", "failure", 1, 12.0),
        FailureSource("--drop-link 2@14", "link drop", 2, 14.0),
        FailureSource("--fail-vehicle 2@16", "failure", 2, 16.0),
    ]
    recs, sil = mirror_failures(
        sources,
        mission_start_boot_s=10.0,
        t_end_s=8.0,
        sim_stats=_stats([(1, 12.01), (2, 16.0)], failed=(1, 2)),
        hil_lost={"1": {"t_s": 3.0}, "2": {"t_s": 5.0}},
    )
    assert sil == [(1, 2.0), (2, 4.0)]  # requested vehicle time - mission start
    assert [r["used_by_sil"] for r in recs] == [True, True, False]
    assert recs[0]["note"] == "on time" and recs[0]["applied_boot_s"] == 12.0
    assert "failed earlier (t = 4 s)" in recs[2]["note"]


def test_mirror_late_missing_before_start_and_after_end() -> None:
    sources = [
        FailureSource("scenario", "failure", 0, 10.0),  # injected late: failed at 10.4
        FailureSource("--fail-vehicle 1@40", "failure", 1, 40.0),  # after the simulator stopped
        FailureSource("--fail-vehicle 2@8", "failure", 2, 8.0),  # during takeoff
        FailureSource("--fail-vehicle 3@19", "failure", 3, 19.0),  # after the mission end
    ]
    recs, sil = mirror_failures(
        sources,
        mission_start_boot_s=10.0,
        t_end_s=6.0,
        sim_stats=_stats([(0, 10.4), (2, 8.0), (3, 19.0)], failed=(0, 2, 3), sim_time=20.0),
        hil_lost={},
    )
    assert sil == [(0, pytest.approx(0.4)), (2, 0.0)]
    assert recs[0]["note"].startswith("late by 0.400 s") and recs[0]["applied_boot_s"] == 10.4
    assert recs[1]["note"].startswith("did not happen") and not recs[1]["used_by_sil"]
    assert "before the mission start" in recs[2]["note"] and recs[2]["t_s"] == 0.0
    assert "after the mission end" in recs[3]["note"] and not recs[3]["used_by_sil"]


def test_mirror_timed_drop_counts_only_if_the_companion_lost_the_vehicle() -> None:
    sources = [
        FailureSource("--drop-link 1@12:14", "link drop", 1, 12.0, 14.0),
        FailureSource("--drop-link 2@12:12.3", "link drop", 2, 12.0, 12.3),
        FailureSource("--drop-link 3@13", "link drop", 3, 13.0),
    ]
    recs, sil = mirror_failures(
        sources,
        mission_start_boot_s=10.0,
        t_end_s=8.0,
        sim_stats=_stats(),
        hil_lost={"1": {"t_s": 3.0}, "3": {"t_s": 4.0}},
    )
    assert sil == [(1, 2.0), (3, 3.0)]
    assert "never takes a lost vehicle back" in recs[0]["note"]
    assert "ridden out" in recs[1]["note"] and not recs[1]["used_by_sil"]
    assert recs[2]["note"].startswith("permanent link drop")


def test_mirror_without_simulator_statistics_assumes_requested_times() -> None:
    _, sil = mirror_failures(
        [FailureSource("--fail-vehicle 1@12", "failure", 1, 12.0)],
        mission_start_boot_s=10.5,
        t_end_s=8.0,
        sim_stats=None,
        hil_lost={},
    )
    assert sil == [(1, 1.5)]


def test_plan_injection_skips_a_vehicle_failed_earlier_by_option() -> None:
    opts = [FailureSource("--fail-vehicle 1@12", "failure", 1, 12.0)]
    plan = plan_injection([(1, 5.0), (2, 1.5)], opts, 10.0)
    assert [(p["vehicle"], p["t_boot_s"], p["sent"]) for p in plan] == [
        (1, 15.0, False),
        (2, 11.5, True),
    ]
    assert "--fail-vehicle 1@12 fails it earlier" in plan[0]["note"]


def test_log_watch_finds_the_mission_start_line_as_the_log_grows(tmp_path) -> None:
    from dpafsa.hil.companion.config import MISSION_START_LINE

    log = tmp_path / "fly.log"
    log.write_bytes(b"[t=  -0.001] companion: mission - flying\n")
    watch = MissionStartWatch(log)
    assert watch.mission_start() is None
    line = MISSION_START_LINE.format(t=9.98) + "\n"
    with open(log, "a") as f:  # the line arrives in two pieces
        f.write(line[:30])
    assert watch.mission_start() is None
    with open(log, "a") as f:
        f.write(line[30:] + "x" * 5000 + "\n")
    assert watch.mission_start() == 9.98


# ------------------------------------------------------------------ hil sim side
def test_parse_sim_command() -> None:
    assert parse_sim_command("fail 2 11.5", 4) == (2, 11.5)
    for bad, msg in (
        ("fail 2", "must look like"),
        ("drop 1 3", "must look like"),
        ("fail x 3", "must look like"),
        ("fail 4 3", "vehicle index must be in 0..3"),
        ("fail 1 -2", "T must be a vehicle time >= 0"),
        ("fail 1 nan", "T must be a vehicle time >= 0"),
    ):
        with pytest.raises(ValueError, match=msg):
            parse_sim_command(bad, 4)


def _failing_scenario(tmp_path, t_end: float, failures: str):
    path = mini_scenario(tmp_path, t_end=t_end)
    path.write_text(
        path.read_text().replace("name: hil-mini", "name: hil-mini-fail")
        + f"faults:\n  vehicle_failures: {failures}\n"
    )
    return path


@pytest.mark.network
def test_sim_says_the_scenario_failures_are_not_applied(tmp_path) -> None:
    scen = _failing_scenario(tmp_path, 5.0, "[{vehicle: 2, t_s: 1.0}]")
    args = ["sim", str(scen), "--speed", "20", "--duration", "0.5", "--quiet"]
    res = runner.invoke(app, [*args, "--base-port", str(free_base())])
    assert res.exit_code == 0, res.output
    lines = [ln for ln in res.output.splitlines() if "faults.vehicle_failures" in ln]
    assert len(lines) == 1 and "not applied" in lines[0], res.output
    res = runner.invoke(app, [*args, "--base-port", str(free_base()), "--stdin-commands"])
    assert res.exit_code == 0 and "faults.vehicle_failures" not in res.output, res.output


@pytest.mark.network
def test_fly_says_the_scenario_failures_are_not_applied(tmp_path) -> None:
    scen = _failing_scenario(tmp_path, 5.0, "[{vehicle: 2, t_s: 1.0}]")
    args = ["fly", str(scen), "--connect", f"px4://127.0.0.1:{free_base()}", "--quiet"]
    res = runner.invoke(app, [*args, "--connect-timeout", "0.3"])  # nobody answers
    assert res.exit_code != 0
    lines = [ln for ln in res.output.splitlines() if "faults.vehicle_failures" in ln]
    assert len(lines) == 1 and "not applied by the companion" in lines[0], res.output


@pytest.mark.network
def test_sim_stdin_commands_schedule_failures_on_the_vehicle_clock(tmp_path) -> None:
    scen = mini_scenario(tmp_path, t_end=5.0)
    stats = tmp_path / "sim.json"
    cmd = [sys.executable, "-m", "dpafsa.hil.cli", "sim", str(scen), "--speed", "2"]
    cmd += ["--duration", "3", "--base-port", str(free_base()), "--stdin-commands"]
    cmd += ["--spawn", "air", "--stats-out", str(stats)]
    proc = subprocess.run(
        cmd,
        input="fail 1 2.0\nbogus\nfail 1 2.5\n",
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert "must look like 'fail I T'; ignored" in proc.stderr
    doc = json.loads(stats.read_text())
    failed = [e for e in doc["events"] if e["event"] == "FAILED"]
    assert [e["vehicle"] for e in failed] == [1]  # the second one replaced the pending first
    assert failed[0]["t_s"] == pytest.approx(2.5, abs=0.015)
    assert [v["failed"] for v in doc["vehicles"]] == [False, True, False, False]


# ------------------------------------------------------------------ end to end
def _demo(cli, tmp_path, scen, *extra: str) -> tuple[dict, dict, subprocess.CompletedProcess]:
    """``dpafsa hil demo`` (run in this process by ``cli``; it starts the two processes)."""
    out = tmp_path / "run"
    proc = cli("hil", "demo", scen, "--speed", "5", "--out", out, "--no-figures", *extra)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    doc = json.loads((out / "metrics.json").read_text())
    hil = json.loads((out / "hil.json").read_text())
    return doc, hil, proc


def _sil_rerun_matches(out, doc) -> None:
    """The recorded SIL reference is `dpafsa run` of sil-scenario.yaml (deterministic)."""
    from dpafsa.experiments.runner import run_config
    from dpafsa.scenario import load_scenario

    again = run_config(load_scenario(out / "sil-scenario.yaml")).metrics.to_dict()
    for k in ("alloc_ms_median", "alloc_ms_p99"):  # wall-clock parts
        again.pop(k, None)
        doc["sil"]["metrics"].pop(k, None)
    assert again == doc["sil"]["metrics"]


#: vehicle (boot) time of the option failures of the end-to-end tests.  Mission t = 0 is
#: at about 9-10 s of vehicle time (start-up at 5x, climb); on a loaded host it comes
#: later, and a failure before the mission start is mirrored at t = 0 (both oracles hold)
T_OPT = 16.0


@pytest.mark.network
def test_demo_mirrors_option_failures_and_injects_the_scenario_failures(
    tmp_path, cli_in_process
) -> None:
    """One demo, a failure of each kind on its own vehicle (vehicle 0 flies throughout):
    ``--fail-vehicle 1@T_OPT`` (vehicle time) mirrored in the SIL reference, the
    scenario's own failure of vehicle 2 at mission time 2.0 injected into the simulator,
    and a permanent ``--drop-link 3@T_OPT``, a failure at the drop for the SIL reference."""
    scen = _failing_scenario(tmp_path, 10.0, "[{vehicle: 2, t_s: 2.0}]")
    doc, hil, proc = _demo(cli_in_process, tmp_path, scen, "--fail-vehicle", f"1@{T_OPT:g}",
                           "--drop-link", f"3@{T_OPT:g}")  # fmt: skip
    fl = hil["failures"]
    start = fl["mission_start_boot_s"]
    t_fail = max(0.0, T_OPT - start)  # mission time of the option failure and the drop
    # the simulator failed vehicle 1 at the requested vehicle time ...
    ev = {e["vehicle"]: e["t_s"] for e in hil["simulator"]["events"] if e["event"] == "FAILED"}
    assert sum(e["event"] == "FAILED" for e in hil["simulator"]["events"]) == 2
    assert sorted(ev) == [1, 2] and ev[1] == pytest.approx(T_OPT, abs=0.015)
    # ... and vehicle 2 at mission time 2.0 (vehicle time start + 2), sent on its stdin
    assert "faults.vehicle_failures (mission time) are injected" in proc.stderr
    assert fl["scenario_failures_injected"] is True
    assert fl["injected"][0]["vehicle"] == 2 and fl["injected"][0]["sent"]
    assert fl["injected"][0]["t_boot_s"] == pytest.approx(start + 2)
    assert ev[2] - start == pytest.approx(2.0, abs=0.015)
    sim_log = (tmp_path / "run" / "hil-sim.log").read_text()
    assert "stdin: vehicle 2 fails at vehicle time" in sim_log
    # the SIL reference fails the same vehicles at the same instants, in mission time: the
    # option failure, the scenario's failure as it is, the permanent drop at the drop
    assert doc["sil"]["vehicle_failures"] == [
        {"vehicle": 1, "t_s": pytest.approx(t_fail)},
        {"vehicle": 2, "t_s": 2.0},
        {"vehicle": 3, "t_s": pytest.approx(t_fail)},
    ]
    assert doc["sil"]["vehicle_failures_clock"] == "mission time [s]"
    assert fl["sources"][0]["source"].startswith("--fail-vehicle")
    assert fl["sources"][0]["note"].startswith("on time") and fl["sources"][0]["used_by_sil"]
    # the same vehicles are lost in both; the companion noticed each after it failed
    assert doc["sil"]["lost_vehicles"] == doc["hil"]["lost_vehicles"] == [1, 2, 3]
    assert fl["lost_match"] is True
    lost_t = doc["hil"]["lost"]["1"]["t_s"]
    if lost_t is None:  # lost during the takeoff (a slow host): the failure is at t = 0
        assert t_fail == 0.0
    else:
        assert t_fail <= lost_t <= t_fail + 1.5
    assert 2.0 <= doc["hil"]["lost"]["2"]["t_s"] <= 3.5
    row = {r["metric"]: r for r in doc["sil_vs_hil"]}["n_lost"]
    assert row["sil"] == row["hil"] == 3
    with np.load(tmp_path / "run" / "trajectory.npz") as z:
        alive = z["alive"]
        t = z["t"]
    assert alive[t < t_fail - 0.05, 1].all() and not alive[-1, [1, 2, 3]].any() and alive[-1, 0]
    assert "SIL reference failures (mission time): vehicle 1 at t =" in proc.stdout
    assert "Vehicle failures" in (tmp_path / "run" / "sil_vs_hil.md").read_text()
    _sil_rerun_matches(tmp_path / "run", doc)


@pytest.mark.network
def test_fly_says_the_scenario_sensing_is_not_applied(tmp_path) -> None:
    """A non-exact sensing section gets one note; the exact default none."""
    base = ["fly", "--connect-timeout", "0.3", "--quiet"]
    noisy = [*base, "paper-obstacles-noisy", "--connect", f"px4://127.0.0.1:{free_base()}"]
    res = runner.invoke(app, noisy)  # nobody answers
    assert res.exit_code != 0
    lines = [ln for ln in res.output.splitlines() if "sensing section" in ln]
    assert len(lines) == 1 and "not applied by the companion" in lines[0], res.output
    exact = [*base, "paper-obstacles", "--connect", f"px4://127.0.0.1:{free_base()}"]
    res = runner.invoke(app, exact)
    assert res.exit_code != 0 and "sensing section" not in res.output, res.output
