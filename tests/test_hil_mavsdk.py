"""A real MAVLink client: MAVSDK (PyPI ``mavsdk`` 4.x, the bundled C++ library) flies ``hil sim``.

MAVSDK connects to the PX4 profile's first vehicle exactly as it would to a
PX4 SITL instance (``udpin://127.0.0.1:<14540 + i>``), reads position
telemetry, arms, starts offboard and flies velocity setpoints; the
simulator's own record must show the motion.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time

import pytest
from test_hil_helpers import free_base, mini_scenario

mavsdk = pytest.importorskip("mavsdk")
if not hasattr(
    mavsdk, "Mavsdk"
):  # pragma: no cover - the gRPC wrapper (mavsdk < 4) has another API
    pytest.skip("needs the native mavsdk >= 4 binding", allow_module_level=True)

pytestmark = pytest.mark.network


def _wait(pred, timeout_s: float, what: str):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        v = pred()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_mavsdk_flies_the_px4_profile(tmp_path) -> None:
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Offboard, VelocityNedYaw
    from mavsdk.plugins.telemetry import Telemetry

    base = free_base("px4", 4)
    stats_path = tmp_path / "sim.json"
    sim = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "dpafsa.hil.cli",
            "sim",
            str(mini_scenario(tmp_path)),
            "--profile",
            "px4",
            "--speed",
            "2",
            "--base-port",
            str(base),
            "--stats-out",
            str(stats_path),
            "--quiet",
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        assert (
            int(m.add_any_connection(f"udpin://127.0.0.1:{base}")) == 0
        )  # ConnectionResult.SUCCESS
        system = m.first_autopilot(20.0)
        assert system is not None, "MAVSDK found no autopilot"
        assert system.get_system_id() == 1
        tel, act, off = Telemetry(system), Action(system), Offboard(system)

        def position():
            pv = tel.position_velocity_ned()
            return pv if math.isfinite(pv.position.down_m) else None

        pv0 = _wait(position, 10.0, "LOCAL_POSITION_NED through MAVSDK")
        assert abs(pv0.position.down_m) < 0.1  # on the ground
        act.arm()
        _wait(tel.armed, 5.0, "armed in the heartbeat")
        off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -2.0, 0.0))  # MAVSDK now streams at 20 Hz
        time.sleep(1.0)  # > 1 s of vehicle time before asking for OFFBOARD (PX4's rule)
        off.start()
        assert off.is_active()
        _wait(lambda: position() and position().position.down_m < -3.0, 10.0, "the climb")
        off.set_velocity_ned(VelocityNedYaw(0.0, 2.0, 0.0, 90.0))  # east at 2 m/s
        _wait(lambda: position() and position().position.east_m > 2.0, 10.0, "the move east")
        off.stop()  # MAVSDK switches to Hold
    finally:
        m.destroy()
        if sim.poll() is None:
            sim.send_signal(signal.SIGINT)
        out, _ = sim.communicate(timeout=20)
    assert sim.returncode == 0, out
    stats = json.loads(stats_path.read_text())
    v0 = stats["vehicles"][0]
    assert v0["p_enu"][2] > 3.0 and v0["p_enu"][0] > 2.0  # the simulator's truth moved: up and east
    assert v0["armed"] and v0["setpoints"] > 20 and v0["bad_setpoints"] == 0
    assert v0["commands"].get("400:accepted", 0) >= 1 and v0["commands"].get("176:accepted", 0) >= 1
    assert v0["mode"] == "AUTO.LOITER"  # offboard.stop() -> Hold
