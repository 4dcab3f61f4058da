"""``dpafsa hil``: the vehicle simulator host, the companion and the one-machine demo.

Mounted by :mod:`dpafsa.cli` as ``dpafsa hil``; also runnable on its own as
``python -m dpafsa.hil.cli`` (which is how ``hil demo`` starts its two
processes).  Bad options, connection strings or scenarios print one line
``error: ...`` and exit with status 2.
"""

from __future__ import annotations

import signal
import sys
import threading
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Hardware-in-the-loop over MAVLink: vehicle simulator (sim), companion (fly), demo.",
)


# Options shared by `hil sim`, `hil fly` and `hil demo` (one definition each).
ScenarioArg = Annotated[
    str, typer.Argument(help="built-in scenario name or path to a scenario YAML")
]
MethodOpt = Annotated[
    str | None, typer.Option(help="dpaf-sa | hungarian-dp | static | milp (default: the file's)")
]
FieldOpt = Annotated[str | None, typer.Option(help="cotangent | classic (default: the method's)")]
ProfileOpt = Annotated[str, typer.Option(help="px4 | ardupilot: protocol rules and port layout")]
DynamicsOpt = Annotated[str, typer.Option(help="point-mass | quadrotor (RotorPy, optional extra)")]
LatencyOpt = Annotated[float, typer.Option(help="one-way latency per link [ms of vehicle time]")]
JitterOpt = Annotated[float, typer.Option(help="latency jitter, std of a half-normal [ms]")]
LossOpt = Annotated[float, typer.Option(help="probability a datagram is lost (both ways)")]
DuplicateOpt = Annotated[float, typer.Option(help="probability a datagram is delivered twice")]
ReorderOpt = Annotated[
    float, typer.Option(help="probability a datagram is delayed past later ones")
]
LinkFaultOpt = Annotated[
    list[str] | None, typer.Option(help="per-link faults, e.g. 2:loss=0.3,latency=80")
]
DropLinkOpt = Annotated[
    list[str] | None,
    typer.Option(help="link of vehicle I goes down at vehicle time T since boot: I@T or I@T:T_END"),
]
FailVehicleOpt = Annotated[
    list[str] | None,
    typer.Option(help="vehicle I fails (motors stop, EMERGENCY) at vehicle time T since boot: I@T"),
]
SigningKeyOpt = Annotated[
    Path | None, typer.Option(help="MAVLink 2 signing key file (32 bytes or 64 hex digits)")
]
SetOpt = Annotated[
    list[str] | None,
    typer.Option("--set", help="override a scenario value, e.g. --set sim.t_end_s=30"),
]
QuietOpt = Annotated[bool, typer.Option(help="no event log on stderr")]


def _fail(message: str, code: int = 2) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def _say(quiet: bool):
    def log(line: str) -> None:
        if not quiet:
            typer.echo(line, err=True)

    return log


def _first_line(exc: BaseException) -> str:
    s = str(exc).strip()
    return s.splitlines()[0] if s else type(exc).__name__


def _load(
    scenario: str,
    overrides: list[str],
    method: str | None = None,
    field: str | None = None,
    seed: int | None = None,
):
    from dpafsa.scenario import build_problem, load_scenario

    ov = list(overrides)
    for key, val in (("run.method", method), ("run.field", field), ("run.seed", seed)):
        if val is not None:
            ov.append(f"{key}={val}")
    cfg = load_scenario(scenario, overrides=ov)
    problem = build_problem(cfg, method=cfg.run.method, field=cfg.run.field)
    return cfg, problem


def _key(path: Path | None) -> bytes | None:
    if path is None:
        return None
    from dpafsa.hil.mavlink.codec import load_signing_key

    return load_signing_key(path)


