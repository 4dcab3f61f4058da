"""Cost of the sensing model per control step and of its up-front draws (a benchmark, not a test).

Usage:  python benchmarks/bench_sensing.py [--sizes 8 100 500] [--steps 2000]

Per control step: ``measure_state`` (a measurement every step) and
``exchange_states`` (100 ms latency, 2 % loss, 50 Hz control), each beside a
numpy yardstick measured in the same run: ``p + err`` for the measurement and
one ``np.copyto`` of the whole (N, N, 6) buffer for the exchange.  The draws
(``draw_sensing`` for a 120 s run at 30 Hz) beside ``rng.standard_normal`` of
the same number of values.  With ``neighbour_compensation = "extrapolate"``
the exchange also tracks each received state's measurement step (``rx_step``),
timed beside the same exchange without it.  Last, a whole closed-loop run
(paper-obstacles-noisy, 120 s, hungarian-dp) with compensation beside the same
run without it.  Times are medians of 5 repeats.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace

import numpy as np

from dpafsa.bench.record import host_info
from dpafsa.sensing import SensingParams, draw_sensing, exchange_states, measure_state, new_state

DT = 0.02


def _median_time(fn, repeats: int = 5) -> float:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return float(np.median(out))


def bench(n: int, steps: int) -> dict:
    params = SensingParams(position_sigma_m=0.5, neighbour_latency_s=0.1, neighbour_loss=0.02)
    draws = draw_sensing(params, np.random.default_rng(0), n_vehicles=n, dt_s=DT, n_steps=steps)
    rng = np.random.default_rng(1)
    p, v = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))

    def run_measure():
        st = new_state(draws)
        for k in range(steps):
            measure_state(k, p, v, draws.meas_steps, draws.errors, st.cursor, st.held)

    def run_both(d=draws):
        st = new_state(d)
        for k in range(steps):
            m = measure_state(k, p, v, d.meas_steps, d.errors, st.cursor, st.held)
            exchange_states(k, m, st.held, st.ring, st.ring_m, st.last_rx, st.rx_step, st.marks,
                            d.latency_steps, d.loss_p, d.loss_seeds)  # fmt: skip

    comp = replace(params, neighbour_compensation="extrapolate")
    draws_c = draw_sensing(comp, np.random.default_rng(0), n_vehicles=n, dt_s=DT, n_steps=steps)
    assert draws_c.compensate and not draws.compensate

    err = draws.errors
    held = np.empty((n, 6))
    buf = np.empty((n, n, 6))

    def yard_measure():
        for k in range(steps):
            np.add(p, err[k, :, :3], out=held[:, :3])
            np.add(v, err[k, :, 3:], out=held[:, 3:])

    def yard_copy():
        for _ in range(steps):
            np.copyto(buf, held[None, :, :])

    run_both()  # compile / load the cache
    t_meas, t_both = _median_time(run_measure), _median_time(run_both)
    t_both_c = _median_time(lambda: run_both(draws_c))
    y_meas, y_copy = _median_time(yard_measure), _median_time(yard_copy)
    noisy = SensingParams(position_sigma_m=0.5, measurement_rate_hz=30.0)
    run_steps = int(120 / DT)
    t_draw = _median_time(
        lambda: draw_sensing(
            noisy, np.random.default_rng(0), n_vehicles=n, dt_s=DT, n_steps=run_steps
        ),
        repeats=3,
    )
    n_values = (int(120 * 30) + 1) * n * 12
    y_draw = _median_time(lambda: np.random.default_rng(0).standard_normal(n_values), repeats=3)
    return {
        "n": n,
        "measure_us": 1e6 * t_meas / steps,
        "measure_numpy_us": 1e6 * y_meas / steps,
        "exchange_us": 1e6 * (t_both - t_meas) / steps,
        "exchange_tracked_us": 1e6 * (t_both_c - t_meas) / steps,
        "copy_buffer_numpy_us": 1e6 * y_copy / steps,
        "draw_120s_ms": 1e3 * t_draw,
        "standard_normal_ms": 1e3 * y_draw,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[8, 100, 500])
    ap.add_argument("--steps", type=int, default=2000)
    args = ap.parse_args(argv)
    host = host_info()
    print(f"host: {host['cpu']}, {host['cpus']} cpus, load {host['load_1min']}")
    for n in args.sizes:
        r = bench(n, args.steps)
        print(
            f"N={n:4d}  measure {r['measure_us']:8.2f} us/step (numpy p+err "
            f"{r['measure_numpy_us']:7.2f}, ratio {r['measure_us'] / r['measure_numpy_us']:.2f})"
            f"  exchange {r['exchange_us']:9.2f} us/step (numpy copy of the NxNx6 buffer "
            f"{r['copy_buffer_numpy_us']:8.2f}, ratio "
            f"{r['exchange_us'] / r['copy_buffer_numpy_us']:.2f})  draws 120 s @ 30 Hz "
            f"{r['draw_120s_ms']:7.1f} ms (standard_normal alone {r['standard_normal_ms']:6.1f}, "
            f"ratio {r['draw_120s_ms'] / r['standard_normal_ms']:.2f})  exchange with "
            f"compensation {r['exchange_tracked_us']:9.2f} us/step (ratio to without "
            f"{r['exchange_tracked_us'] / r['exchange_us']:.2f})"
        )
    t_none, t_comp = bench_loop()
    print(
        f"closed loop paper-obstacles-noisy 120 s hungarian-dp: extrapolate {t_comp:.3f} s, "
        f"none {t_none:.3f} s, ratio {t_comp / t_none:.3f}"
    )
    return 0


def bench_loop() -> tuple[float, float]:
    """Median wall time [s] of one whole run without and with latency compensation."""
    from dpafsa.scenario import build_problem, load_scenario
    from dpafsa.sim import simulate

    out = []
    for comp in ("none", "extrapolate"):
        cfg = load_scenario(
            "paper-obstacles-noisy", overrides=[f"sensing.neighbour_compensation={comp}"]
        )
        prob = build_problem(cfg, method="hungarian-dp", field=None, rng=None)
        simulate(prob, rng=np.random.default_rng(0))  # compile / load the cache
        out.append(_median_time(lambda prob=prob: simulate(prob, rng=np.random.default_rng(0))))
    return out[0], out[1]


if __name__ == "__main__":
    sys.exit(main())
