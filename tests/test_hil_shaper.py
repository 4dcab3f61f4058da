"""The companion's setpoint shaper (dpafsa.hil.companion.shaper): pure, no sockets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dpafsa.hil.companion.shaper import (
    CLIP_MARGIN,
    SetpointShaper,
    guard_setpoints,
    lead_time_s,
)

DT = 0.02


def test_guard_holds_nonfinite_rows_and_scales_fast_ones_onto_v_max() -> None:
    v = np.array([[1.0, 2.0, 0.0], [np.nan, 0.0, 0.0], [30.0, 40.0, 0.0], [0.0, 0.0, -np.inf]])
    out, nonfinite, clipped = guard_setpoints(v, 10.0)
    assert nonfinite.tolist() == [False, True, False, True]
    assert clipped.tolist() == [False, False, True, False]
    np.testing.assert_array_equal(out[0], v[0])
    np.testing.assert_array_equal(out[[1, 3]], 0.0)
    assert np.linalg.norm(out[2]) == pytest.approx(10.0 * (1 - CLIP_MARGIN), rel=1e-15)
    np.testing.assert_allclose(out[2] / np.linalg.norm(out[2]), [0.6, 0.8, 0.0])


@settings(max_examples=100, deadline=None)
@given(
    st.lists(
        st.tuples(*[st.one_of(st.floats(-1e6, 1e6), st.sampled_from([math.nan, math.inf]))] * 3),
        min_size=1,
        max_size=20,
    )
)
def test_guard_output_is_always_finite_and_within_v_max(rows) -> None:
    out, _, _ = guard_setpoints(np.array(rows), 8.0)
    assert np.isfinite(out).all()
    assert (np.linalg.norm(out, axis=1) <= 8.0).all()


def test_lead_time_stretches_for_a_lagging_velocity_loop() -> None:
    assert lead_time_s(DT, 0.0) == DT
    tau = 0.1
    assert lead_time_s(DT, tau) == pytest.approx(DT / (1 - math.exp(-DT / tau)))
    # what a first-order loop covers in one step of the stretched lead is exactly u * dt
    assert lead_time_s(DT, tau) * (1 - math.exp(-DT / tau)) == pytest.approx(DT)


def test_measured_mode_steps_from_the_measured_velocity() -> None:
    sh = SetpointShaper(mode="measured", v_max_mps=10.0, vel_tau_s=0.0)
    v = np.array([[1.0, 0.0, 0.0]])
    u = np.array([[0.0, 2.0, 0.0]])
    np.testing.assert_allclose(sh.velocity_setpoints(v, u, DT, np.ones(1, bool)), v + u * DT)


def test_integrated_mode_keeps_the_average_acceleration_equal_to_u() -> None:
    """A vehicle that follows its setpoints one step late gains u * dt per step, less
    the slow pull towards the measurement: exactly ``u dt exp(-dt / ref_tau)``."""
    sh = SetpointShaper(mode="integrated", v_max_mps=50.0, ref_tau_s=5.0, ref_max_dev_mps=2.0)
    u = np.array([[1.0, -0.5, 0.25]])
    v = np.zeros((1, 3))
    alive = np.ones(1, bool)
    for _ in range(100):
        v = sh.velocity_setpoints(v, u, DT, alive)
    np.testing.assert_allclose(v, 100 * DT * u * math.exp(-DT / 5.0), rtol=1e-9)


def test_integrated_reference_never_leaves_the_measurement_by_more_than_its_limit() -> None:
    sh = SetpointShaper(mode="integrated", v_max_mps=50.0, ref_tau_s=5.0, ref_max_dev_mps=2.0)
    v = np.zeros((2, 3))  # a vehicle that does not move at all
    u = np.array([[10.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    for _ in range(200):
        out = sh.velocity_setpoints(v, u, DT, np.ones(2, bool))
        assert np.linalg.norm(out - v, axis=1).max() <= 2.0 + 1e-12
    assert np.linalg.norm(out[0]) == pytest.approx(2.0)
    np.testing.assert_array_equal(out[1], 0.0)


def test_unknown_mode_is_refused_with_the_option_name() -> None:
    with pytest.raises(ValueError, match="--setpoint must be integrated or measured"):
        SetpointShaper(mode="magic", v_max_mps=1.0)


def _numpy_reference_step(ref, v, u, held_s, alive, *, ref_tau_s, max_dev, v_max):
    """The integrated reference's definition in NumPy, one array operation at a time
    (the shaper's own form before its compiled loop; differential oracle)."""
    fresh = ~alive | ~np.isfinite(ref).all(axis=1)
    ref[fresh] = v[fresh]
    ref += u * held_s
    ref += (1.0 - math.exp(-held_s / ref_tau_s)) * (v - ref)
    dev = ref - v
    n = np.linalg.norm(dev, axis=1, keepdims=True)
    ref[:] = np.where(n > max_dev, v + dev * (max_dev / np.maximum(n, 1e-12)), ref)
    sp = np.linalg.norm(ref, axis=1, keepdims=True)
    ref[:] = np.where(sp > v_max, ref * (v_max / np.maximum(sp, 1e-12)), ref)
    return ref.copy()


_f = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(
    n=st.integers(1, 9),
    steps=st.lists(
        st.tuples(
            st.lists(_f, min_size=27, max_size=27),  # v (9, 3)
            st.lists(st.one_of(_f, st.just(math.nan)), min_size=27, max_size=27),  # u
            st.lists(st.booleans(), min_size=9, max_size=9),  # alive
            st.sampled_from([DT, 2 * DT, 3 * DT, 0.013]),
        ),
        min_size=1,
        max_size=6,
    ),
    limits=st.tuples(st.floats(0.1, 5.0), st.floats(0.5, 30.0), st.floats(0.5, 20.0)),
)
def test_integrated_mode_is_its_numpy_definition_bit_for_bit(n, steps, limits) -> None:
    """The compiled reference step gives the NumPy formulation's bits, NaN inputs
    (a controller NaN restarts the row from the measurement) and clipping included."""
    max_dev, v_max, tau = limits
    sh = SetpointShaper(mode="integrated", v_max_mps=v_max, ref_tau_s=tau, ref_max_dev_mps=max_dev)
    ref = None
    for vv, uu, aa, held in steps:
        v = np.array(vv).reshape(9, 3)[:n] / 10.0
        u = np.array(uu).reshape(9, 3)[:n]
        alive = np.array(aa)[:n]
        got = sh.velocity_setpoints(v, u, held, alive)
        ref = v.copy() if ref is None else ref
        want = _numpy_reference_step(
            ref, v, u, held, alive, ref_tau_s=tau, max_dev=max_dev, v_max=v_max
        )
        np.testing.assert_array_equal(got, want)
