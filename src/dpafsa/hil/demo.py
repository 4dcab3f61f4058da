"""``hil demo``: simulator and companion as two OS processes on 127.0.0.1, then a run folder.

The two sides share nothing but MAVLink over loopback UDP/TCP: the
simulator (``python -m dpafsa.hil.cli sim``) and the companion
(``python -m dpafsa.hil.cli fly``) are started as separate processes, the
companion writes its flight files, the simulator its statistics on SIGINT,
and this process assembles the run folder (``metrics.json``,
``trajectory.npz``, figures, ``hil.json``) with a SIL-versus-HIL table from
the same scenario run through ``dpafsa run``'s code path.

Vehicle failures are compared like with like (:mod:`dpafsa.hil.failure_mirror`):
the scenario's own ``faults.vehicle_failures`` are in mission time, which the
simulator cannot know; this process injects them: it watches the companion's
log for the mission-start line (which carries the vehicle boot time of mission
t = 0) and writes ``fail I T_BOOT`` to the simulator's stdin (``hil sim
--stdin-commands``), which schedules the failure on its own clock
(:meth:`VehicleSimulator.schedule_failure`).  After the flight the SIL
reference runs with the failures the HIL vehicles actually experienced
(:func:`~dpafsa.hil.failure_mirror.mirror_failures`).  The loopback ports come
from :func:`~dpafsa.hil.mavlink.ports.free_base_port`, the printed summary from
:func:`~dpafsa.hil.report.demo_summary_lines`.
"""

from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dpafsa.hil.autopilot.faults import fault_specs
from dpafsa.hil.companion.config import MISSION_START_LINE
from dpafsa.hil.failure_mirror import (
    FailureSource,
    mirror_failures,
    option_failures,
    plan_injection,
)
from dpafsa.hil.mavlink.ports import free_base_port


@dataclass(frozen=True)
class DemoOptions:
    """Options of :func:`run_demo` (see ``dpafsa hil demo --help``)."""

    scenario: str
    method: str | None = None
    field: str | None = None
    profile: str = "px4"
    dynamics: str = "point-mass"
    speed: float = 5.0
    spawn: str = "auto"
    rate_hz: float | None = None
    t_end_s: float | None = None
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    link_fault: tuple[str, ...] = ()
    drop_link: tuple[str, ...] = ()
    fail_vehicle: tuple[str, ...] = ()
    signing_key_file: Path | None = None
    seed: int | None = None
    out_dir: Path | None = None
    figures: bool = True
    sil: bool = True
    force: bool = False
    overrides: tuple[str, ...] = ()
    timeout_s: float | None = None
    telemetry_timeout_s: float | None = None
    extra_sim_args: tuple[str, ...] = ()
    extra_fly_args: tuple[str, ...] = ()


@dataclass(frozen=True)
class DemoResult:
    """ok: the flight succeeded and the folder was written; report: printable text."""

    ok: bool
    out_dir: Path | None
    report: str
    flight: dict[str, Any] = field(default_factory=dict)
    sim_stats: dict[str, Any] | None = None
    metrics: dict[str, Any] | None = None
    table: list[dict[str, Any]] | None = None


def _spawn_mode(requested: str, p0: np.ndarray) -> str:
    if requested != "auto":
        return requested
    xy = np.asarray(p0)[:, :2]
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    d[np.diag_indices(len(xy))] = np.inf
    return "ground" if len(xy) < 2 or d.min() >= 1.0 else "air"


def _tail(path: Path, n: int = 15) -> str:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    return "\n".join(lines[-n:])


def _stop(proc: subprocess.Popen, grace_s: float = 15.0) -> None:
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5.0)


class MissionStartWatch:
    """Reads a growing log file and finds the companion's mission-start line."""

    def __init__(self, path: Path) -> None:
        head, _, tail = MISSION_START_LINE.partition("{t:.6f}")
        self.pattern = re.compile(
            re.escape(head).encode() + rb"([0-9.eE+-]+)" + re.escape(tail).encode()
        )
        self.path = path
        self.pos = 0
        self.buf = b""

    def mission_start(self) -> float | None:
        try:
            with open(self.path, "rb") as f:
                f.seek(self.pos)
                chunk = f.read()
        except OSError:
            return None
        self.pos += len(chunk)
        data = self.buf + chunk
        m = self.pattern.search(data)
        self.buf = data[-4096:]  # a line cut by this read is completed by the next one
        return float(m.group(1)) if m else None


