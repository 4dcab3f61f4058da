"""``dpafsa hil``: one-line errors with exit status 2; ``hil demo`` end to end (two processes).

The demo command itself runs in this process (``cli_in_process``): its simulator and
companion are the two processes it starts.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from test_hil_helpers import mini_scenario
from typer.testing import CliRunner

from dpafsa.hil.cli import app

runner = CliRunner()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["fly", "paper-open", "--connect", "bogus"], "bad connection string 'bogus'"),
        (
            ["fly", "paper-open", "--connect", "udpin://127.0.0.1:1"],
            "1 connection strings given for 8 vehicles",
        ),
        (["fly", "paper-open", "--rate", "200"], "--rate must be in [10, 50] Hz"),
        (["fly", "no-such-scenario"], "unknown built-in scenario"),
        (["sim", "paper-open", "--profile", "inav"], "--profile must be px4 or ardupilot"),
        (["sim", "paper-open", "--loss", "2"], "--loss: must be a probability"),
        (["sim", "paper-open", "--link-fault", "9:loss=0.1"], "vehicle index must be in 0..7"),
        (["sim", "paper-open", "--drop-link", "1@x"], "must look like 'I@T'"),
        (["sim", "paper-obstacles"], "would spawn on the same ground point"),
        (["sim", "paper-open", "--signing-key-file", "/nonexistent/key"], "cannot be read"),
        (["sim", "paper-open", "--dynamics", "jet"], "unknown dynamics"),
        (["sim", "paper-open", "--home", "1,2"], "LAT,LON,ALT"),
        (["demo", "paper-open", "--speed", "0"], "--speed must be in"),
        # fault options are checked before any process starts (not a 30 s heartbeat wait)
        (["demo", "paper-open", "--loss", "2"], "--loss: must be a probability in [0, 1]"),
        (["demo", "paper-open", "--latency-ms", "nan"], "--latency-ms: must be in"),
        (["demo", "paper-open", "--drop-link", "1@x"], "must look like 'I@T'"),
    ],
)
def test_bad_input_is_one_line_exit_2(args, message) -> None:
    res = runner.invoke(app, [*args, "--quiet"])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], res.output
    assert "Traceback" not in res.output


def test_px4_demo_with_too_many_vehicles_names_the_limit_and_the_way_out() -> None:
    """64 vehicles do not fit the PX4 port layout: one line, before any process starts."""
    args = ["demo", "large-swarm", "--set", "vehicles.initial_grid.n=64", "--profile", "px4"]
    res = runner.invoke(app, [*args, "--quiet"])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), res.output
    assert "at most 40 vehicles per host" in lines[0] and "--profile ardupilot" in lines[0]
    assert "no free block" not in res.output


def test_mounted_under_dpafsa_hil() -> None:
    from dpafsa.cli import app as main_app

    res = runner.invoke(main_app, ["hil", "--help"])
    assert res.exit_code == 0
    for cmd in ("sim", "fly", "demo"):
        assert cmd in res.output


@pytest.mark.network
def test_demo_end_to_end_run_folder(tmp_path, cli_in_process) -> None:
    scen = mini_scenario(tmp_path, t_end=4.0)
    out = tmp_path / "run"
    args = ["demo", scen, "--speed", "5", "--out", out, "--latency-ms", "20", "--loss", "0.02"]
    proc = cli_in_process("hil", *args)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "SIL vs HIL" in proc.stdout and "run folder:" in proc.stdout
    for name in (
        "metrics.json",
        "trajectory.npz",
        "scenario.yaml",
        "hil.json",
        "sil_vs_hil.md",
        "hil-sim.log",
        "hil-fly.log",
    ):
        assert (out / name).is_file(), name
    assert list((out / "figures").glob("*.png"))
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["mode"] == "hil" and doc["sim_status"] == "ok"
    assert {r["metric"] for r in doc["sil_vs_hil"]} >= {"f_rmse_m", "d_min_m", "t_conv_s"}
    assert doc["sil"]["metrics"]["n_uav"] == doc["metrics"]["n_uav"] == 4
    hil = json.loads((out / "hil.json").read_text())
    assert hil["simulator"]["profile"] == "px4" and len(hil["links"]) == 4
    assert hil["simulator"]["speed_requested"] == 5.0
    assert all(v["counters"]["fault_dropped"] > 0 for v in hil["simulator"]["vehicles"])
    with np.load(out / "trajectory.npz") as z:
        assert z["p"].shape[1:] == (4, 3) and np.all(np.isfinite(z["p"]))
        assert z["t"][-1] >= 3.9


@pytest.mark.network
def _free_tcp_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _LiveClient(threading.Thread):
    """Connects (retrying) to a Foxglove WebSocket server, subscribes to /tf, counts messages."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.url = f"ws://127.0.0.1:{port}"
        self.stop = threading.Event()
        self.channels: list[str] = []
        self.n_tf = 0

    def run(self) -> None:
        from websockets.sync.client import connect

        while not self.stop.is_set():
            try:
                ws = connect(self.url, subprotocols=["foxglove.sdk.v1"], open_timeout=1)
            except OSError:
                time.sleep(0.05)
                continue
            with ws:
                ws.recv(timeout=10)  # serverInfo
                adv = json.loads(ws.recv(timeout=10))
                self.channels = [c["topic"] for c in adv["channels"]]
                tf = next(c["id"] for c in adv["channels"] if c["topic"] == "/tf")
                ws.send(
                    json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": tf}]})
                )
                while not self.stop.is_set():
                    try:
                        msg = ws.recv(timeout=0.1)
                    except TimeoutError:
                        continue
                    except Exception:  # the server closed at the end of the flight
                        return
                    self.n_tf += isinstance(msg, bytes) and msg[0] == 0x01
            return


