"""Double integrator (Eq. 1), saturation, Eq. 8 consensus, topologies: analytic oracles."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.linalg import expm

from dpafsa.control.consensus import ConsensusGains, consensus_input, vehicle_of_slot
from dpafsa.dynamics import DoubleIntegrator, saturate_norm
from dpafsa.formation import PAPER_SQUARE, make_slots, make_topology


def test_step_matches_closed_form_below_limits():
    dyn = DoubleIntegrator(v_max_mps=100.0, a_max_mps2=100.0)
    rng = np.random.default_rng(1)
    p0, v0, u = rng.normal(size=(5, 3)), rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    p, v, dt, k = p0, v0, 0.01, 250
    for _ in range(k):
        p, v, _ = dyn.step(p, v, u, dt)
    t = k * dt
    np.testing.assert_allclose(p, p0 + v0 * t + 0.5 * u * t * t, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(v, v0 + u * t, rtol=1e-12, atol=1e-12)


def test_acceleration_saturation_preserves_direction():
    dyn = DoubleIntegrator(v_max_mps=50.0, a_max_mps2=2.0)
    u = np.array([[30.0, 40.0, 0.0], [0.1, 0.0, 0.0]])
    _, v, u_app = dyn.step(np.zeros((2, 3)), np.zeros((2, 3)), u, 0.1)
    np.testing.assert_allclose(np.linalg.norm(u_app[0]), 2.0)
    np.testing.assert_allclose(u_app[0] / 2.0, [0.6, 0.8, 0.0])
    np.testing.assert_array_equal(u_app[1], u[1])
    np.testing.assert_allclose(v, u_app * 0.1)


def test_speed_limit_is_exact_and_consistent():
    dyn = DoubleIntegrator(v_max_mps=3.0, a_max_mps2=10.0)
    p, v = np.zeros((1, 3)), np.array([[2.9, 0.0, 0.0]])
    p1, v1, u = dyn.step(p, v, np.array([[10.0, 0.0, 0.0]]), 0.1)
    np.testing.assert_allclose(np.linalg.norm(v1), 3.0, rtol=1e-12)
    np.testing.assert_allclose(v1, v + u * 0.1, rtol=1e-12)  # a consistent ZOH triple
    np.testing.assert_allclose(p1, p + v * 0.1 + 0.5 * u * 0.01, rtol=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    arrays(np.float64, (6, 3), elements=st.floats(-50, 50)),
    arrays(np.float64, (6, 3), elements=st.floats(-100, 100)),
)
def test_limits_hold_for_any_input(v, u):
    dyn = DoubleIntegrator(v_max_mps=8.0, a_max_mps2=4.0)
    v = saturate_norm(v, 8.0)
    _, v1, u1 = dyn.step(np.zeros((6, 3)), v, u, 0.05)
    assert np.all(np.linalg.norm(u1, axis=1) <= 4.0 * (1 + 1e-9))
    assert np.all(np.linalg.norm(v1, axis=1) <= 8.0 * (1 + 1e-9))


def test_invalid_limits_rejected():
    with pytest.raises(ValueError, match="v_max_mps"):
        DoubleIntegrator(v_max_mps=0.0, a_max_mps2=1.0)
    with pytest.raises(ValueError, match="a_max_mps2"):
        DoubleIntegrator(v_max_mps=1.0, a_max_mps2=float("nan"))


def test_chain_topology_is_eq9():
    topo = make_topology("chain", 8)
    a = topo.adjacency()
    expected = np.zeros((8, 8))
    for k in range(1, 8):
        expected[k, k - 1] = 1.0
    np.testing.assert_array_equal(a, expected)
    assert topo.pinned.tolist() == [True] + [False] * 7


def test_unrooted_topology_rejected():
    m = np.zeros((3, 3))
    m[2, 1] = m[1, 2] = 1
    with pytest.raises(ValueError, match="cannot be reached"):
        make_topology("matrix", 3, matrix=m, pinned=[True, False, False])


@pytest.mark.parametrize("kind", ["chain", "all-pinned", "ring", "complete"])
def test_consensus_converges_to_leader_relative_slots(kind):
    """Small errors, no saturation, no field: the closed loop is linear,
    e'' = -k1 (L + A0) e - k2 e', so its exact solution is a matrix exponential."""
    n, k1, k2 = 8, 0.3, 1.1
    topo = make_topology(kind, n)
    gains = ConsensusGains(k1, k2, 0.0)
    rng = np.random.default_rng(3)
    slot_of = rng.permutation(n).astype(np.int64)  # neighbours follow the assignment
    offsets = PAPER_SQUARE[slot_of]
    lv = np.array([3.0, 3.0, 0.0])
    e0 = rng.normal(0, 0.5, size=(n, 3))
    ve0 = rng.normal(0, 0.1, size=(n, 3))
    p, v = offsets + e0, lv + ve0
    dyn = DoubleIntegrator(v_max_mps=100.0, a_max_mps2=100.0)
    dt, steps = 0.004, 10000
    for k in range(steps):
        u = consensus_input(
            p, v, offsets, slot_of, lv * (k * dt), lv, topo, gains, np.zeros((n, 3)), 100.0
        )
        p, v, _ = dyn.step(p, v, u, dt)
    t_end = steps * dt
    lap = topo.laplacian() + np.diag(topo.pinned.astype(float))  # rows/cols are slots
    m = np.block([[np.zeros((n, n)), np.eye(n)], [-k1 * lap, -k2 * np.eye(n)]])
    inv = vehicle_of_slot(slot_of, n)  # vehicle in each slot
    z = expm(m * t_end) @ np.concatenate([e0[inv], ve0[inv]])
    e_exact = np.empty((n, 3))
    e_exact[inv] = z[:n]
    e_sim = p - (lv * t_end + offsets)
    np.testing.assert_allclose(e_sim, e_exact, atol=5e-3 * np.abs(e0).max())
    assert np.max(np.abs(e_sim)) < 0.05 * np.max(np.abs(e0))


