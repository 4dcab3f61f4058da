"""Fleet benchmark of the companion: one MAVLink cycle for N vehicles, and a flight at 50 Hz.

:func:`bench_fleet` returns rows in the shape of ``dpafsa bench``'s results
(name, median, p99, unit, target, yardstick, yardstick_value, ratio):

``hil_fleet_codec_n{N}``
    the MAVLink work of one 50 Hz control cycle for N vehicles -- decode the
    telemetry one cycle brings (the streams the companion requests: LOCAL_POSITION_NED
    at 50 Hz, ATTITUDE and HIGHRES_IMU at 10 Hz, ...) and encode N velocity
    setpoints -- by the batch codec (:mod:`dpafsa.hil.mavlink.batch`), beside
    pymavlink's own parser (``MAVLink.parse_buffer``) and encoder on the same
    bytes, same run (the yardstick; ratio = yardstick / batch).
``hil_fleet_cycle_n{N}_50hz``
    the companion's control cycle (telemetry state in, controller, setpoints out)
    in a ``hil demo`` flight of N vehicles at 50 Hz, 1x speed (simulator and
    companion processes on 127.0.0.1), with the codec yardstick of the same N.

The flights use ``large-swarm`` cut to N vehicles (``vehicles.initial_grid.n``),
spawned in the air, and the ``ardupilot`` profile, whose port layout holds any
N (the ``px4`` layout stops at 40 per host).  Timings are wall-clock on
whatever else the host runs; report them with the host's load.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

#: telemetry rates the companion requests [Hz] (companion.mission.Mission.configure at 50 Hz)
#: plus the simulator's own 1 Hz streams it does not change
CYCLE_TRAFFIC_HZ = {
    "LOCAL_POSITION_NED": 50.0,
    "ATTITUDE": 10.0,
    "HIGHRES_IMU": 10.0,
    "GLOBAL_POSITION_INT": 5.0,
    "GPS_RAW_INT": 5.0,
    "EXTENDED_SYS_STATE": 2.0,
    "SYS_STATUS": 1.0,
    "HEARTBEAT": 1.0,
    "SYSTEM_TIME": 1.0,
}


def _telemetry_second(n: int, rng: np.random.Generator) -> list[list[tuple[int, bytes]]]:
    """One second of the fleet's telemetry, split into 50 cycles: [(vehicle, datagram)]."""
    from dpafsa.hil.mavlink.batch import MessageLayout
    from dpafsa.hil.mavlink.codec import MavCodec
    from dpafsa.hil.mavlink.dialect import mavlink

    cycles: list[list[tuple[int, bytes]]] = [[] for _ in range(50)]
    for i in range(n):
        codec = MavCodec(i + 1, 1)
        for name, hz in CYCLE_TRAFFIC_HZ.items():
            lay = MessageLayout.of(name)
            cls = mavlink.mavlink_map[lay.msgid]
            every = int(round(50 / hz))
            for c in range(i % every, 50, every):
                vals = []
                for f in cls.fieldnames:
                    kind = lay.dtype[f].kind
                    vals.append(float(rng.normal()) if kind == "f" else int(rng.integers(0, 100)))
                cycles[c].append((i, codec.encode(cls(*vals))))
    return cycles


def _percentiles(x: list[float]) -> tuple[float, float]:
    a = np.asarray(x) * 1e3
    return float(np.median(a)), float(np.percentile(a, 99))


