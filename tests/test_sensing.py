"""Sensing model (dpafsa.sensing): noise statistics, bias drift, hold, latency, loss, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit

from dpafsa.scenario import ScenarioError, build_problem, load_scenario
from dpafsa.sensing import (
    SensingParams,
    Sensor,
    draw_sensing,
    exchange_states,
    measure_state,
    measurement_steps,
)
from dpafsa.sim import simulate

DT = 0.02


def _errors(params, *, n=200, steps=3000, seed=0):
    return draw_sensing(
        params, np.random.default_rng(seed), n_vehicles=n, dt_s=DT, n_steps=steps
    ).errors


def test_exact_defaults_draw_zero_errors_and_see_the_truth():
    params = SensingParams()
    assert params.exact and not params.exchanges
    sensor = Sensor(params, np.random.default_rng(1), n_vehicles=4, dt_s=DT, n_steps=10)
    rng = np.random.default_rng(2)
    for k in range(11):
        p, v = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
        out = sensor.step(k, p, v)
        np.testing.assert_array_equal(out.p, p)  # bit-identical: p + 0.0
        np.testing.assert_array_equal(out.v, v)
        assert out.neighbours is None and out.measured == k


def test_white_noise_mean_and_std_match_the_parameters():
    params = SensingParams(position_sigma_m=0.5, velocity_sigma_mps=0.2, vertical_scale=1.5)
    err = _errors(params)  # 3001 x 200 draws per component
    n = err.shape[0] * err.shape[1]
    expected = np.array([0.5, 0.5, 0.75, 0.2, 0.2, 0.3])
    std = err.reshape(-1, 6).std(axis=0)
    mean = err.reshape(-1, 6).mean(axis=0)
    # 6-sigma bounds of the sample mean and sample std of n normal draws
    assert np.all(np.abs(mean) < 6 * expected / math.sqrt(n))
    assert np.all(np.abs(std / expected - 1) < 6 / math.sqrt(2 * n))
    # white: no correlation between consecutive measurements
    r = np.mean(err[1:, :, 0] * err[:-1, :, 0]) / 0.25
    assert abs(r) < 6 / math.sqrt(n)


def test_bias_is_stationary_with_the_given_std_and_time_constant():
    tau = 4.0
    params = SensingParams(bias_sigma_m=1.0, bias_tau_s=tau)
    err = _errors(params, n=400, steps=1000)[..., :3]  # pure bias
    # stationary: std 1 at the first and at the last measurement (over vehicles, axes)
    for k in (0, -1):
        s = err[k].std()
        assert abs(s - 1.0) < 6 / math.sqrt(2 * err[k].size)
    # drift: corr(b(t), b(t + h)) = exp(-h / tau) for a Gauss-Markov bias
    for lag_steps in (1, 50, 200):
        h = lag_steps * DT
        a, b = err[:-lag_steps].ravel(), err[lag_steps:].ravel()
        corr = np.mean(a * b) / np.mean(a * a)
        assert corr == pytest.approx(math.exp(-h / tau), abs=0.03)
    # increments over one step have std sqrt(2 (1 - phi)) sigma
    inc = np.diff(err, axis=0)
    phi = math.exp(-DT / tau)
    assert inc.std() == pytest.approx(math.sqrt(2 * (1 - phi)), rel=0.01)


def test_draws_are_deterministic_per_vehicle_and_shared_across_noise_levels():
    a = _errors(SensingParams(position_sigma_m=0.5), n=5, steps=50, seed=3)
    b = _errors(SensingParams(position_sigma_m=0.5), n=5, steps=50, seed=3)
    np.testing.assert_array_equal(a, b)
    c = _errors(SensingParams(position_sigma_m=1.0), n=5, steps=50, seed=3)
    np.testing.assert_allclose(c, 2 * a, rtol=0, atol=0)  # common random numbers
    d = _errors(SensingParams(position_sigma_m=0.5), n=8, steps=50, seed=3)
    np.testing.assert_array_equal(d[:, :5], a)  # vehicle i's noise does not depend on N
    # spawning does not advance the run's own stream
    rng = np.random.default_rng(9)
    draw_sensing(SensingParams(position_sigma_m=1), rng, n_vehicles=3, dt_s=DT, n_steps=5)
    assert rng.random() == np.random.default_rng(9).random()


def test_measurement_rate_holds_between_measurements():
    params = SensingParams(measurement_rate_hz=15.0)  # 50 Hz control: 3.33 steps apart
    steps = measurement_steps(params, dt_s=DT, n_steps=100)
    # measurement m at the first step at or after m / 15 s
    expected = [math.ceil(m / 15 / DT - 1e-9) for m in range(len(steps))]
    assert steps.tolist() == expected and steps[-1] <= 100 and len(steps) == 31
    sensor = Sensor(params, np.random.default_rng(0), n_vehicles=2, dt_s=DT, n_steps=100)
    held = None
    for k in range(101):
        p = np.full((2, 3), float(k))
        out = sensor.step(k, p, -p)
        if k in set(steps.tolist()):
            assert out.measured >= 0
            held = float(k)
        else:
            assert out.measured == -1
        assert np.all(out.p == held) and np.all(out.v == -held)  # zero-order hold of the truth


def test_latency_is_exact_to_the_step_and_the_diagonal_is_current():
    lat_steps = 5
    params = SensingParams(neighbour_latency_s=lat_steps * DT)
    assert params.latency_steps(DT) == lat_steps
    n = 3
    sensor = Sensor(params, np.random.default_rng(0), n_vehicles=n, dt_s=DT, n_steps=40)
    for k in range(41):
        p = np.arange(n)[:, None] * 100.0 + k + np.zeros((n, 3))  # vehicle j at step k: 100 j + k
        out = sensor.step(k, p, np.zeros((n, 3)))
        nb = out.neighbours
        sent = max(0, k - lat_steps)  # the pre-flight exchange covers the first steps
        for i in range(n):
            for j in range(n):
                want = 100.0 * j + (k if i == j else sent)
                assert np.all(nb[i, j, :3] == want), (k, i, j)


def test_latency_rounds_up_to_whole_steps():
    assert SensingParams(neighbour_latency_s=0.1).latency_steps(DT) == 5
    assert SensingParams(neighbour_latency_s=0.101).latency_steps(DT) == 6
    assert SensingParams(neighbour_latency_s=0.0).latency_steps(DT) == 0


def test_loss_rate_and_last_received_state():
    loss = 0.3
    n, steps = 20, 400
    params = SensingParams(neighbour_loss=loss)
    sensor = Sensor(params, np.random.default_rng(5), n_vehicles=n, dt_s=DT, n_steps=steps)
    delivered = lost = 0
    prev = None
    for k in range(steps + 1):
        p = np.full((n, 3), float(k))
        nb = sensor.step(k, p, np.zeros((n, 3))).neighbours
        off = ~np.eye(n, dtype=bool)
        fresh = nb[:, :, 0] == k
        assert np.all(np.diag(nb[:, :, 0]) == k)
        if k > 0:
            delivered += int(np.count_nonzero(fresh & off))
            lost += int(np.count_nonzero(~fresh & off))
            # a lost packet leaves the last received state: it never goes back in time
            assert np.all(nb[:, :, 0] >= prev)
        prev = nb[:, :, 0].copy()
    total = delivered + lost
    assert abs(lost / total - loss) < 6 * math.sqrt(loss * (1 - loss) / total)


def test_loss_is_independent_of_latency_and_reproducible():
    def run(seed):
        s = Sensor(SensingParams(neighbour_loss=0.5), np.random.default_rng(seed),
                   n_vehicles=4, dt_s=DT, n_steps=30)  # fmt: skip
        return [s.step(k, np.full((4, 3), float(k)), np.zeros((4, 3))).neighbours
                for k in range(31)]  # fmt: skip

    a, b, c = run(1), run(1), run(2)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=True))


def test_steps_must_come_in_order():
    s = Sensor(SensingParams(), np.random.default_rng(0), n_vehicles=1, dt_s=DT, n_steps=5)
    s.step(0, np.zeros((1, 3)), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="one by one"):
        s.step(2, np.zeros((1, 3)), np.zeros((1, 3)))


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("sensing.position_sigma_m=-0.1", r"sensing\.position_sigma_m: .*>= 0"),
        ("sensing.velocity_sigma_mps=true", r"sensing\.velocity_sigma_mps: "),
        ("sensing.bias_tau_s=0", r"sensing\.bias_tau_s: must be > 0"),
        ("sensing.measurement_rate_hz=0", r"sensing\.measurement_rate_hz: must be > 0"),
        ("sensing.measurement_rate_hz=60", r"sensing\.measurement_rate_hz: 60 Hz is above"),
        ("sensing.neighbour_loss=1", r"sensing\.neighbour_loss: must be a probability"),
        ("sensing.neighbour_latency_s=-1", r"sensing\.neighbour_latency_s: "),
        ("sensing.noise=1", r"sensing\.noise: unknown key"),
    ],
)
def test_bad_sensing_values_are_one_line_errors(override, message):
    with pytest.raises(ScenarioError, match=message) as exc:
        load_scenario("paper-open", overrides=[override])
    assert "\n" not in str(exc.value)


def test_latency_and_loss_refuse_big_swarms():
    with pytest.raises(ScenarioError, match=r"sensing\.neighbour_loss: .*up to 500 vehicles"):
        load_scenario("large-swarm", overrides=["sensing.neighbour_loss=0.1"])


def test_problem_carries_sensing_only_when_not_exact():
    assert build_problem(load_scenario("paper-obstacles")).sensing is None
    noisy = load_scenario("paper-obstacles-noisy")
    prob = build_problem(noisy)
    assert prob.sensing == noisy.sensing.params() and not prob.sensing.exact
    # the noisy scenario is paper-obstacles apart from name, description, sensing and
    # allocation.centre: the allocation study compares allocators on one cost (every method
    # on the centroid); paper-obstacles gives each its preset's reference (MODEL.md sec. 17)
    a = load_scenario("paper-obstacles").model_dump()
    b = noisy.model_dump()
    for key in ("name", "description", "sensing"):
        a.pop(key), b.pop(key)
    assert (a["allocation"].pop("centre"), b["allocation"].pop("centre")) == ("method", "centroid")
    assert a == b


@njit  # not cached: numba's cache would not notice edits of the kernels it inlines
def _compiled_loop(p_hist, v_hist, meas_steps, errors, cursor, held, ring, ring_m, last_rx,
                   rx_step, marks, latency_steps, loss_p, loss_seeds, calls):  # fmt: skip
    """A caller's compiled control loop: the kernels called in order at every step.

    ``calls`` > 1 calls them again at the same step (a loop that returns to
    Python for an allocation and resumes at k).
    """
    n_steps, n = p_hist.shape[0], p_hist.shape[1]
    out_p = np.empty((n_steps, n, 3))
    out_nb = np.empty((n_steps, n, n, 6))
    for k in range(n_steps):
        for _ in range(calls):
            m = measure_state(k, p_hist[k], v_hist[k], meas_steps, errors, cursor, held)
            exchange_states(k, m, held, ring, ring_m, last_rx, rx_step, marks, latency_steps,
                            loss_p, loss_seeds)  # fmt: skip
        out_p[k] = held[:, :3]
        out_nb[k] = last_rx
    return out_p, out_nb


@pytest.mark.parametrize("calls", [1, 2])
def test_the_kernels_run_inside_a_compiled_loop_and_agree_with_the_sensor(calls):
    from dpafsa.sensing import new_state

    params = SensingParams(position_sigma_m=0.3, bias_sigma_m=0.2, measurement_rate_hz=20.0,
                           neighbour_latency_s=0.06, neighbour_loss=0.2)  # fmt: skip
    n, steps = 6, 60
    rng = np.random.default_rng(4)
    p_hist = rng.normal(size=(steps, n, 3)) * 10
    v_hist = rng.normal(size=(steps, n, 3))
    draws = draw_sensing(params, np.random.default_rng(8), n_vehicles=n, dt_s=DT, n_steps=steps)
    st = new_state(draws)
    out_p, out_nb = _compiled_loop(
        p_hist, v_hist, draws.meas_steps, draws.errors, st.cursor, st.held, st.ring, st.ring_m,
        st.last_rx, st.rx_step, st.marks, draws.latency_steps, draws.loss_p, draws.loss_seeds,
        calls,
    )  # fmt: skip
    sensor = Sensor(params, np.random.default_rng(8), n_vehicles=n, dt_s=DT, n_steps=steps)
    for k in range(steps):
        s = sensor.step(k, p_hist[k], v_hist[k])
        np.testing.assert_array_equal(out_p[k], s.p)
        np.testing.assert_array_equal(out_nb[k], s.neighbours)


# ----------------------------------------------------------------------------- compensation
def _constant_velocity(n, k):
    """Vehicle j at step k: p0_j + v_j k DT (exact arithmetic up to one rounding)."""
    p0 = np.array([[100.0 * j, -30.0 * j, 40.0 + j] for j in range(n)])
    vel = np.array([[3.0, 3.0, 0.0], [-2.5, 1.0, 0.5], [0.0, -4.0, 1.0], [1.5, 0.0, -0.5]])[:n]
    return p0 + vel * (k * DT), vel


@pytest.mark.parametrize("rate", [None, 30.0])
@pytest.mark.parametrize("loss", [0.0, 0.3])
def test_extrapolation_sees_a_constant_velocity_neighbour_where_it_is(rate, loss):
    """With latency L (and loss), extrapolate: exact at the receiver's measurement instant;
    none: exactly v * age behind (v L without loss)."""
    lat, n, steps = 5, 4, 80
    common = dict(neighbour_latency_s=lat * DT, neighbour_loss=loss, measurement_rate_hz=rate)
    on = Sensor(SensingParams(**common, neighbour_compensation="extrapolate"),
                np.random.default_rng(3), n_vehicles=n, dt_s=DT, n_steps=steps)  # fmt: skip
    off = Sensor(SensingParams(**common), np.random.default_rng(3), n_vehicles=n, dt_s=DT,
                 n_steps=steps)  # fmt: skip
    meas = set(measurement_steps(on.params, dt_s=DT, n_steps=steps).tolist())
    k_own = 0
    ages = set()
    for k in range(steps + 1):
        p, vel = _constant_velocity(n, k)
        a, b = on.step(k, p, vel), off.step(k, p, vel)
        assert b.age_steps is None  # tracked only with compensation (same loss draws)
        k_own = k if k in meas else k_own  # the receiver's own (held) measurement step
        want, _ = _constant_velocity(n, k_own)
        for i in range(n):
            np.testing.assert_allclose(a.neighbours[i, :, :3], want, rtol=0, atol=1e-12)
            lag = a.age_steps[i][:, None] * DT * vel
            np.testing.assert_allclose(b.neighbours[i, :, :3], want - lag, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(a.neighbours[..., 3:], b.neighbours[..., 3:])
        off_diag = a.age_steps[~np.eye(n, dtype=bool)]
        if loss == 0.0 and rate is None and k >= lat:
            assert np.all(off_diag == lat)  # exact to the step
        assert np.all(np.diag(a.age_steps) == 0) and np.all(off_diag >= 0)
        ages.update(off_diag.tolist())
    assert max(ages) > lat if loss else lat in ages  # lost packets age further


def test_zero_latency_compensation_changes_nothing_bit_for_bit():
    over = ["run.method=hungarian-dp", "sim.t_end_s=20", "sensing.neighbour_latency_s=0",
            "sensing.neighbour_loss=0"]  # fmt: skip
    runs = []
    for comp in ("none", "extrapolate"):
        over_c = [*over, f"sensing.neighbour_compensation={comp}"]
        cfg = load_scenario("paper-obstacles-noisy", overrides=over_c)
        prob = build_problem(cfg, method="hungarian-dp", field=None, rng=None)
        assert prob.sensing is not None and not prob.sensing.compensates  # noise on, no exchange
        runs.append(simulate(prob, rng=np.random.default_rng(2)).trajectory)
    np.testing.assert_array_equal(runs[0].p, runs[1].p)
    np.testing.assert_array_equal(runs[0].slot_of, runs[1].slot_of)


@pytest.mark.parametrize("comp", ["none", "extrapolate"])
def test_chain_lag_is_depth_times_v_latency_and_extrapolation_removes_it(comp):
    """Closed loop, exact sensing but 100 ms latency, constant-velocity leader, Eq. 9 chain:
    at steady state the vehicle d links down the chain lags d |v_0| L (none), or 0."""
    from dpafsa.metrics.formation import formation_error_vectors

    lat = 0.1
    cfg = load_scenario("paper-open", overrides=[
        "run.method=static", "sim.t_end_s=120", f"sensing.neighbour_latency_s={lat}",
        f"sensing.neighbour_compensation={comp}"])  # fmt: skip
    prob = build_problem(cfg, method="static", field=None, rng=None)
    traj = simulate(prob, rng=np.random.default_rng(0)).trajectory
    e = formation_error_vectors(traj)[-1]
    v0 = traj.leader_v[-1]
    depth = np.arange(prob.n_vehicles)  # static allocation: UAV i on slot i, chain order
    want = np.zeros_like(e) if comp == "extrapolate" else -np.outer(depth, v0) * lat
    np.testing.assert_allclose(e, want, rtol=0, atol=1e-9)


def test_compensation_default_is_none_and_bad_values_are_one_line_errors():
    assert SensingParams().neighbour_compensation == "none"
    assert load_scenario("paper-obstacles-noisy").sensing.neighbour_compensation == "none"
    for bad in ("predict", "1", "null"):
        with pytest.raises(ScenarioError) as exc:
            load_scenario("paper-open", overrides=[f"sensing.neighbour_compensation={bad}"])
        msg = str(exc.value)
        assert "sensing.neighbour_compensation: " in msg and "'none' or 'extrapolate'" in msg
        assert "\n" not in msg
    with pytest.raises(ValueError, match=r"^neighbour_compensation: must be one of none, extr"):
        SensingParams(neighbour_compensation="Extrapolate")