def test_orphan_vehicle_pinned_after_loss():
    topo = make_topology("chain", 4)
    gains = ConsensusGains(1.0, 1.0, 0.0)
    slot_of = np.array([-1, 1, 2, 3])  # vehicle in slot 0 lost: slot 1 lost its sender
    p = np.zeros((4, 3))
    offsets = make_slots("line", 4)[np.maximum(slot_of, 0)]
    p[1] = offsets[1] + [1.0, 0.0, 0.0]
    p[2:] = offsets[2:]
    u = consensus_input(
        p,
        np.zeros((4, 3)),
        offsets,
        slot_of,
        np.zeros(3),
        np.zeros(3),
        topo,
        gains,
        np.zeros((4, 3)),
        10.0,
    )
    np.testing.assert_allclose(u[1], [-1.0, 0.0, 0.0])  # pulled to its slot by the leader term
    np.testing.assert_array_equal(u[0], 0.0)


def test_slot_shapes():
    for shape in ("line", "wedge", "circle", "grid"):
        s = make_slots(shape, 7, spacing_m=10.0)
        assert s.shape == (7, 3)
        d = np.linalg.norm(s[:, None] - s[None], axis=2) + np.eye(7) * 1e9
        assert d.min() >= 10.0 - 1e-9
    with pytest.raises(ValueError, match="paper-square"):
        make_slots("paper-square", 5)
    with pytest.raises(ValueError, match="allowed"):
        make_slots("hexagon", 5)


def test_vehicle_at_top_speed_can_turn():
    """Regression: clipping the input along its own direction froze a vehicle at v_max."""
    dyn = DoubleIntegrator(v_max_mps=10.0, a_max_mps2=5.0)
    p, v = np.zeros((1, 3)), np.array([[10.0, 0.0, 0.0]])
    for _ in range(100):  # push sideways-forward for 2 s
        p, v, u = dyn.step(p, v, np.array([[3.0, 4.0, 0.0]]), 0.02)
        assert np.linalg.norm(v) <= 10.0 * (1 + 1e-12)
    assert v[0, 1] > 5.0  # it turned towards +y
