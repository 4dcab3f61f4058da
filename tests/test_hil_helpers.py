"""Helpers of the HIL tests (no tests here): a small scenario, a simulator thread, a raw client."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

MINI_YAML = """\
name: hil-mini
description: four vehicles in a line, a short run for the HIL tests
vehicles:
  initial_positions_m: [[0, -10, 12], [10, -12, 15], [-10, -5, 10], [5, 8, 14]]
  v_max_mps: 8.0
  a_max_mps2: 4.0
leader:
  start_m: [0, 0, 12]
  velocity_mps: [2, 1, 0]
formation:
  shape: line
  spacing_m: 6.0
sim:
  dt_s: 0.02
  t_end_s: {t_end}
"""


def mini_scenario(tmp_path: Path, *, t_end: float = 5.0) -> Path:
    """Write the 4-vehicle test scenario and return its path."""
    path = Path(tmp_path) / "hil-mini.yaml"
    path.write_text(MINI_YAML.format(t_end=t_end))
    return path


def mini_problem(tmp_path: Path, *, t_end: float = 5.0, method: str = "dpaf-sa"):
    from dpafsa.scenario import build_problem, load_scenario

    cfg = load_scenario(mini_scenario(tmp_path, t_end=t_end))
    return cfg, build_problem(cfg, method=method)


def free_base(profile: str = "px4", n: int = 4, transport: str = "udp") -> int:
    from dpafsa.hil.mavlink.ports import free_base_port

    return free_base_port(profile, n, transport=transport)


class SimThread:
    """Run a :class:`VehicleSimulator` in a background thread (a context manager)."""

    def __init__(self, cfg, *, seed: int = 0, log=None) -> None:
        from dpafsa.hil.autopilot.simulator import VehicleSimulator

        self.sim = VehicleSimulator(cfg, rng=np.random.default_rng(seed), log=log)
        self.stats = None
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        try:
            self.stats = self.sim.run(max_wall_s=120.0)
        except BaseException as exc:  # surfaced by __exit__
            self.error = exc

    def __enter__(self) -> SimThread:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.sim.stop()
        self._thread.join(timeout=20.0)
        self.sim.close()
        if self.error is not None:
            raise self.error


class RawClient:
    """A minimal ground station on one PX4-layout link (binds the companion port)."""

    def __init__(
        self,
        port: int,
        *,
        sysid: int = 255,
        compid: int = 190,
        key: bytes | None = None,
        sign: bool = True,
    ) -> None:
        from dpafsa.hil.mavlink.codec import MavCodec
        from dpafsa.hil.mavlink.transports import UdpTransport

        self.tr = UdpTransport(("127.0.0.1", port))
        self.codec = MavCodec(sysid, compid, signing_key=key if sign else None)
        self.rx_codec = MavCodec(sysid, compid, signing_key=key)
        self.msgs: list = []

    @property
    def f(self):
        return self.codec.factory

    def send(self, msg) -> None:
        self.tr.send(self.codec.encode(msg))

    def send_raw(self, data: bytes) -> None:
        self.tr.send(data)

    def poll(self, wait_s: float = 0.01) -> list:
        import select

        select.select([self.tr.fileno()], [], [], wait_s)
        new = []
        for data, addr in self.tr.recv():
            if self.tr.peer is None:
                self.tr.set_peer(addr)
            new += self.rx_codec.decode_datagram(data)
        self.msgs += new
        return new

    def wait_for(self, mtype: str, pred=None, timeout_s: float = 5.0):
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            for m in self.poll():
                if m.get_type() == mtype and (pred is None or pred(m)):
                    return m
        raise AssertionError(f"no {mtype} within {timeout_s} s")

    def command(self, target: int, cmd: int, *params: float, timeout_s: float = 3.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.f.command_long_encode(target, 1, cmd, 0, *p))
        return self.wait_for("COMMAND_ACK", lambda m: m.command == cmd, timeout_s)

    def close(self) -> None:
        self.tr.close()
