"""Cost of the logs: ``dpafsa run --mcap`` and the live view's ``publish_frame``.

Rows in the format of :func:`dpafsa.bench.suite.run_benchmarks` (for
``dpafsa bench``), each beside a yardstick from the same run:

- ``bench_mcap``: the whole ``dpafsa run SCENARIO --no-figures`` command with
  ``--mcap`` (a fresh process each time: imports, simulation, npz, run.mcap)
  beside the same command without it (the yardstick); ``ratio`` is
  yardstick / ours, so the target "--mcap adds <= 20 %" is ratio >= 1/1.2.
  ``writer_s`` / ``simulate_s`` give the in-process split: the MCAP writer on
  the run's trajectory and the simulation alone.
- ``bench_live_publish``: one :meth:`LivePublisher.publish_frame` at N vehicles
  with a Foxglove WebSocket client connected and subscribed to every channel
  (a thread of this process reads and drops its messages), beside the 50 Hz
  loop budget of 20 ms; target well under 1 ms.

Run ``python benchmarks/bench_logs.py [--repeats R] [--json PATH]``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from dpafsa.bench.record import host_info, row

__all__ = ["bench_live_publish", "bench_mcap", "main"]

#: the budget of one cycle of the HIL companion's 50 Hz loop [ms]
LOOP_BUDGET_MS = 20.0


def _run_command(scenario: str, out: Path, *, mcap: bool) -> float:
    cmd = [sys.executable, "-m", "dpafsa.cli", "run", scenario, "--no-figures", "--out", str(out)]
    if mcap:
        cmd.append("--mcap")
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, timeout=600)
    return time.perf_counter() - t0


def bench_mcap(scenarios=("paper-open", "paper-obstacles"), *, repeats: int = 3) -> list[dict]:
    """``dpafsa run --mcap`` beside the same command without it, per scenario."""
    from dpafsa.experiments.runner import run_config
    from dpafsa.logs.record import write_result_mcap
    from dpafsa.scenario import load_scenario

    rows = []
    with tempfile.TemporaryDirectory(prefix="dpafsa-bench-mcap-") as tmp:
        for scen in scenarios:
            _run_command(scen, Path(tmp) / "warm", mcap=True)  # JIT caches, page cache
            plain, with_mcap = [], []
            for k in range(repeats):  # interleaved, so drifting load hits both alike
                plain.append(_run_command(scen, Path(tmp) / f"p{k}", mcap=False))
                with_mcap.append(_run_command(scen, Path(tmp) / f"m{k}", mcap=True))
            from dpafsa import api

            res = api.run(scen)
            t0 = time.perf_counter()
            run_config(load_scenario(scen))
            sim_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            write_result_mcap(res, Path(tmp))
            writer_s = time.perf_counter() - t0
            med_plain = float(np.median(plain))
            rows.append(
                row(
                    f"run_mcap_{scen}",
                    with_mcap,
                    "s",
                    "<= 1.2x the run without --mcap",
                    f"the same command without --mcap (dpafsa run {scen} --no-figures)",
                    med_plain,
                    repeats=repeats,
                    overhead=float(np.median(with_mcap)) / med_plain - 1.0,
                    writer_s=writer_s,
                    simulate_s=sim_s,
                    n_samples=int(res.trajectory.n_samples),
                )
            )
    return rows


def _drain(url: str, subprotocol: str, stop: threading.Event, ready: threading.Event, n: list):
    from websockets.sync.client import connect

    with connect(url, subprotocols=[subprotocol]) as ws:
        ws.recv(timeout=10)  # serverInfo
        adv = json.loads(ws.recv(timeout=10))
        subs = [{"id": i, "channelId": c["id"]} for i, c in enumerate(adv["channels"])]
        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        ready.set()
        while not stop.is_set():
            try:
                msg = ws.recv(timeout=0.1)
            except TimeoutError:
                continue
            n[0] += isinstance(msg, bytes)


def bench_live_publish(n_vehicles: int = 8, *, frames: int = 2000, seed: int = 0) -> dict:
    """Median / p99 of one ``publish_frame`` at ``n_vehicles`` with a subscribed client."""
    from dpafsa.logs.live import LivePublisher

    if frames < 4:
        raise ValueError(f"frames: must be >= 4, got {frames}")
    rng = np.random.default_rng(seed)
    slots = rng.normal(size=(n_vehicles, 3)) * 10
    p = rng.normal(size=(frames, n_vehicles, 3)) * 50
    v = rng.normal(size=(frames, n_vehicles, 3))
    u = rng.normal(size=(frames, n_vehicles, 3))
    lp = rng.normal(size=(frames, 3))
    slot_of = np.arange(n_vehicles)
    times = []
    received = [0]
    with LivePublisher(
        slots=slots, n_vehicles=n_vehicles, port=0, max_rate_hz=None, a_max_mps2=1.0
    ) as pub:
        stop, ready = threading.Event(), threading.Event()
        reader = threading.Thread(
            target=_drain, args=(pub.url, "foxglove.sdk.v1", stop, ready, received), daemon=True
        )
        reader.start()
        if not ready.wait(10):
            raise RuntimeError("bench_live_publish: the client did not connect")
        chans = pub.channels.channels()
        deadline = time.monotonic() + 10
        while not all(c.has_sinks() for c in chans) and time.monotonic() < deadline:
            time.sleep(0.005)
        for k in range(frames):
            t0 = time.perf_counter()
            pub.publish_frame(0.02 * k, p[k], v[k], slot_of, lp[k], u=u[k])
            times.append(time.perf_counter() - t0)
            if k % 50 == 49:
                time.sleep(0.001)  # let the reader thread run, as a real loop would idle
        stop.set()
        reader.join(5)
    ms = np.asarray(times[min(100, frames // 4) :]) * 1e3  # the first frames warm caches
    return row(
        f"live_publish_frame_n{n_vehicles}",
        ms,
        "ms",
        "well under 1 ms (50 Hz loop holds)",
        "the 50 Hz loop budget",
        LOOP_BUDGET_MS,
        frames=frames,
        client_messages=received[0],
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    rows = [bench_live_publish(), *bench_mcap(repeats=args.repeats)]
    host = host_info()
    for r in rows:
        r["host"] = host
        extra = {k: r[k] for k in ("overhead", "writer_s", "simulate_s") if k in r}
        print(
            f"{r['name']}: median {r['median']:.4g} {r['unit']} (p99 {r['p99']:.4g}), "
            f"yardstick {r['yardstick_value']:.4g} ({r['yardstick']}), ratio {r['ratio']:.3g}x "
            + " ".join(f"{k}={v:.3g}" for k, v in extra.items())
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
