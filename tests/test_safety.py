"""Safety filter (dpafsa.safety) and the random dense scene generator.

Oracles: analytic braking distances (head-on approaches), forward invariance of
{h >= 0} over one held step (hypothesis, through ``DoubleIntegrator.step``), the
KKT conditions and a brute-force grid for the per-vehicle QP, Clarabel as a
second solver, and centralized vs decentralized on symmetric cases.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import nnls

from dpafsa.dynamics import DoubleIntegrator
from dpafsa.fields import ObstacleSet
from dpafsa.safety import (
    FLAG_FALLBACK,
    FLAG_LOST,
    FLAG_MODIFIED,
    FLAG_UNCHANGED,
    N_STATS,
    STAT_FALLBACK,
    STAT_MODIFIED,
    SafetyFilter,
    SafetyParams,
    _qp,
    candidate_pairs,
    filter_decentralized,
)
from dpafsa.safety import barrier as B
from dpafsa.scenario import ScenarioError, build_problem, load_scenario
from dpafsa.scenario.scenes import random_dense_scene

A_MAX, V_MAX, DT, D_MIN = 5.0, 8.0, 0.02, 1.0
PARAMS = SafetyParams(a_max_mps2=A_MAX, v_max_mps=V_MAX, ds_uav_m=1.25, ds_obs_m=1.25, dt_s=DT)
DYN = DoubleIntegrator(V_MAX, A_MAX)
WORLD = ObstacleSet.from_lists(
    spheres=[((0.0, 0.0, 0.0), 2.0)],
    cylinders=[((8.0, 0.0), 1.5, -3.0, 3.0)],
    boxes=[((-4.0, 6.0, -2.0), (3.0, 9.0, 2.0))],
)
# h over one held step may fall below 0 by rounding only: the barrier is exact for braking
# under zero-order hold, and every other term of the one-step error has the safe sign
# (measured worst over 20,000 random states: -4e-15 m/s); see MODEL.md.
H_TOL = 1e-9


def _pair_rate(p, v, i, j) -> float:
    d = p[i] - p[j]
    return float(np.dot(d, v[i] - v[j]) / np.linalg.norm(d))


def barriers(flt: SafetyFilter, p, v, alive) -> dict:
    """{key: (h, e, f(e))} of every barrier in range (pairs once per alive owner)."""
    prm = flt.params.barrier_params(all_pairs=True)
    out = {}
    for i in np.flatnonzero(alive):
        for j in range(len(p)):
            if j == i or (alive[j] and j < i):
                continue
            r = B.pair_barrier(p, v, i, j, alive[j], prm)
            if r[3] != math.inf:
                out[("pair", i, j)] = (r[4], r[3], r[4] - _pair_rate(p, v, i, j))
        for m in range(flt.geom.shape[0]):
            r = B.obstacle_barrier(p, v, i, flt.geom, m, flt.ms, flt.mc, prm)
            if r[3] != math.inf:
                out[("obs", i, m)] = (r[4], r[3], r[4] - float(np.dot(r[:3], v[i])))
    return out


def fly(flt: SafetyFilter | None, p, v, u_fn, steps: int):
    """Closed loop with DoubleIntegrator.step: (min UAV gap, min obstacle gap, fallbacks, p, v)."""
    d_uav = d_obs = math.inf
    n_fb = 0
    for _ in range(steps):
        u = u_fn(p, v)
        if flt is not None:
            res = flt.filter(p, v, u)
            assert np.all(np.isfinite(res.u))
            u, n_fb = res.u, n_fb + res.n_fallback
        p, v, _ = DYN.step(p, v, u, DT)
        if len(p) > 1:
            d_uav = min(d_uav, float(np.linalg.norm(p[0] - p[1])))
        if len(WORLD):
            d_obs = min(d_obs, float(WORLD.distance(p).min()))
    return d_uav, d_obs, n_fb, p, v


# ---------------------------------------------------------------------------- analytic


@pytest.mark.parametrize("mode", ["decentralized", "centralized"])
def test_head_on_at_v_max_stops_short_of_d_min(mode):
    flt = SafetyFilter(PARAMS, None, mode=mode)
    p = np.array([[0.0, 0.0, 50.0], [60.0, 0.0, 50.0]])
    v = np.array([[V_MAX, 0.0, 0.0], [-V_MAX, 0.0, 0.0]])

    def push(p, v):
        return np.array([[A_MAX, 0.0, 0.0], [-A_MAX, 0.0, 0.0]])

    d_uav, _, n_fb, p_end, v_end = fly(flt, p, v, push, 600)
    assert d_uav >= PARAMS.ds_uav_m - 1e-9 > D_MIN
    assert n_fb == 0
    assert np.abs(v_end).max() < 1e-3  # at rest, pressed against the barrier
    # without the filter the same inputs collide (the test can fail)
    d_free, *_ = fly(None, p, v, push, 600)
    assert d_free < D_MIN


def test_head_on_braking_starts_at_the_analytic_distance():
    """Before the filter acts, the pair coasts; it first acts where h reaches the braking curve.

    Closing at 2 v_max with both braking at a_b, h = sqrt(2 (2 a_b) (d - D_s - e0)) - 2 v_max
    is 0 at d* = D_s + e0 + (2 v_max)^2 / (4 a_b); with gamma the filter starts slightly
    earlier (h' >= -gamma h binds while h > 0), never later.
    """
    flt = SafetyFilter(PARAMS, None)
    p = np.array([[0.0, 0.0, 0.0], [60.0, 0.0, 0.0]])
    v = np.array([[V_MAX, 0.0, 0.0], [-V_MAX, 0.0, 0.0]])
    coast = np.zeros((2, 3))
    d_star = PARAMS.ds_uav_m + 0.05 + (2 * V_MAX) ** 2 / (4 * PARAMS.a_brake_mps2)
    first = None
    for _ in range(400):
        res = flt.filter(p, v, coast)
        if res.n_modified and first is None:
            first = float(np.linalg.norm(p[0] - p[1]))
        p, v, _ = DYN.step(p, v, res.u, DT)
    assert first is not None
    assert d_star <= first <= d_star + 2 * V_MAX * 2.0  # within 1 s of closing: the gamma lead
    assert np.linalg.norm(p[0] - p[1]) >= PARAMS.ds_uav_m - 1e-9


@pytest.mark.parametrize(
    "start, direction",
    [
        ((-20.0, 0.0, 0.0), (1.0, 0.0, 0.0)),  # sphere
        ((8.0, -20.0, 0.0), (0.0, 1.0, 0.0)),  # cylinder side
        ((8.0, 0.0, 20.0), (0.0, 0.0, -1.0)),  # cylinder cap
        ((0.0, 25.0, 0.0), (0.0, -1.0, 0.0)),  # box face
        ((-20.0, 25.0, 0.0), (1.0, -1.0, 0.0)),  # towards a box edge
    ],
)
def test_obstacle_approach_at_v_max_keeps_ds(start, direction):
    flt = SafetyFilter(PARAMS, WORLD)
    dirn = np.asarray(direction) / np.linalg.norm(direction)
    p = np.array([start], dtype=float)
    v = V_MAX * dirn[None, :]

    def push(p, v):
        return A_MAX * dirn[None, :]

    _, d_obs, n_fb, *_ = fly(flt, p, v, push, 500)
    assert d_obs >= PARAMS.ds_obs_m - 1e-9 > D_MIN
    assert n_fb == 0


# ---------------------------------------------------------------------------- invariance


def _speed_capped(v):
    s = np.linalg.norm(v, axis=1, keepdims=True)
    return v * np.minimum(1.0, V_MAX / np.maximum(s, 1e-300))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 4),
    spread=st.floats(2.0, 12.0),
    speed=st.floats(0.0, V_MAX),
    gain=st.floats(0.0, 20.0),
    closeness=st.floats(0.7, 1.0),
)
def test_forward_invariance_over_one_step(seed, n, spread, speed, gain, closeness):
    """h_k >= 0 for every barrier and a non-fallback input => h_{k+1} >= -H_TOL.

    States are pulled onto the boundary: each vehicle's velocity is scaled so that its most
    critical barrier starts near h = 0, where the discretisation matters.
    """
    rng = np.random.default_rng(seed)
    flt = SafetyFilter(PARAMS, WORLD)
    p = rng.uniform(-spread, spread, size=(n, 3)) + np.array([3.0, 3.0, 0.0])
    v = _speed_capped(speed * rng.normal(size=(n, 3)))
    alive = rng.random(n) > 0.25
    v[~alive] = 0.0
    h0 = barriers(flt, p, v, alive)
    assume(h0 and all(e >= 0.0 for _, e, _ in h0.values()))
    # scale all velocities by lam (every rate s scales by lam): the first barrier to reach
    # h = 0 does so at lam* = min f / -s; take lam = closeness * lam*
    rates = [(f, h - f) for h, _, f in h0.values() if h - f < 0.0]
    if rates:
        lam = closeness * min(f / -s for f, s in rates)
        top = np.linalg.norm(v, axis=1).max()
        v = v * min(lam, V_MAX / top)  # stay within v_max (then short of the boundary)
        h0 = barriers(flt, p, v, alive)
    assume(all(h >= 0.0 for h, _, _ in h0.values()))
    # push on along the velocity (into whatever the vehicle approaches), plus noise
    heading = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-9)
    u = gain * (heading + 0.5 * rng.normal(size=(n, 3)))
    res = flt.filter(p, v, u, alive)
    assume(res.n_fallback == 0)
    p1, v1, _ = DYN.step(p, v, res.u, DT)
    p1[~alive], v1[~alive] = p[~alive], 0.0  # lost vehicles stand still (sim.simulate)
    h1 = barriers(flt, p1, v1, alive)
    for key, (h, _e, _f) in h1.items():
        if key in h0:
            assert h >= -H_TOL, (key, h0[key], h)


@settings(max_examples=200, deadline=None)
@given(
    e=st.floats(0.0, 14.0),
    frac=st.floats(0.0, 1.0),
    tangential=st.floats(0.0, 5.0),
    push=st.floats(0.0, 50.0),
)
def test_forward_invariance_on_the_boundary(e, frac, tangential, push):
    """A vehicle driven into a wall at h = frac * (its largest safe approach speed)."""
    flt = SafetyFilter(PARAMS, ObstacleSet.from_lists(boxes=[((0, -50, -50), (10, 50, 50))]))
    a, e0 = PARAMS.a_brake_mps2, 0.05
    f = math.sqrt(2 * a * (e - e0)) if e >= 2 * e0 else math.sqrt(a / (2 * e0)) * e
    approach = min(f * (1.0 - frac), V_MAX)
    p = np.array([[-PARAMS.ds_obs_m - e, 0.0, 0.0]])
    v = _speed_capped(np.array([[approach, tangential, 0.0]]))
    res = flt.filter(p, v, np.array([[push, 0.0, 0.0]]))
    assert res.n_fallback == 0
    p1, v1, _ = DYN.step(p, v, res.u, DT)
    ((h, e1, _),) = barriers(flt, p1, v1, np.ones(1, bool)).values()
    assert h >= -H_TOL and e1 >= -1e-9


# ---------------------------------------------------------------------------- the QP


def _random_qp(rng, k):
    rows = rng.normal(size=(k, 3))
    rows /= np.linalg.norm(rows, axis=1, keepdims=True)
    b = rng.normal(size=k) * 2.0
    y = rng.normal(size=3) * 6.0
    return rows, b, y


def _kkt_residual(x, y, rows, b, radius):
    """Least residual of y - x = rows_A^T lam + mu x with lam, mu >= 0 over the active set."""
    act = rows @ x - b > -1e-7
    cols = [rows[act].T]
    if abs(np.linalg.norm(x) - radius) < 1e-7:
        cols.append(x[:, None])
    mat = np.hstack(cols) if cols else np.zeros((3, 0))
    if mat.shape[1] == 0:
        return float(np.linalg.norm(y - x))
    _, res = nnls(mat, y - x)
    return res


def test_qp_satisfies_kkt_and_beats_a_grid():
    rng = np.random.default_rng(7)
    radius = 5.0
    grid1 = np.linspace(-radius, radius, 41)
    grid = np.stack(np.meshgrid(grid1, grid1, grid1, indexing="ij"), -1).reshape(-1, 3)
    grid = grid[np.linalg.norm(grid, axis=1) <= radius]
    step = grid1[1] - grid1[0]
    n_solved = n_empty = 0
    for trial in range(300):
        k = int(rng.integers(1, 7))
        rows, b, y = _random_qp(rng, k)
        x = np.empty(3)
        status = _qp.project_polyhedron_ball(y, rows, b, k, radius, 1e-12, x)
        feas = np.all(grid @ rows.T <= b, axis=1)
        if status != _qp.QP_OK:
            n_empty += 1
            # no grid point is feasible (up to the grid's resolution)
            slack = step * math.sqrt(3)
            assert not np.any(np.all(grid @ rows.T <= b - slack, axis=1)), trial
            continue
        n_solved += 1
        assert np.all(rows @ x <= b + 1e-9) and np.linalg.norm(x) <= radius + 1e-9
        assert _kkt_residual(x, y, rows, b, radius) < 1e-7, trial
        if feas.any():
            best = np.linalg.norm(grid[feas] - y, axis=1).min()
            assert np.linalg.norm(x - y) <= best + 1e-12, trial
    assert n_solved > 100 and n_empty > 10  # both branches exercised


def test_qp_agrees_with_clarabel():
    import clarabel
    import scipy.sparse as sp

    rng = np.random.default_rng(11)
    radius = 5.0
    n_cmp = 0
    for _ in range(100):
        k = int(rng.integers(1, 9))
        rows, b, y = _random_qp(rng, k)
        x = np.empty(3)
        if _qp.project_polyhedron_ball(y, rows, b, k, radius, 1e-12, x) != _qp.QP_OK:
            continue
        a = sp.vstack([sp.csc_matrix(rows), sp.csc_matrix(np.vstack([np.zeros(3), -np.eye(3)]))])
        cones = [clarabel.NonnegativeConeT(k), clarabel.SecondOrderConeT(4)]
        s = clarabel.DefaultSettings()
        s.verbose = False
        sol = clarabel.DefaultSolver(
            sp.identity(3, format="csc"), -y, a.tocsc(), np.r_[b, radius, 0, 0, 0], cones, s
        ).solve()
        assert str(sol.status) == "Solved"
        # the interior-point answer stops ~1e-8 inside the ball, where the objective is flat
        # along the sphere, so the points agree to ~1e-4 and ours is never worse
        np.testing.assert_allclose(x, sol.x, atol=1e-3)
        assert np.linalg.norm(x - y) <= np.linalg.norm(np.asarray(sol.x) - y) + 1e-12
        n_cmp += 1
    assert n_cmp > 40


# ---------------------------------------------------------------------------- filter contract


def test_safe_nominal_input_is_returned_bit_for_bit():
    flt = SafetyFilter(PARAMS, WORLD)
    rng = np.random.default_rng(3)
    p = np.array([[40.0, 40.0, 0.0], [60.0, 40.0, 0.0], [40.0, 70.0, 0.0]])
    v = np.array([[-1.0, 0.0, 0.0], [1.0, 0.5, 0.0], [0.0, 0.3, 0.2]])
    u = rng.normal(size=(3, 3)) * 9.0  # even above a_max: the dynamics saturate it alike
    for mode in ("decentralized", "centralized"):
        res = SafetyFilter(PARAMS, WORLD, mode=mode).filter(p, v, u)
        assert res.u.tobytes() == u.tobytes()
        assert res.n_modified == 0 and np.all(res.flags == FLAG_UNCHANGED)
    # in range but not pressing: the barriers exist and are satisfied
    p2 = np.array([[-6.0, 0.0, 0.0], [-6.0, 8.0, 0.0]])
    v2 = np.array([[-2.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    u2 = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    res = flt.filter(p2, v2, u2)
    assert res.u.tobytes() == u2.tobytes() and res.n_modified == 0


def test_unsafe_nominal_is_modified_minimally():
    flt = SafetyFilter(PARAMS, WORLD)
    p = np.array([[-9.0, 0.0, 0.0]])  # 7 m from the sphere, closing at 5 m/s: h = 0.34 m/s
    v = np.array([[5.0, 0.0, 0.0]])
    u = np.array([[3.0, 2.0, 0.0]])
    res = flt.filter(p, v, u)
    assert res.flags[0] == FLAG_MODIFIED and res.n_modified == 1
    assert res.u[0, 0] < u[0, 0]  # brakes along the gradient (-x) ...
    assert res.u[0, 1] == pytest.approx(2.0, abs=1e-9)  # ... and keeps the free direction
    assert np.linalg.norm(res.u[0]) <= A_MAX + 1e-9
    assert res.max_change_mps2 == pytest.approx(np.linalg.norm(res.u[0] - u[0]))


@pytest.mark.parametrize("mode", ["decentralized", "centralized"])
def test_infeasible_starts_take_the_fallback_and_never_nan(mode):
    flt = SafetyFilter(PARAMS, WORLD, mode=mode)
    # inside the obstacle margin (0.5 m from the sphere surface), and a pair 0.3 m apart
    p = np.array([[2.5, 0.0, 0.0], [30.0, 30.0, 0.0], [30.3, 30.0, 0.0]])
    v = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    res = flt.filter(p, v, np.zeros((3, 3)))
    assert np.all(res.flags == FLAG_FALLBACK) and res.n_fallback == 3
    np.testing.assert_allclose(res.u[0], [A_MAX, 0.0, 0.0])  # away from the sphere
    np.testing.assert_allclose(res.u[1], [-A_MAX, 0.0, 0.0])  # away from each other
    np.testing.assert_allclose(res.u[2], [A_MAX, 0.0, 0.0])
    # a rule breaker: a neighbour rams vehicle 0 faster than half a budget can absorb
    p = np.array([[50.0, 50.0, 0.0], [52.0, 50.0, 0.0]])
    v = np.array([[0.0, 0.0, 0.0], [-V_MAX, 0.0, 0.0]])
    res = flt.filter(p, v, np.zeros((2, 3)))
    assert res.n_fallback >= 1 and np.all(np.isfinite(res.u))
    # degenerate geometry: coincident vehicles, a vehicle at a sphere centre
    p = np.array([[0.0, 0.0, 0.0], [20.0, 20.0, 20.0], [20.0, 20.0, 20.0]])
    res = flt.filter(p, np.zeros((3, 3)), np.ones((3, 3)))
    assert np.all(np.isfinite(res.u)) and res.n_fallback == 3
    assert np.allclose(np.linalg.norm(res.u, axis=1), A_MAX)


def test_lost_vehicles_keep_their_input_and_count_as_standing():
    flt = SafetyFilter(PARAMS, None)
    p = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]])
    v = np.array([[V_MAX * 0.5, 0.0, 0.0], [0.0, 0.0, 0.0]])
    u = np.array([[A_MAX, 0.0, 0.0], [7.0, 7.0, 7.0]])
    res = flt.filter(p, v, u, np.array([True, False]))
    assert res.flags[1] == FLAG_LOST and res.u[1].tobytes() == u[1].tobytes()
    assert res.flags[0] == FLAG_MODIFIED and res.u[0, 0] < 0  # brakes alone, full budget


def test_kernel_interface_accumulates_stats():
    flt = SafetyFilter(PARAMS, WORLD)
    geom, ms, mc, prm = flt.kernel_args(2)
    p = np.array([[-9.0, 0.0, 0.0], [40.0, 40.0, 0.0]])
    v = np.array([[5.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    u_nom = np.array([[3.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    u_out, flags, stats = np.empty((2, 3)), np.empty(2, np.int64), np.zeros(N_STATS)
    pairs = np.zeros((0, 2), np.int64)
    alive = np.ones(2, bool)
    for _ in range(2):
        filter_decentralized(p, v, u_nom, alive, geom, ms, mc, prm, pairs, u_out, flags, stats)
    assert stats[STAT_MODIFIED] == 2 and stats[STAT_FALLBACK] == 0
    np.testing.assert_array_equal(u_out, flt.filter(p, v, u_nom).u)


def test_kdtree_pairs_equal_all_pairs():
    rng = np.random.default_rng(5)
    n = 200
    p = rng.uniform(0, 150, size=(n, 3))
    v = _speed_capped(rng.normal(size=(n, 3)) * 4)
    u = rng.normal(size=(n, 3)) * 5
    alive = rng.random(n) > 0.1
    a = SafetyFilter(PARAMS, WORLD, pairs="all").filter(p, v, u, alive)
    b = SafetyFilter(PARAMS, WORLD, pairs="kdtree").filter(p, v, u, alive)
    np.testing.assert_array_equal(a.flags, b.flags)
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-12)
    assert a.n_modified > 0
    assert candidate_pairs(p, alive, 10.0).shape[1] == 2


@pytest.mark.parametrize(
    "p, v, u, alive",
    [
        # symmetric head-on pair, symmetric nominal
        ([[0, 30, 0], [20, 30, 0]], [[6, 0, 0], [-6, 0, 0]], [[3, 1, 0], [-3, -1, 0]], [1, 1]),
        # a vehicle and a lost (standing) neighbour
        ([[0, 30, 0], [12, 30, 0]], [[6, 1, 0], [0, 0, 0]], [[5, 0, 0], [0, 0, 0]], [1, 0]),
        # one vehicle towards the sphere of WORLD
        ([[-9, 0.5, 0], [60, 60, 0]], [[5, 0, 0], [0, 0, 0]], [[2, 0, 1], [0, 0, 0]], [1, 1]),
    ],
)
def test_centralized_agrees_with_decentralized(p, v, u, alive):
    p, v, u = (np.asarray(x, float) for x in (p, v, u))
    alive = np.asarray(alive, bool)
    dec = SafetyFilter(PARAMS, WORLD).filter(p, v, u, alive)
    cen = SafetyFilter(PARAMS, WORLD, mode="centralized").filter(p, v, u, alive)
    assert cen.status == "ok" and dec.n_modified >= 1
    np.testing.assert_allclose(cen.u, dec.u, atol=1e-5)


def test_params_errors_name_the_field():
    base = {"a_max_mps2": 5.0, "v_max_mps": 8.0, "ds_uav_m": 1.25, "ds_obs_m": 1.25, "dt_s": 0.02}
    for field, bad in [
        ("a_max_mps2", 0.0),
        ("gamma_per_s", 80.0),
        ("brake_fraction", 1.5),
        ("range_uav_m", 2.0),
        ("slack_m", -1.0),
        ("linear_zone_m", 1e-5),
        ("v_max_mps", float("nan")),
    ]:
        with pytest.raises(ValueError, match=f"^{field}: "):
            SafetyParams(**{**base, field: bad})
    with pytest.raises(ValueError, match="^mode: "):
        SafetyFilter(PARAMS, mode="joint")


# ---------------------------------------------------------------------------- scenario


def test_scenario_switch_defaults_off_and_builds_the_filter():
    assert build_problem(load_scenario("paper-obstacles")).safety is None
    cfg = load_scenario(
        "paper-obstacles", overrides=["safety.filter=centralized", "safety.margin_obs_m=0.5"]
    )
    flt = build_problem(cfg).safety
    assert isinstance(flt, SafetyFilter) and flt.mode == "centralized"
    assert flt.params.ds_obs_m == cfg.safety.d_min_m + 0.5
    assert flt.geom.shape[0] == len(build_problem(cfg).obstacles)
    with pytest.raises(ScenarioError, match=r"safety\.gamma_per_s: .*allowed"):
        load_scenario(
            "paper-open", overrides=["safety.filter=decentralized", "safety.gamma_per_s=99.0"]
        )
    with pytest.raises(ScenarioError, match=r"safety\.filter: .*allowed: 'none'"):
        load_scenario("paper-open", overrides=["safety.filter=on"])


# ---------------------------------------------------------------------------- scenes


def test_dense_scene_is_seeded_dense_and_clear_of_the_starts():
    a = random_dense_scene(np.random.default_rng(42), density_per_ha=40.0)
    b = random_dense_scene(np.random.default_rng(42), density_per_ha=40.0)
    c = random_dense_scene(np.random.default_rng(43), density_per_ha=40.0)
    assert a.n_requested == 40 and a.n_placed == 40 and len(a.obstacles) == 40
    for attr in ("spheres_c", "cyl_c", "box_lo"):
        assert np.array_equal(getattr(a.obstacles, attr), getattr(b.obstacles, attr))
    assert not np.array_equal(a.obstacles.cyl_c, c.obstacles.cyl_c)
    assert set(a.obstacles.kinds()) == {"sphere", "cylinder", "box"}
    assert a.obstacles.distance(a.starts).min() >= 8.0
    lo, hi = a.obstacles.bounding_boxes()
    gap = np.maximum(lo[:, None] - hi[None], lo[None] - hi[:, None]).max(axis=2)
    np.fill_diagonal(gap, np.inf)
    assert gap.min() >= 3.0
    sparse = random_dense_scene(np.random.default_rng(42), density_per_ha=10.0)
    assert sparse.n_requested == 10 < a.n_requested
    crowded = random_dense_scene(np.random.default_rng(0), density_per_ha=5000.0, max_draws=20)
    assert 0 < crowded.n_placed < crowded.n_requested  # stops when no free spot is left
    with pytest.raises(ValueError, match="^density_per_ha: "):
        random_dense_scene(np.random.default_rng(0), density_per_ha=-1.0)


@pytest.mark.parametrize("mode", ["decentralized", "centralized"])
def test_filter_keeps_a_swarm_clear_in_a_dense_scene(mode):
    """Eight vehicles pushed at full input through a dense scene: no contact, no d_min breach."""
    scene = random_dense_scene(np.random.default_rng(1), density_per_ha=60.0)
    flt = SafetyFilter(PARAMS, scene.obstacles, mode=mode)
    goal = np.array([140.0, 140.0, 10.0])
    p, v = scene.starts.copy(), np.zeros_like(scene.starts)
    d_uav = d_obs = math.inf
    for _ in range(1500 if mode == "decentralized" else 300):
        err = goal - p
        u = 2.0 * err / np.maximum(np.linalg.norm(err, axis=1, keepdims=True), 1e-9) * A_MAX - v
        res = flt.filter(p, v, u)
        p, v, _ = DYN.step(p, v, res.u, DT)
        dd = np.linalg.norm(p[:, None] - p[None], axis=2) + np.eye(len(p)) * 1e9
        d_uav = min(d_uav, dd.min())
        d_obs = min(d_obs, scene.obstacles.distance(p).min())
    assert d_uav >= D_MIN and d_obs >= D_MIN