def parse_sim_command(text: str, n: int) -> tuple[int, float]:
    """Parse one ``hil sim --stdin-commands`` line: ``fail I T`` (vehicle I, vehicle time T)."""
    parts = text.split()
    try:
        if len(parts) != 3 or parts[0] != "fail":
            raise ValueError
        i, t = int(parts[1]), float(parts[2])
    except ValueError:
        raise ValueError(f"command {text!r} must look like 'fail I T'") from None
    if not (0 <= i < n):
        raise ValueError(f"command {text!r}: vehicle index must be in 0..{n - 1}")
    if not (np.isfinite(t) and t >= 0):
        raise ValueError(f"command {text!r}: T must be a vehicle time >= 0 [s]")
    return i, t


def _read_commands(simulator, stream, log) -> threading.Thread:
    """Apply ``fail I T`` lines from ``stream`` to the running simulator (a daemon thread).

    The simulator's loop reads the pending failures each physics step;
    ``schedule_failure`` only sets one dictionary entry, which is atomic.
    """

    def loop() -> None:
        for raw in stream:
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            try:
                i, t = parse_sim_command(line, simulator.n)
            except ValueError as exc:
                log(f"hil sim: stdin: {exc}; ignored")
                continue
            if simulator.vehicles[i].failed:
                log(f"hil sim: stdin: vehicle {i} has already failed; {line!r} ignored")
                continue
            simulator.schedule_failure(i, t)
            log(
                f"hil sim: stdin: vehicle {i} fails at vehicle time {t:.3f} s "
                f"(now {simulator.t:.3f} s)"
            )

    th = threading.Thread(target=loop, name="hil-sim-stdin", daemon=True)
    th.start()
    return th


def _install_stop(handler) -> None:
    def on_signal(signum, frame):  # noqa: ARG001
        handler()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)


