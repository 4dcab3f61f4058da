"""``dpafsa export`` and the ``--mcap`` / ``--live`` parts of ``dpafsa run`` (thin).

``export`` is registered in :mod:`dpafsa.cli` with ``app.command("export")(export)``;
``run`` calls :func:`write_mcap` and :func:`serve_live`. Expected failures print
one line ``error: ...`` and exit with status 2.
"""

from __future__ import annotations

from pathlib import Path

import typer

from dpafsa import console


def write_mcap(result, dest: Path) -> Path:
    """``dest/run.mcap`` of a finished ``dpafsa run`` (raises ValueError subclasses)."""
    from dpafsa.logs.record import write_result_mcap

    return write_result_mcap(result, dest)


def serve_live(result, *, port: int) -> None:
    """Replay a finished run in real time on ``ws://127.0.0.1:port`` for Foxglove."""
    from dpafsa.logs.live import LivePublisher, replay

    traj, problem = result.trajectory, result.problem
    try:
        pub = LivePublisher(
            slots=traj.slots,
            n_vehicles=traj.n_vehicles,
            obstacles=problem.obstacles,
            a_max_mps2=float(problem.dynamics.a_max_mps2),
            port=port,
        )
    except ValueError as exc:
        console.fail(f"--live-port: {str(exc).removeprefix('port: ')}")
    with pub:
        console.out.print(
            f"live view: {pub.url} (Foxglove: Open connection > Foxglove WebSocket); "
            f"replaying {float(traj.t[-1]):g} s of flight in real time, Ctrl-C stops"
        )
        sent = replay(pub, traj)
    console.out.print(f"live view: {sent} frames published")


def export(
    run_dir: Path = typer.Argument(..., help="a run folder written by dpafsa run"),
    mcap: bool = typer.Option(
        False, "--mcap", help="write RUN_DIR/run.mcap (Foxglove schemas; docs/looking-at-runs.md)"
    ),
) -> None:
    """Write a run folder in formats other tools read (--mcap: run.mcap for Foxglove)."""
    from dpafsa.logs.record import RunLogError, export_run_folder

    if not mcap:
        console.fail("export: choose a format, e.g. --mcap")
    try:
        path = export_run_folder(run_dir)
    except RunLogError as exc:
        console.fail(str(exc).splitlines()[0])
    console.out.print(f"wrote {path}")
