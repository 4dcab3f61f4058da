"""Opt-in: the companion against a real PX4 or ArduPilot SITL binary.

Set ``PX4_SITL_BIN`` (the ``px4`` executable of a PX4-Autopilot build with
its ROMFS next to it, e.g. ``build/px4_sitl_default/bin/px4``; the none-sim
``SYS_AUTOSTART`` 10040 or a running Gazebo are the user's business) or
``ARDUPILOT_SITL_BIN`` (``arducopter`` built with ``waf copter``).  Each test
starts one instance, flies a one-vehicle scenario with ``hil fly`` and checks
the result.  Without the variables the tests are skipped.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.sitl, pytest.mark.network]

ONE = """\
name: sitl-one
vehicles:
  initial_positions_m: [[0, 0, 5]]
  v_max_mps: 3.0
  a_max_mps2: 2.0
leader:
  start_m: [0, 0, 5]
  velocity_mps: [1, 0, 0]
formation:
  shape: line
sim:
  dt_s: 0.05
  t_end_s: 10.0
"""


def _fly(tmp_path: Path, connect: str) -> subprocess.CompletedProcess:
    scen = tmp_path / "one.yaml"
    scen.write_text(ONE)
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "dpafsa.hil.cli",
            "fly",
            str(scen),
            "--connect",
            connect,
            "--rate",
            "20",
            "--connect-timeout",
            "90",
            "--end",
            "land",
            "--out",
            str(tmp_path / "run"),
            "--no-figures",
        ],
        capture_output=True,
        text=True,
        timeout=400,
        stdin=subprocess.DEVNULL,
    )


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()


@pytest.mark.skipif(
    not os.environ.get("PX4_SITL_BIN"), reason="set PX4_SITL_BIN to a PX4 SITL px4 binary"
)
def test_companion_flies_px4_sitl(tmp_path) -> None:
    binary = Path(os.environ["PX4_SITL_BIN"])
    env = dict(os.environ, PX4_SYS_AUTOSTART=os.environ.get("PX4_SYS_AUTOSTART", "10040"))
    proc = subprocess.Popen(
        [str(binary), "-d"],
        cwd=binary.parent.parent,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
    )
    try:
        time.sleep(5.0)
        res = _fly(tmp_path, "px4")  # offboard link of instance 0: udp 14540
    finally:
        _stop(proc)
    assert res.returncode == 0, res.stdout + res.stderr
    assert (tmp_path / "run" / "metrics.json").is_file()


@pytest.mark.skipif(
    not os.environ.get("ARDUPILOT_SITL_BIN"),
    reason="set ARDUPILOT_SITL_BIN to an ArduCopter SITL binary",
)
def test_companion_flies_ardupilot_sitl(tmp_path) -> None:
    binary = Path(os.environ["ARDUPILOT_SITL_BIN"])
    proc = subprocess.Popen(
        [
            str(binary),
            "--model",
            "quad",
            "--speedup",
            "1",
            "-I0",
            "--defaults",
            os.environ.get("ARDUPILOT_DEFAULTS", ""),
        ]
        if os.environ.get("ARDUPILOT_DEFAULTS")
        else [str(binary), "--model", "quad", "-I0"],
        cwd=tmp_path,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.STDOUT,
    )
    try:
        time.sleep(5.0)
        res = _fly(tmp_path, "ardupilot-tcp")  # SERIAL0 of instance 0: tcp 5760
    finally:
        _stop(proc)
    assert res.returncode == 0, res.stdout + res.stderr
    assert (tmp_path / "run" / "metrics.json").is_file()