def _inject(proc: subprocess.Popen, lines: list[str], log) -> bool:
    try:
        proc.stdin.write("".join(f"{ln}\n" for ln in lines).encode())
        proc.stdin.flush()
        return True
    except (OSError, ValueError) as exc:
        log(f"hil demo: could not inject failures into the simulator: {exc}")
        return False


def _sim_fault_args(opts: DemoOptions) -> list[str]:
    """The ``hil sim`` fault options of ``opts`` as command-line arguments."""
    fault_args: list[str] = []
    for name, val in (
        ("--latency-ms", opts.latency_ms),
        ("--jitter-ms", opts.jitter_ms),
        ("--loss", opts.loss),
        ("--duplicate", opts.duplicate),
        ("--reorder", opts.reorder),
    ):
        if val:
            fault_args += [name, repr(float(val))]
    for name, vals in (
        ("--link-fault", opts.link_fault),
        ("--drop-link", opts.drop_link),
        ("--fail-vehicle", opts.fail_vehicle),
    ):
        for v in vals:
            fault_args += [name, v]
    return fault_args


def _run_sil(cfg, sil_failures: list[tuple[int, float]], log) -> tuple[dict, list[int], str]:
    """The SIL reference: ``dpafsa run`` of ``cfg`` with exactly ``sil_failures`` (mission time).

    Returns its metrics document, the vehicles it lost and its resolved scenario YAML.
    """
    from dpafsa.experiments.runner import run_config
    from dpafsa.scenario import dump_scenario
    from dpafsa.scenario.schema import FailureConfig, FaultsConfig

    sil_cfg = cfg.model_copy(
        update={
            "faults": FaultsConfig(
                vehicle_failures=[FailureConfig(vehicle=i, t_s=t) for i, t in sil_failures]
            )
        }
    )
    desc = ", ".join(f"vehicle {i} at t = {t:.3f} s" for i, t in sil_failures) or "none"
    log(
        "hil demo: running the SIL reference (dpafsa run) with the failures the HIL "
        f"vehicles experienced (mission time): {desc}"
    )
    outcome = run_config(sil_cfg)
    lost = sorted(int(i) for i in np.flatnonzero(~np.asarray(outcome.result.trajectory.alive)[-1]))
    return outcome.metrics_document(), lost, dump_scenario(sil_cfg)


