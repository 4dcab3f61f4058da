"""Fuzz: thousands of random and mutated datagrams at both sides during a flight.

Neither side may crash; the flight must go on; the rejects must be counted.
Mutations start from real traffic (captured from the codecs), so they reach
deep into the decoder: bit flips, truncations, wrong lengths, unknown ids,
foreign system ids, wrong targets, NaN and huge parameters.
"""

from __future__ import annotations

import socket
import threading

import numpy as np
import pytest
from test_hil_helpers import SimThread, free_base, mini_problem

from dpafsa.hil.autopilot.config import SimConfig
from dpafsa.hil.companion.companion import Companion
from dpafsa.hil.companion.config import CompanionConfig
from dpafsa.hil.mavlink.codec import MavCodec
from dpafsa.hil.mavlink.dialect import mavlink
from dpafsa.hil.mavlink.ports import PX4_AUTOPILOT_PORT_OFFSET, parse_connections
from dpafsa.types import Status

M = mavlink
pytestmark = pytest.mark.network


def _seed_messages(rng: np.random.Generator) -> list[bytes]:
    """Plausible packets from a foreign system (sysid 66) and from the right ones, well formed."""
    out = []
    rogue = MavCodec(66, 1)
    f = rogue.factory
    out.append(rogue.encode(f.heartbeat_encode(2, 12, 129, 6 << 16, 4)))
    out.append(rogue.encode(f.local_position_ned_encode(10**9, 1e30, -1e30, float("nan"), 0, 0, 0)))
    out.append(rogue.encode(f.command_ack_encode(176, 0, 0, 0, 250, 191)))
    # valid-looking but aimed at systems that do not exist
    out.append(
        rogue.encode(
            f.set_position_target_local_ned_encode(
                0, 77, 1, 1, 3527, 0, 0, 0, 50, 50, 50, 0, 0, 0, 0, 0
            )
        )
    )
    out.append(rogue.encode(f.command_long_encode(77, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)))
    # aimed at vehicle 1, but harmless or malformed parameters
    out.append(
        rogue.encode(f.command_long_encode(1, 1, 176, 0, float("nan"), float("inf"), 0, 0, 0, 0, 0))
    )
    out.append(rogue.encode(f.command_long_encode(1, 1, 511, 0, 1e30, -5, 0, 0, 0, 0, 0)))
    out.append(
        rogue.encode(
            f.command_long_encode(1, 1, int(rng.integers(30000, 40000)), 0, 1, 2, 3, 4, 5, 6, 7)
        )
    )
    out.append(rogue.encode(f.statustext_encode(6, b"\xff\xfe garbage")))
    return out


def _mutate(data: bytes, rng: np.random.Generator) -> bytes:
    b = bytearray(data)
    kind = int(rng.integers(7))
    if kind == 0:  # bit flips
        for _ in range(int(rng.integers(1, 4))):
            i = int(rng.integers(len(b)))
            b[i] ^= 1 << int(rng.integers(8))
    elif kind == 1:  # truncate
        b = b[: int(rng.integers(1, len(b)))]
    elif kind == 2:  # wrong payload length byte
        b[1] = int(rng.integers(256))
    elif kind == 3:  # unknown / random message id
        b[7:10] = int(rng.integers(2**24)).to_bytes(3, "little")
    elif kind == 4:  # signed flag without a signature, or other incompat flags
        b[2] = int(rng.integers(256))
    elif kind == 5:  # two packets glued with garbage
        b = b + rng.bytes(int(rng.integers(1, 40))) + b
    else:  # MAVLink 1 magic on a MAVLink 2 packet
        b[0] = 0xFE
    return bytes(b)


def _fuzzer(
    targets: list[tuple[str, int]],
    seeds: list[bytes],
    rng: np.random.Generator,
    n: int,
    stop: threading.Event,
    counts: dict,
) -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for k in range(n):
            if stop.is_set():
                break
            r = rng.random()
            if r < 0.3:
                data = rng.bytes(int(rng.integers(1, 300)))
            elif r < 0.5:
                data = seeds[int(rng.integers(len(seeds)))]
            else:
                data = _mutate(seeds[int(rng.integers(len(seeds)))], rng)
            if rng.random() < 0.5:  # MAVLink magic at the start makes the decoder try harder
                data = bytes([0xFD]) + data[1:]
            try:
                s.sendto(data, targets[k % len(targets)])
                counts["sent"] += 1
            except OSError:
                pass
            if k % 50 == 0:
                stop.wait(0.004)
    finally:
        s.close()


def test_fuzz_both_sides_during_a_flight(tmp_path) -> None:
    _, problem = mini_problem(tmp_path, t_end=8.0)
    n = problem.n_vehicles
    base = free_base("px4", n)
    scfg = SimConfig(
        spawn_enu=np.asarray(problem.p0),
        v_max_mps=problem.dynamics.v_max_mps,
        a_max_mps2=problem.dynamics.a_max_mps2,
        speed=3.0,
        base_port=base,
        spawn="air",
    )
    rng = np.random.default_rng(1234)
    # real traffic of both sides as mutation seeds
    seeds = _seed_messages(rng)
    tele = MavCodec(1, 1)
    seeds.append(tele.encode(tele.factory.local_position_ned_encode(1000, 1, 2, -3, 0, 0, 0)))
    comp_codec = MavCodec(250, 191)
    seeds.append(
        comp_codec.encode(
            comp_codec.factory.set_position_target_local_ned_encode(
                0, 1, 1, 1, 3527, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0
            )
        )
    )
    sim_ports = [("127.0.0.1", base + PX4_AUTOPILOT_PORT_OFFSET + i) for i in range(n)]
    comp_ports = [("127.0.0.1", base + i) for i in range(n)]
    stop = threading.Event()
    counts = {"sent": 0}
    started = {}

    def on_event(line: str) -> None:
        if "connected" in line and not started:  # start once the real partners are paired
            t = threading.Thread(
                target=_fuzzer,
                args=(sim_ports + comp_ports, seeds, rng, 10000, stop, counts),
                daemon=True,
            )
            t.start()
            started["thread"] = t

    with SimThread(scfg) as st:
        ccfg = CompanionConfig(
            links=tuple(parse_connections(f"px4://127.0.0.1:{base}", n)),
            rate_hz=50.0,
            connect_timeout_s=15.0,
            # the fuzzer, the simulator and the companion share one process (and the GIL)
            # here; a generous ACK timeout keeps a busy CI host from failing the mode switch
            command_timeout_s=2.0,
        )
        comp = Companion(problem, ccfg, rng=np.random.default_rng(0), log=on_event)
        try:
            res = comp.fly()
        finally:
            stop.set()
            if "thread" in started:
                started["thread"].join(timeout=10)
        sim = st.sim
        sim_counters = [v.codec.counters for v in sim.vehicles]
    assert counts["sent"] > 2500
    assert res.status == Status.OK, res.message
    assert not res.lost
    assert res.trajectory.t[-1] >= 7.9
    comp_rej = sum(
        ln["counters"]["bad_data"]
        + ln["counters"]["unknown_msgid"]
        + ln["counters"]["unexpected_sysid"]
        for ln in res.link_stats
    )
    sim_rej = sum(c.bad_data + c.unknown_msgid + c.wrong_target for c in sim_counters)
    assert comp_rej > 500 and sim_rej > 500
    assert sum(ln["counters"]["unexpected_sysid"] for ln in res.link_stats) > 10
    assert all(c.wrong_target > 0 for c in sim_counters)
    assert st.stats["sim_time_s"] > 8.0
    assert all(not v["failed"] and v["armed"] for v in st.stats["vehicles"])