def test_sim_and_fly_processes_ardupilot_udp_run_folder(tmp_path, cli_in_process) -> None:
    """`hil sim --profile ardupilot` and `hil fly --connect ardupilot://...` as two processes
    (the simulator a new one, the companion this one).

    The companion also serves the flight live (`--live`: a WebSocket client on
    loopback receives /tf frames while it flies) and records what it saw
    (`--mcap`: run.mcap holds one /tf message per recorded cycle, at the
    positions of trajectory.npz).
    """
    import signal

    from mcap.reader import make_reader
    from test_hil_helpers import free_base

    scen = mini_scenario(tmp_path, t_end=2.0)
    base = free_base("ardupilot", 4)
    live_port = _free_tcp_port()
    client = _LiveClient(live_port)
    client.start()
    py = [sys.executable, "-m", "dpafsa.hil.cli"]
    sim = subprocess.Popen(
        [
            *py,
            "sim",
            str(scen),
            "--profile",
            "ardupilot",
            "--speed",
            "5",
            "--base-port",
            str(base),
            "--stats-out",
            str(tmp_path / "sim.json"),
            "--quiet",
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        fly = cli_in_process(
            "hil",
            "fly",
            str(scen),
            "--connect",
            f"ardupilot://127.0.0.1:{base}",
            "--out",
            str(tmp_path / "run"),
            "--no-figures",
            "--end",
            "land",
            "--mcap",
            "--live",
            "--live-port",
            str(live_port),
            "--quiet",
        )
    finally:
        sim.send_signal(signal.SIGINT)
        sim_out, _ = sim.communicate(timeout=20)
        client.stop.set()
        client.join(5)
    assert fly.returncode == 0, fly.stdout + fly.stderr
    assert "/tf" in client.channels and client.n_tf > 0, (client.channels, client.n_tf)
    traj = np.load(tmp_path / "run" / "trajectory.npz")
    with open(tmp_path / "run" / "run.mcap", "rb") as f:
        reader = make_reader(f)
        n_tf = sum(1 for _, ch, _ in reader.iter_messages(topics=["/tf"]))
    assert n_tf == len(traj["t"])
    assert "hil fly: ok" in fly.stdout and "cycle time median" in fly.stdout
    assert sim.returncode == 0, sim_out
    doc = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert doc["mode"] == "hil" and doc["hil"]["autopilot"] == "ardupilot"
    stats = json.loads((tmp_path / "sim.json").read_text())
    assert stats["profile"] == "ardupilot"
    assert all(v["commands"].get("22:accepted") == 1 for v in stats["vehicles"])  # NAV_TAKEOFF


@pytest.mark.network
def test_demo_stops_promptly_when_the_simulator_dies(tmp_path) -> None:
    from dpafsa.hil.demo import DemoOptions, run_demo

    scen = mini_scenario(tmp_path, t_end=4.0)
    opts = DemoOptions(
        scenario=str(scen),
        out_dir=tmp_path / "run",
        extra_sim_args=("--physics-hz", "-5"),  # the simulator process exits with status 2
    )
    lines: list[str] = []
    res = run_demo(opts, log=lines.append)
    # stopped by the demo while waiting for heartbeats, not after its 30 s heartbeat timeout
    assert "interrupted while waiting for vehicle heartbeats" in res.report, res.report
    assert "timed out after" not in res.report
    assert not res.ok and not (tmp_path / "run" / "metrics.json").exists()
    assert any("the simulator exited (status 2)" in ln for ln in lines), lines
    assert "physics_hz must be in" in res.report  # the simulator's own error is shown


def test_sil_vs_hil_rows_and_no_relative_change_against_zero() -> None:
    from dpafsa.hil.report import sil_vs_hil, table_markdown

    sil = {"f_rmse_m": 0.25, "final_error_m": 5e-5, "t_conv_s": None, "collisions": 0}
    hil = {"f_rmse_m": 0.30, "final_error_m": 0.028, "t_conv_s": 30.0, "collisions": 0}
    keys = ("f_rmse_m", "final_error_m", "t_conv_s", "collisions")
    rows = {r["metric"]: r for r in sil_vs_hil(sil, hil, keys)}
    assert rows["f_rmse_m"]["diff"] == pytest.approx(0.05)
    assert rows["f_rmse_m"]["rel_diff"] == pytest.approx(0.2)
    assert rows["final_error_m"]["diff"] == pytest.approx(0.02795)
    assert rows["final_error_m"]["rel_diff"] is None  # SIL shows as 0.000
    assert rows["t_conv_s"]["diff"] is None and rows["collisions"]["rel_diff"] is None
    md = table_markdown(list(rows.values()), "t")
    assert "| f_rmse_m | 0.250 | 0.300 | 0.050 | +20.0 % |" in md
    assert "| final_error_m | 0.000 | 0.028 | 0.028 | - |" in md