# --------------------------------------------------------------------------- sim
@app.command()
def sim(
    scenario: ScenarioArg,
    profile: ProfileOpt = "px4",
    dynamics: DynamicsOpt = "point-mass",
    speed: float = typer.Option(1.0, help="vehicle-clock seconds per wall second"),
    spawn: str = typer.Option(
        "ground", help="ground (landed, disarmed) | air (hovering at the scenario starts)"
    ),
    host: str = typer.Option("127.0.0.1", help="address to bind and send to"),
    base_port: int | None = typer.Option(
        None, help="companion base port of the layout (px4 14540, ardupilot 14550 / tcp 5760)"
    ),
    transport: str = typer.Option(
        "udp", help="udp | tcp (tcp: ArduPilot SITL's 5760+10i server ports)"
    ),
    latency_ms: LatencyOpt = 0.0,
    jitter_ms: JitterOpt = 0.0,
    loss: LossOpt = 0.0,
    duplicate: DuplicateOpt = 0.0,
    reorder: ReorderOpt = 0.0,
    link_fault: LinkFaultOpt = None,
    drop_link: DropLinkOpt = None,
    fail_vehicle: FailVehicleOpt = None,
    signing_key_file: SigningKeyOpt = None,
    seed: int = typer.Option(0, min=0, help="seed of sensor noise and fault injection"),
    duration: float | None = typer.Option(None, help="stop after this much vehicle time [s]"),
    home: str = typer.Option(
        "47.397742,8.545594,488.0", help="home LAT,LON,ALT of the scenario origin"
    ),
    local_origin: str = typer.Option(
        "spawn", help="spawn (per-vehicle local frames, like SITL) | shared"
    ),
    vel_tau: float = typer.Option(0.02, help="time constant of the simulated velocity loop [s]"),
    gps_sigma: float = typer.Option(0.5, help="GPS position noise std [m]"),
    physics_hz: float = typer.Option(100.0, help="physics rate (quadrotor: at most 100)"),
    stdin_commands: bool = typer.Option(
        False,
        help="read 'fail I T' lines on stdin while running: vehicle I fails at vehicle time T "
        "(how hil demo injects the scenario's faults.vehicle_failures)",
    ),
    stats_out: Path | None = typer.Option(None, help="write statistics (JSON) here on exit"),
    truth_out: Path | None = typer.Option(
        None, help="write ground-truth positions (npz) here on exit"
    ),
    set_: SetOpt = None,
    quiet: QuietOpt = False,
) -> None:
    """Simulate N autopilots (system ids 1..N) speaking MAVLink on the profile's ports."""
    from dpafsa.hil.autopilot.config import SimConfig
    from dpafsa.hil.autopilot.faults import fault_specs, parse_at
    from dpafsa.hil.autopilot.simulator import VehicleSimulator
    from dpafsa.hil.frames import GeoPoint

    log = _say(quiet)
    try:
        cfg, problem = _load(scenario, list(set_ or ()))
        n = problem.n_vehicles
        fail_at = {}
        for text in fail_vehicle or ():
            i, t0, t1 = parse_at(text, n, "--fail-vehicle")
            if t1 is not None:
                raise ValueError(f"--fail-vehicle {text!r}: a failure has no end time; use I@T")
            fail_at[i] = t0
        faults = fault_specs(
            n,
            latency_ms,
            jitter_ms,
            loss,
            duplicate,
            reorder,
            list(link_fault or ()),
            list(drop_link or ()),
        )
        scfg = SimConfig(
            spawn_enu=np.asarray(problem.p0),
            v_max_mps=problem.dynamics.v_max_mps,
            a_max_mps2=problem.dynamics.a_max_mps2,
            profile=profile,
            dynamics=dynamics,
            spawn=spawn,
            vel_tau_s=vel_tau,
            speed=speed,
            physics_hz=physics_hz,
            host=host,
            base_port=base_port,
            transport=transport,
            home=GeoPoint.parse(home),
            local_origin=local_origin,
            gps_sigma_m=gps_sigma,
            faults=faults if any(f.active for f in faults) else (),
            fail_at_s=fail_at,
            signing_key=_key(signing_key_file),
            duration_s=duration,
        )
        simulator = VehicleSimulator(
            scfg, rng=np.random.default_rng(np.random.SeedSequence(seed)), log=log
        )
    except (ValueError, OSError) as exc:
        _fail(_first_line(exc))
    _install_stop(simulator.stop)
    log(f"hil sim: {n} x {profile} ({dynamics}, spawn {spawn}) at {speed:g}x, scenario {cfg.name}")
    if cfg.faults.vehicle_failures and not stdin_commands:
        typer.echo(
            "hil sim: note: the scenario's faults.vehicle_failures (mission time) are not "
            "applied here (the simulator does not know when the mission starts); hil demo "
            "injects them, or use --fail-vehicle I@T (vehicle time)",
            err=True,
        )
    for line in simulator.endpoints():
        log("  " + line)
    if stdin_commands:
        _read_commands(simulator, sys.stdin, log)
    log("ready")
    try:
        stats = simulator.run()
    finally:
        simulator.close()
    if stats_out is not None:
        from dpafsa.experiments.run_folder import write_json

        write_json(stats_out, stats)
    if truth_out is not None:
        tr = simulator.truth()
        np.savez_compressed(truth_out, t=tr["t"], p=tr["p"])
    log(
        f"hil sim: stopped at vehicle time {stats['sim_time_s']:.2f} s "
        f"(achieved {stats['speed_achieved']:.2f}x)"
    )


# --------------------------------------------------------------------------- fly
class _MissionStartLog:
    """The companion's log, plus the mission-start line on stderr (even with --quiet).

    The line is :data:`dpafsa.hil.companion.config.MISSION_START_LINE`.

    The companion sets mission t = 0 (on the vehicles' aligned clock) just before it
    logs its ``mission`` event; this line carries that vehicle time, so a harness
    (``hil demo``) can schedule failures in mission time while the flight runs.
    """

    def __init__(self, log) -> None:
        from dpafsa.hil.companion.config import MISSION_START_LINE

        self.line = MISSION_START_LINE
        self.log = log
        self.comp = None
        self.done = False

    def __call__(self, line: str) -> None:
        self.log(line)
        comp = self.comp
        if self.done or comp is None or not comp.events:
            return
        t0 = comp.mission_start_boot_s
        if comp.events[-1].get("event") == "mission" and t0 is not None:
            self.done = True
            typer.echo(self.line.format(t=t0), err=True)