def bench_codec(n: int, *, rounds: int = 3, seed: int = 0) -> dict[str, Any]:
    """Batch codec vs pymavlink on one cycle of an N-vehicle fleet's MAVLink traffic."""
    from dpafsa.hil.mavlink.batch import (
        BatchDecoder,
        MessageLayout,
        decode_datagrams,
        encode_frames,
    )
    from dpafsa.hil.mavlink.codec import MavCodec
    from dpafsa.hil.mavlink.dialect import mavlink

    rng = np.random.default_rng(seed)
    cycles = _telemetry_second(n, rng)
    dec = BatchDecoder()
    spt = MessageLayout.of("SET_POSITION_TARGET_LOCAL_NED")
    rx = [MavCodec(250, 191) for _ in range(n)]
    parsers = [mavlink.MAVLink(None) for _ in range(n)]
    tx = [MavCodec(250, 191) for _ in range(n)]
    v = rng.normal(size=(n, 3))
    zeros = np.zeros(n)
    fields = {f: zeros for f in spt.fieldnames}
    fields.update(
        target_system=np.arange(1, n + 1),
        target_component=np.ones(n),
        coordinate_frame=np.full(n, mavlink.MAV_FRAME_LOCAL_NED),
        type_mask=np.full(n, 3527),
        vx=v[:, 0],
        vy=v[:, 1],
        vz=v[:, 2],
    )
    dec.decode([d for _, d in cycles[0]])  # load the compiled kernels
    batch_s: list[float] = []
    ref_s: list[float] = []
    cpu = [0.0, 0.0]  # process time [s]: batch, yardstick (less sensitive to other load)
    for _ in range(rounds):
        for cyc in cycles:
            c0 = time.process_time()
            t0 = time.perf_counter()
            decode_datagrams(dec, [(rx[i], d, False) for i, d in cyc])
            seq = np.array([c.next_seq() for c in tx])
            encode_frames(spt, fields, seq=seq, sysid=250, compid=191)
            t1 = time.perf_counter()
            c1 = time.process_time()
            for i, d in cyc:
                parsers[i].parse_buffer(d)
            for i in range(n):
                m = tx[i].factory.set_position_target_local_ned_encode(
                    0, i + 1, 1, 1, 3527, 0, 0, 0, v[i, 0], v[i, 1], v[i, 2], 0, 0, 0, 0, 0
                )
                m.pack(tx[i].factory)
            t2 = time.perf_counter()
            cpu[0] += c1 - c0
            cpu[1] += time.process_time() - c1
            batch_s.append(t1 - t0)
            ref_s.append(t2 - t1)
    b_med, b_p99 = _percentiles(batch_s)
    r_med, r_p99 = _percentiles(ref_s)
    return {
        "name": f"hil_fleet_codec_n{n}",
        "median": b_med,
        "p99": b_p99,
        "unit": "ms per 50 Hz cycle",
        "target": "below the yardstick",
        "yardstick": "pymavlink parse_buffer + pack of the same traffic",
        "yardstick_value": r_med,
        "yardstick_p99": r_p99,
        "ratio": r_med / b_med if b_med > 0 else None,
        "datagrams_per_cycle": float(np.mean([len(c) for c in cycles])),
        "cpu_ms_per_cycle": 1e3 * cpu[0] / len(batch_s),
        "yardstick_cpu_ms_per_cycle": 1e3 * cpu[1] / len(batch_s),
    }


def bench_flight(n: int, *, t_end_s: float = 10.0, speed: float = 1.0) -> dict[str, Any]:
    """The companion's cycle in a ``hil demo`` flight of N vehicles at 50 Hz."""
    from dpafsa.hil.demo import DemoOptions, run_demo

    with tempfile.TemporaryDirectory() as tmp:
        opts = DemoOptions(
            scenario="large-swarm",
            profile="ardupilot",
            speed=speed,
            spawn="air",
            rate_hz=50.0,
            t_end_s=t_end_s,
            overrides=(f"vehicles.initial_grid.n={n}",),
            out_dir=Path(tmp) / "run",
            figures=False,
            sil=False,
            force=True,
        )
        res = run_demo(opts)
        summary = res.flight or {}
    return {
        "ok": res.ok,
        "cycle_ms_median": summary.get("cycle_ms_median"),
        "cycle_ms_p99": summary.get("cycle_ms_p99"),
        "n_cycles": summary.get("n_cycles"),
        "missed_ticks": (summary.get("counters") or {}).get("missed_ticks"),
        "message": summary.get("message", res.report.splitlines()[0] if res.report else ""),
    }


def bench_fleet(
    ns: tuple[int, ...] = (8, 32, 64, 128),
    *,
    flights: bool = True,
    t_end_s: float = 10.0,
    rounds: int = 3,
) -> list[dict[str, Any]]:
    """Rows for ``dpafsa bench``: the codec at each N and (``flights``) a 50 Hz flight.

    Targets (issue: one companion for a fleet): cycle p99 <= 2 ms at N = 8 and
    <= 15 ms at N = 128 on one core.
    """
    rows = []
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    for n in ns:
        codec = bench_codec(n, rounds=rounds)
        codec["load_1min"] = load
        rows.append(codec)
        if not flights:
            continue
        fl = bench_flight(n, t_end_s=t_end_s)
        target = {8: "p99 <= 2 ms", 128: "p99 <= 15 ms"}.get(n, "")
        med, p99 = fl["cycle_ms_median"], fl["cycle_ms_p99"]
        rows.append(
            {
                "name": f"hil_fleet_cycle_n{n}_50hz",
                "median": med,
                "p99": p99,
                "unit": "ms",
                "target": target,
                "yardstick": codec["yardstick"],
                "yardstick_value": codec["yardstick_value"],
                "ratio": codec["yardstick_value"] / med if med else None,
                "n_cycles": fl["n_cycles"],
                "missed_ticks": fl["missed_ticks"],
                "flight_ok": fl["ok"],
                "message": fl["message"],
                "load_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
            }
        )
    return rows