def run_demo(opts: DemoOptions, *, log=None) -> DemoResult:
    """Fly ``opts.scenario`` through MAVLink on loopback and write the run folder."""
    from dpafsa.scenario import build_problem, load_scenario

    log = log or (lambda s: None)
    overrides = list(opts.overrides)
    for key, val in (
        ("run.method", opts.method),
        ("run.field", opts.field),
        ("run.seed", opts.seed),
        ("sim.t_end_s", opts.t_end_s),
    ):
        if val is not None:
            overrides.append(f"{key}={val}")
    cfg = load_scenario(opts.scenario, overrides=overrides)
    problem = build_problem(cfg, method=cfg.run.method, field=cfg.run.field)
    n = problem.n_vehicles
    spawn = _spawn_mode(opts.spawn, problem.p0)
    opt_sources = option_failures(n, opts.fail_vehicle, opts.drop_link, opts.link_fault)
    fault_specs(  # the simulator's own checks, before any process starts
        n,
        opts.latency_ms,
        opts.jitter_ms,
        opts.loss,
        opts.duplicate,
        opts.reorder,
        list(opts.link_fault),
        list(opts.drop_link),
    )
    scen_failures = [(f.vehicle, float(f.t_s)) for f in cfg.faults.vehicle_failures]
    if spawn not in ("ground", "air"):
        raise ValueError(f"--spawn must be auto, ground or air, got {opts.spawn!r}")
    if opts.profile not in ("px4", "ardupilot"):
        raise ValueError(f"--profile must be px4 or ardupilot, got {opts.profile!r}")
    if not (0.05 <= opts.speed <= 100):
        raise ValueError(f"--speed must be in [0.05, 100], got {opts.speed}")
    dest = (
        opts.out_dir
        or Path("runs") / f"{cfg.name}-{cfg.run.method}-hil-{opts.profile}-s{cfg.run.seed}"
    )
    if dest.exists() and not opts.force and not (dest / "metrics.json").is_file():
        raise ValueError(
            f"--out: {dest} exists and is not a dpafsa run folder; choose another or pass --force"
        )
    base = free_base_port(opts.profile, n)
    layout = opts.profile
    tmp = Path(tempfile.mkdtemp(prefix="dpafsa-hil-"))
    scen_args = [opts.scenario] + [a for o in overrides for a in ("--set", o)]
    key_args = ["--signing-key-file", str(opts.signing_key_file)] if opts.signing_key_file else []
    fault_args = _sim_fault_args(opts)
    py = [sys.executable, "-m", "dpafsa.hil.cli"]
    sim_cmd = py + [
        "sim",
        *scen_args,
        "--profile",
        opts.profile,
        "--dynamics",
        opts.dynamics,
        "--speed",
        repr(float(opts.speed)),
        "--spawn",
        spawn,
        "--host",
        "127.0.0.1",
        "--base-port",
        str(base),
        "--stats-out",
        str(tmp / "sim.json"),
        "--seed",
        str(cfg.run.seed),
        *fault_args,
        *key_args,
        *(["--stdin-commands"] if scen_failures else []),
        *opts.extra_sim_args,
    ]
    fly_cmd = py + [
        "fly",
        *scen_args,
        "--connect",
        f"{layout}://127.0.0.1:{base}",
        "--result-out",
        str(tmp / "flight"),
        *key_args,
        *opts.extra_fly_args,
    ]
    if opts.rate_hz is not None:
        fly_cmd += ["--rate", repr(float(opts.rate_hz))]
    if opts.telemetry_timeout_s is not None:
        fly_cmd += ["--telemetry-timeout", repr(float(opts.telemetry_timeout_s))]
    # wall-clock budget: takeoff + mission in vehicle time, scaled by the speed-up, with margin
    climb = min(problem.dynamics.v_max_mps, 5.0)
    vehicle_s = problem.t_end_s + float(np.max(problem.p0[:, 2])) / min(climb, 2.5) + 20.0
    timeout = opts.timeout_s or (vehicle_s / opts.speed * 3.0 + 60.0)
    log(
        f"hil demo: {cfg.name} / {cfg.run.method}, {n} x {opts.profile} "
        f"({opts.dynamics}, spawn {spawn}) "
        f"at {opts.speed:g}x on 127.0.0.1:{base}"
    )
    if scen_failures:
        log(
            "hil demo: the scenario's faults.vehicle_failures (mission time) are injected "
            "into the simulator at mission start + t_s: "
            + ", ".join(f"vehicle {i} at t = {t:g} s" for i, t in scen_failures)
        )
    sim_log, fly_log = tmp / "sim.log", tmp / "fly.log"
    watch = MissionStartWatch(fly_log)
    injected: list[dict[str, Any]] = []
    start_seen: float | None = None
    t0 = time.monotonic()
    with open(sim_log, "wb") as sl, open(fly_log, "wb") as fl:
        sim_p = subprocess.Popen(
            sim_cmd,
            stdout=sl,
            stderr=subprocess.STDOUT,
            stdin=subprocess.PIPE if scen_failures else subprocess.DEVNULL,
        )
        fly_p = None
        try:
            fly_p = subprocess.Popen(
                fly_cmd, stdout=fl, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
            )
            while True:
                fly_rc = fly_p.poll()
                if scen_failures and start_seen is None:
                    start_seen = watch.mission_start()
                    if start_seen is not None:
                        injected = plan_injection(scen_failures, opt_sources, start_seen)
                        todo = [r for r in injected if r["sent"]]
                        ok = _inject(
                            sim_p,
                            [f"fail {r['vehicle']} {r['t_boot_s']!r}" for r in todo],
                            log,
                        )
                        wall_s = time.monotonic() - t0
                        for r in todo:
                            r["sent"] = ok
                            r["sent_wall_s"] = round(wall_s, 3)
                if fly_rc is not None:
                    break
                if sim_p.poll() is not None:  # the simulator died: nothing left to fly
                    _stop(fly_p, 20.0)
                    fly_rc = fly_p.returncode
                    log(
                        f"hil demo: the simulator exited (status {sim_p.returncode}) while the "
                        "companion was flying; stopped the companion"
                    )
                    break
                if time.monotonic() - t0 > timeout:
                    _stop(fly_p, 20.0)
                    fly_rc = fly_p.returncode
                    log(
                        f"hil demo: the companion did not finish within {timeout:.0f} s; stopped it"
                    )
                    break
                time.sleep(0.01 if scen_failures and start_seen is None else 0.05)
        finally:
            if fly_p is not None and fly_p.poll() is None:
                fly_p.kill()
            if sim_p.stdin is not None:
                try:
                    sim_p.stdin.close()
                except OSError:
                    pass
            _stop(sim_p)
    wall = time.monotonic() - t0
    flight_dir = tmp / "flight"
    sim_stats = None
    if (tmp / "sim.json").is_file():
        sim_stats = json.loads((tmp / "sim.json").read_text())
    if not (flight_dir / "flight.json").is_file():
        report = (
            f"hil demo: the companion wrote no result (exit {fly_rc}).\n--- companion log ---\n"
            f"{_tail(fly_log)}\n--- simulator log ---\n{_tail(sim_log)}"
        )
        return DemoResult(False, None, report, sim_stats=sim_stats)
    from dpafsa.hil.report import demo_summary_lines, load_flight, write_hil_run_folder

    flight, traj, alloc, cycle = load_flight(flight_dir)
    if traj is None:
        report = (
            f"hil demo: flight failed: {flight.get('message')}\n"
            f"--- companion log ---\n{_tail(fly_log)}"
            f"\n--- simulator log ---\n{_tail(sim_log)}"
        )
        shutil.copy(fly_log, tmp / "fly-failed.log")
        return DemoResult(False, None, report, flight=flight, sim_stats=sim_stats)
    start = flight.get("mission_start_boot_s")
    start = float(start) if start is not None else 0.0
    if scen_failures and start_seen is None:
        log(
            "hil demo: warning: the companion's mission-start line was not seen, so the "
            "scenario's faults.vehicle_failures were not injected; the SIL reference drops them"
        )
    sources = opt_sources + [
        FailureSource(
            f"scenario faults.vehicle_failures (vehicle {i}, t_s {t:g})",
            "failure",
            i,
            start + t,
        )
        for i, t in scen_failures
        if any(r["vehicle"] == i and r["sent"] for r in injected)
    ]
    records, sil_failures = mirror_failures(
        sources,
        mission_start_boot_s=start,
        t_end_s=float(problem.t_end_s),
        sim_stats=sim_stats,
        hil_lost=flight.get("lost", {}),
    )
    hil_lost = sorted(int(i) for i in np.flatnonzero(~np.asarray(traj.alive)[-1]))
    failures: dict[str, Any] = {
        "clock": (
            "t_s: mission time [s] (t = 0 at mission start); *_boot_s: vehicle time since "
            "boot [s], the simulator's clock and that of --fail-vehicle / --drop-link"
        ),
        "mission_start_boot_s": flight.get("mission_start_boot_s"),
        "scenario_vehicle_failures": [{"vehicle": i, "t_s": t} for i, t in scen_failures],
        "scenario_failures_injected": bool(scen_failures) and start_seen is not None,
        "injected": injected,
        "sources": records,
        "sil_vehicle_failures": [{"vehicle": i, "t_s": t} for i, t in sil_failures],
        "hil_lost_vehicles": hil_lost,
        "hil_lost": flight.get("lost", {}),
    }
    sil_doc, sil_lost, sil_yaml = None, None, None
    if opts.sil:
        sil_doc, sil_lost, sil_yaml = _run_sil(cfg, sil_failures, log)
        failures["sil_lost_vehicles"] = sil_lost
        failures["lost_match"] = sil_lost == hil_lost
    flight["demo"] = {
        "wall_time_s": wall,
        "base_port": base,
        "spawn": spawn,
        "speed": opts.speed,
        "profile": opts.profile,
        "dynamics": opts.dynamics,
        "sim_cmd": sim_cmd[3:],
        "fly_cmd": fly_cmd[3:],
    }
    out, doc = write_hil_run_folder(
        dest,
        cfg=cfg,
        problem=problem,
        flight=flight,
        trajectory=traj,
        alloc_times_s=alloc,
        cycle_time_s=cycle,
        sim_stats=sim_stats,
        sil_doc=sil_doc,
        sil_lost=sil_lost,
        failures=failures,
        figures=opts.figures,
        overwrite=True,
        extra_files={
            **{f"hil-{name}": tmp / name for name in ("sim.log", "fly.log")},
            **({"sil-scenario.yaml": sil_yaml} if sil_yaml is not None else {}),
        },
    )
    shutil.rmtree(tmp, ignore_errors=True)
    ok = flight.get("status") == "ok"
    lines = demo_summary_lines(cfg.name, flight, doc, sim_stats, failures, out)
    return DemoResult(
        ok,
        out,
        "\n".join(lines),
        flight=flight,
        sim_stats=sim_stats,
        metrics=doc,
        table=doc.get("sil_vs_hil"),
    )
