"""``hil demo``: simulator and companion as two OS processes on 127.0.0.1, then a run folder.

The two sides share nothing but MAVLink over loopback UDP/TCP: the
simulator (``python -m dpafsa.hil.cli sim``) and the companion
(``python -m dpafsa.hil.cli fly``) are started as separate processes, the
companion writes its flight files, the simulator its statistics on SIGINT,
and this process assembles the run folder (``metrics.json``,
``trajectory.npz``, figures, ``hil.json``) with a SIL-versus-HIL table from
the same scenario run through ``dpafsa run``'s code path.
"""

from __future__ import annotations

import json
import random
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dpafsa.hil.links import PX4_AUTOPILOT_PORT_OFFSET, layout_links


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


def _ports_free(ports: list[int], kind: str, host: str = "127.0.0.1") -> bool:
    socks = []
    try:
        for p in ports:
            s = socket.socket(
                socket.AF_INET, socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM
            )
            socks.append(s)
            s.bind((host, p))
        return True
    except OSError:
        return False
    finally:
        for s in socks:
            s.close()


def free_base_port(
    profile: str, n: int, *, transport: str = "udp", rng: random.Random | None = None
) -> int:
    """A companion base port whose whole layout is free on 127.0.0.1 (probed, then released)."""
    layout = "px4" if profile == "px4" else ("ardupilot" if transport == "udp" else "ardupilot-tcp")
    r = rng or random.Random()
    for _ in range(200):
        base = r.randrange(20000, 60000 - 10 * n - PX4_AUTOPILOT_PORT_OFFSET)
        ports = [s.port for s in layout_links(layout, n, base_port=base)]
        if layout == "px4":
            ports += [p + PX4_AUTOPILOT_PORT_OFFSET for p in ports]
        if _ports_free(ports, "tcp" if layout == "ardupilot-tcp" else "udp"):
            return base
    raise ValueError("no free block of loopback ports found for the demo")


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
    sim_log, fly_log = tmp / "sim.log", tmp / "fly.log"
    t0 = time.monotonic()
    with open(sim_log, "wb") as sl, open(fly_log, "wb") as fl:
        sim_p = subprocess.Popen(
            sim_cmd, stdout=sl, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
        )
        fly_p = None
        try:
            fly_p = subprocess.Popen(
                fly_cmd, stdout=fl, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
            )
            try:
                fly_rc = fly_p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                _stop(fly_p, 20.0)
                fly_rc = fly_p.returncode
                log(f"hil demo: the companion did not finish within {timeout:.0f} s; stopped it")
        finally:
            if fly_p is not None and fly_p.poll() is None:
                fly_p.kill()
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
    from dpafsa.hil.report import load_flight, table_markdown, write_hil_run_folder

    flight, traj, alloc, cycle = load_flight(flight_dir)
    if traj is None:
        report = (
            f"hil demo: flight failed: {flight.get('message')}\n"
            f"--- companion log ---\n{_tail(fly_log)}"
            f"\n--- simulator log ---\n{_tail(sim_log)}"
        )
        shutil.copy(fly_log, tmp / "fly-failed.log")
        return DemoResult(False, None, report, flight=flight, sim_stats=sim_stats)
    sil_doc = None
    if opts.sil:
        from dpafsa.experiments.runner import run_config

        log("hil demo: running the SIL reference (dpafsa run)")
        sil_doc = run_config(cfg).metrics_document()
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
        figures=opts.figures,
        overwrite=True,
        extra_files={f"hil-{name}": tmp / name for name in ("sim.log", "fly.log")},
    )
    shutil.rmtree(tmp, ignore_errors=True)
    ok = flight.get("status") == "ok"
    lines = [f"hil demo: {flight.get('status')}: {flight.get('message')}"]
    if flight.get("mission_start_boot_s") is not None:
        lines.append(
            f"  mission t = 0 at vehicle time {flight['mission_start_boot_s']:.2f} s since boot "
            "(the clock of --drop-link / --fail-vehicle)"
        )
    tm = doc["timing"]
    if tm.get("cycle_ms_median") is not None:
        lines.append(
            f"  companion cycle time: median {tm['cycle_ms_median']:.2f} ms, "
            f"p99 {tm['cycle_ms_p99']:.2f} ms "
            f"({tm['n_cycles']} cycles)"
        )
    if sim_stats:
        lines.append(
            f"  simulator: {sim_stats['sim_time_s']:.1f} s vehicle time at "
            f"{sim_stats['speed_achieved']:.2f}x (requested {sim_stats['speed_requested']:g}x)"
        )
    loss = [
        ln.get("loss_fraction")
        for ln in flight.get("links", [])
        if ln.get("loss_fraction") is not None
    ]
    if loss:
        lines.append(
            f"  telemetry loss seen by the companion: mean {100 * float(np.mean(loss)):.1f} %"
        )
    if doc.get("sil_vs_hil"):
        lines.append(table_markdown(doc["sil_vs_hil"], f"{cfg.name}: SIL vs HIL").rstrip())
    lines.append(f"run folder: {out}")
    return DemoResult(
        ok,
        out,
        "\n".join(lines),
        flight=flight,
        sim_stats=sim_stats,
        metrics=doc,
        table=doc.get("sil_vs_hil"),
    )