@app.command()
def fly(
    scenario: ScenarioArg,
    method: MethodOpt = None,
    field: FieldOpt = None,
    connect: list[str] = typer.Option(
        ["px4"],
        help="px4[://HOST:BASE] | ardupilot[...] | ardupilot-tcp[...] | udpin://H:P,...",
    ),
    rate: float | None = typer.Option(
        None, help="setpoint/control rate, 10-50 Hz (default 1/sim.dt_s, clipped)"
    ),
    sysid: int = typer.Option(250, help="the companion's MAVLink system id"),
    signing_key_file: SigningKeyOpt = None,
    telemetry_timeout: float = typer.Option(
        1.0, help="mark a vehicle lost after this telemetry age [s, vehicle time]"
    ),
    connect_timeout: float = typer.Option(30.0, help="wait this long for heartbeats [s]"),
    takeoff: str = typer.Option(
        "initial", help="initial (each vehicle to its start altitude) | formation"
    ),
    end: str = typer.Option("hold", help="hold | land after the scenario"),
    yaw: bool = typer.Option(
        False, help="send velocity + yaw (type_mask 2503) instead of velocity only (3527)"
    ),
    origin: str = typer.Option("auto", help="auto (GPS_GLOBAL_ORIGIN per vehicle) | shared"),
    home: str = typer.Option(
        "47.397742,8.545594,488.0", help="home LAT,LON,ALT of the scenario origin"
    ),
    setpoint: str = typer.Option(
        "integrated",
        help="integrated (v_ref += u dt, pulled to v_meas) | measured (v_sp = v_meas + u dt)",
    ),
    vel_tau: float = typer.Option(
        0.0, help="autopilot velocity-loop time constant to lead for [s]; 0: v_sp = v + u dt"
    ),
    t_end: float | None = typer.Option(
        None, help="mission length [s] (default: the scenario's sim.t_end_s)"
    ),
    seed: int | None = typer.Option(
        None, min=0, help="controller seed (default: the file's run.seed)"
    ),
    out_dir: Path | None = typer.Option(
        None, "--out", help="write a run folder (metrics.json, trajectory.npz, figures, hil.json)"
    ),
    result_out: Path | None = typer.Option(
        None, help="write raw flight results (flight.json, flight.npz)"
    ),
    figures: bool = typer.Option(True, help="render PNG figures into the run folder"),
    force: bool = typer.Option(
        False, help="replace an existing --out folder even if it is not a run folder"
    ),
    mcap: bool = typer.Option(
        False, "--mcap", help="write run.mcap (Foxglove) of what the companion saw into --out"
    ),
    live: bool = typer.Option(
        False, "--live", help="serve the flight live on ws://127.0.0.1:PORT (Foxglove)"
    ),
    live_port: int = typer.Option(8765, "--live-port", min=0, max=65535, help="port of --live"),
    set_: SetOpt = None,
    quiet: QuietOpt = False,
) -> None:
    """Fly a scenario as a companion computer over MAVLink (PX4 SITL ports by default)."""
    from dpafsa.hil.companion.companion import Companion
    from dpafsa.hil.companion.config import CompanionConfig
    from dpafsa.hil.frames import GeoPoint
    from dpafsa.hil.mavlink.ports import parse_connections
    from dpafsa.types import Status

    log = _say(quiet)
    # a stop (SIGINT/SIGTERM) while the scenario and the kernels load is kept and handed to
    # the companion once it exists: it then ends at its first wait, with its result written
    early_stop: list[bool] = []
    _install_stop(lambda: early_stop.append(True))
    try:
        cfg, problem = _load(scenario, list(set_ or ()), method, field, seed)
        if (
            out_dir is not None
            and out_dir.exists()
            and not force
            and not (out_dir / "metrics.json").is_file()
        ):
            raise ValueError(
                f"--out: {out_dir} exists and is not a dpafsa run folder; "
                "choose another or pass --force"
            )
        links = parse_connections(connect, problem.n_vehicles)
        hz = rate if rate is not None else float(np.clip(1.0 / problem.dt_s, 10.0, 50.0))
        ccfg = CompanionConfig(
            links=tuple(links),
            rate_hz=hz,
            sysid=sysid,
            signing_key=_key(signing_key_file),
            telemetry_timeout_s=telemetry_timeout,
            connect_timeout_s=connect_timeout,
            takeoff=takeoff,
            end=end,
            yaw=yaw,
            home=GeoPoint.parse(home),
            origin=origin,
            vel_tau_s=vel_tau,
            setpoint=setpoint,
            t_end_s=t_end,
        )
        if mcap and out_dir is None:
            raise ValueError("--mcap: needs --out (run.mcap is written into the run folder)")
        rng = np.random.default_rng(np.random.SeedSequence(cfg.run.seed))
        clog = _MissionStartLog(log)
        viewer, mcap_tmp = _flight_viewer(problem, live=live, port=live_port, mcap=mcap)
        comp = Companion(
            problem,
            ccfg,
            rng=rng,
            log=clog,
            observer=None if viewer is None else _publish_to(viewer),
        )
        clog.comp = comp
    except (ValueError, OSError) as exc:
        _fail(_first_line(exc))
    if viewer is not None and viewer.server is not None:
        log(f"live view: {viewer.url} (Foxglove: Open connection > Foxglove WebSocket)")
    if cfg.faults.vehicle_failures:
        typer.echo(
            "hil fly: note: the scenario's faults.vehicle_failures are not applied by the "
            "companion (vehicles fail on the simulator side: hil demo injects them)",
            err=True,
        )
    if not cfg.sensing.params().exact:
        typer.echo(
            "hil fly: note: the scenario's sensing section is not applied by the companion "
            "(it sees the autopilots' telemetry, noisy as the simulator's sensor options make "
            "it, and extrapolates every state by its age, as "
            "sensing.neighbour_compensation: extrapolate)",
            err=True,
        )
    _install_stop(comp.request_stop)
    if early_stop:
        comp.request_stop()
    try:
        res = comp.fly()
    finally:
        if viewer is not None:
            viewer.close()
    summary = res.summary()
    if result_out is not None:
        from dpafsa.hil.report import save_flight

        save_flight(
            res,
            result_out,
            extra={"scenario": cfg.name, "method": cfg.run.method, "rate_hz": ccfg.rate_hz},
        )
    if out_dir is not None and res.trajectory is not None:
        from dpafsa.hil.report import write_hil_run_folder

        write_hil_run_folder(
            out_dir,
            cfg=cfg,
            problem=problem,
            flight=summary,
            trajectory=res.trajectory,
            alloc_times_s=res.alloc_times_s,
            cycle_time_s=res.cycle_time_s,
            figures=figures,
            overwrite=True,
        )
        if mcap_tmp is not None:
            import shutil

            shutil.move(str(mcap_tmp / "run.mcap"), str(out_dir / "run.mcap"))
            shutil.rmtree(mcap_tmp, ignore_errors=True)
        log(f"run folder: {out_dir}")
    ct = summary
    typer.echo(f"hil fly: {res.status}: {res.message}")
    if ct["n_cycles"]:
        typer.echo(
            f"  cycle time median {ct['cycle_ms_median']:.2f} ms, p99 {ct['cycle_ms_p99']:.2f} ms "
            f"over {ct['n_cycles']} cycles at {ccfg.rate_hz:g} Hz"
        )
    if res.status != Status.OK:
        raise typer.Exit(1)


def _flight_viewer(problem, *, live: bool, port: int, mcap: bool):
    """The flight's LivePublisher (a server with ``live``, a recording with ``mcap``) or None.

    The recording goes to a temporary folder and moves into the run folder once
    that is written (the folder is replaced as a whole).
    """
    if not (live or mcap):
        return None, None
    import tempfile

    from dpafsa.logs.live import LivePublisher

    mcap_tmp = Path(tempfile.mkdtemp(prefix="dpafsa-hil-mcap-")) if mcap else None
    try:
        viewer = LivePublisher(
            slots=problem.all_slots,
            n_vehicles=problem.n_vehicles,
            obstacles=problem.obstacles,
            a_max_mps2=float(problem.dynamics.a_max_mps2),
            port=port if live else None,
            mcap_path=None if mcap_tmp is None else mcap_tmp / "run.mcap",
            metadata={"dpafsa.run": {"source": "hil fly", "scenario": problem.name or ""}},
            max_rate_hz=None,  # the companion publishes once per control cycle
        )
    except ValueError as exc:
        raise ValueError(f"--live-port: {str(exc).removeprefix('port: ')}") from None
    return viewer, mcap_tmp


def _publish_to(viewer):
    """The companion's per-cycle observer: one frame of what it saw and sent."""

    def observe(t, p, v, slot_of, leader_p, alive, u):
        viewer.publish_frame(t, p, v, slot_of, leader_p, alive=alive, u=u)

    return observe


# --------------------------------------------------------------------------- demo
@app.command()
def demo(
    scenario: ScenarioArg,
    method: MethodOpt = None,
    field: FieldOpt = None,
    profile: ProfileOpt = "px4",
    dynamics: DynamicsOpt = "point-mass",
    speed: float = typer.Option(5.0, help="simulator speed-up (vehicle seconds per wall second)"),
    spawn: str = typer.Option(
        "auto", help="auto | ground | air (auto: ground unless two starts share a ground point)"
    ),
    rate: float | None = typer.Option(None, help="companion rate, 10-50 Hz"),
    t_end: float | None = typer.Option(None, help="mission length [s] (default: the scenario's)"),
    latency_ms: LatencyOpt = 0.0,
    jitter_ms: JitterOpt = 0.0,
    loss: LossOpt = 0.0,
    duplicate: DuplicateOpt = 0.0,
    reorder: ReorderOpt = 0.0,
    link_fault: LinkFaultOpt = None,
    drop_link: DropLinkOpt = None,
    fail_vehicle: FailVehicleOpt = None,
    signing_key_file: SigningKeyOpt = None,
    seed: int | None = typer.Option(None, min=0, help="seed (default: the file's run.seed)"),
    out_dir: Path | None = typer.Option(
        None, "--out", help="run folder (default runs/<scenario>-<method>-hil-s<seed>)"
    ),
    figures: bool = typer.Option(True, help="render PNG figures"),
    sil: bool = typer.Option(
        True, help="also run the scenario through `dpafsa run` (SIL) and compare"
    ),
    force: bool = typer.Option(
        False, help="replace an existing folder even if it is not a run folder"
    ),
    set_: SetOpt = None,
    quiet: QuietOpt = False,
) -> None:
    """Start `hil sim` and `hil fly` on 127.0.0.1, fly, stop both, write a run folder.

    Fault times (--fail-vehicle, --drop-link) are vehicle time since boot.
    The scenario's faults.vehicle_failures are injected at mission time.
    The SIL reference fails the vehicles the HIL flight lost, at the same mission times.
    """
    from dpafsa.hil.demo import DemoOptions, run_demo

    log = _say(quiet)
    try:
        opts = DemoOptions(
            scenario=scenario,
            method=method,
            field=field,
            profile=profile,
            dynamics=dynamics,
            speed=speed,
            spawn=spawn,
            rate_hz=rate,
            t_end_s=t_end,
            latency_ms=latency_ms,
            jitter_ms=jitter_ms,
            loss=loss,
            duplicate=duplicate,
            reorder=reorder,
            link_fault=tuple(link_fault or ()),
            drop_link=tuple(drop_link or ()),
            fail_vehicle=tuple(fail_vehicle or ()),
            signing_key_file=signing_key_file,
            seed=seed,
            out_dir=out_dir,
            figures=figures,
            sil=sil,
            force=force,
            overrides=tuple(set_ or ()),
        )
        res = run_demo(opts, log=log)
    except (ValueError, OSError) as exc:
        _fail(_first_line(exc))
    typer.echo(res.report)
    if not res.ok:
        raise typer.Exit(1)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
