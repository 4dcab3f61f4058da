"""Metrics on hand-made trajectories with analytically known answers."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest
from scipy.spatial.distance import pdist

from dpafsa.metrics import (
    SUMMARY_KEYS,
    compute_metrics,
    convergence_times,
    formation_error,
    obstacle_separation,
    uav_separation,
)
from dpafsa.types import Status, Trajectory


class FakeSpheres:
    """Minimal obstacle set: spheres with a signed surface distance, as ObstacleSet."""

    def __init__(self, centres, radii):
        self.spheres_c = np.asarray(centres, dtype=float).reshape(-1, 3)
        self.spheres_r = np.asarray(radii, dtype=float).reshape(-1)

    def __len__(self) -> int:
        return self.spheres_r.size

    def distance(self, p: np.ndarray) -> np.ndarray:
        d = np.linalg.norm(p[:, None, :] - self.spheres_c[None, :, :], axis=2)
        return d - self.spheres_r[None, :]


def make_traj(p, *, t=None, leader_p=None, slots=None, slot_of=None, alive=None, u=None):
    """Trajectory from positions (T, N, 3); defaults: leader at 0, slot i at 0, all alive."""
    p = np.asarray(p, dtype=float)
    n_t, n, _ = p.shape
    t = np.arange(n_t, dtype=float) if t is None else np.asarray(t, dtype=float)
    leader_p = np.zeros((n_t, 3)) if leader_p is None else np.asarray(leader_p, dtype=float)
    slots = np.zeros((n, 3)) if slots is None else np.asarray(slots, dtype=float)
    alive = np.ones((n_t, n), dtype=bool) if alive is None else np.asarray(alive, dtype=bool)
    if slot_of is None:
        slot_of = np.tile(np.arange(n, dtype=np.int64), (n_t, 1))
    slot_of = np.where(alive, slot_of, -1).astype(np.int64)
    u = np.zeros_like(p) if u is None else np.asarray(u, dtype=float)
    return Trajectory(
        t=t,
        p=p,
        v=np.zeros_like(p),
        u=u,
        leader_p=leader_p,
        leader_v=np.zeros((n_t, 3)),
        slot_of=slot_of,
        slots=slots,
        alive=alive,
    )


def decaying_traj(amplitudes=(3.0, 1.0)):
    """Leader moving at (3, 3, 0) m/s; UAV i misses its slot by a_i (1 - t/10), t = 0..10 s.

    E(t) = (1 - t/10) sqrt(mean a_i^2) = sqrt(5) (1 - t/10) for a = (3, 1): first
    E <= 1 at t = 6 (E = 0.894), and F_RMSE over t = 6..10 is
    sqrt(5 * mean(0.16, 0.09, 0.04, 0.01, 0)) = sqrt(0.3).
    """
    t = np.arange(11, dtype=float)
    leader = np.outer(t, [3.0, 3.0, 0.0]) + [5.0, -2.0, 10.0]
    slots = np.array([[30.0, 0.0, 0.0], [-30.0, 0.0, 0.0]])
    # Error directions are unit vectors along different axes to exercise the norm.
    dirs = np.array([[0.6, 0.8, 0.0], [0.0, 0.0, 1.0]])
    err = (1.0 - t / 10.0)[:, None, None] * np.asarray(amplitudes)[None, :, None] * dirs
    p = leader[:, None, :] + slots[None, :, :] + err
    return make_traj(p, t=t, leader_p=leader, slots=slots)


def test_formation_error_matches_analytic_curve():
    traj = decaying_traj()
    e, big_e = formation_error(traj)
    t = traj.t
    np.testing.assert_allclose(e[:, 0], 3.0 * (1 - t / 10), atol=1e-12)
    np.testing.assert_allclose(e[:, 1], 1.0 * (1 - t / 10), atol=1e-12)
    np.testing.assert_allclose(big_e, math.sqrt(5.0) * (1 - t / 10), atol=1e-12)


def test_convergence_times_and_f_rmse_hand_computed():
    m = compute_metrics(decaying_traj(), r_o_m=0.06, d_min_m=1.0, eps_m=1.0)
    assert m.status is Status.OK
    assert m.t_conv_s == 6.0
    assert m.t_settle_s == 6.0
    assert m.f_rmse_m == pytest.approx(math.sqrt(0.3), rel=1e-12)
    assert m.final_error_m == pytest.approx(0.0, abs=1e-12)


def test_error_exactly_eps_counts_as_converged():
    # E = 2, 1.5, 1.0 (exactly eps), 0.5
    t = np.arange(4, dtype=float)
    p = np.zeros((4, 1, 3))
    p[:, 0, 0] = [2.0, 1.5, 1.0, 0.5]
    m = compute_metrics(make_traj(p, t=0.5 * t), r_o_m=0.06, d_min_m=1.0)
    assert m.t_conv_s == 1.0
    assert m.t_settle_s == 1.0
    assert m.f_rmse_m == pytest.approx(math.sqrt((1.0 + 0.25) / 2))


def test_never_converged():
    p = np.zeros((20, 2, 3))
    p[:, 0, 0] = 2.0  # constant 2 m error
    p[:, 1, 0] = 10.0
    traj = make_traj(p, slots=[[0.0, 0, 0], [10.0, 0, 0]])
    m = compute_metrics(traj, r_o_m=0.06, d_min_m=1.0, eps_m=1.0)
    assert m.status is Status.NOT_CONVERGED
    assert m.t_conv_s is None and m.t_settle_s is None and m.f_rmse_m is None
    assert m.final_error_m == pytest.approx(math.sqrt(2.0))
    assert m.summary_row()["f_rmse_m"] is None


def test_reentry_moves_settle_not_conv():
    traj = decaying_traj()
    p = traj.p.copy()
    p[8, 0, 0] += 5.0  # E(8) > 1: the error leaves the band once after converging
    traj2 = make_traj(p, t=traj.t, leader_p=traj.leader_p, slots=traj.slots)
    _, big_e = formation_error(traj2)
    assert big_e[8] > 1.0
    m = compute_metrics(traj2, r_o_m=0.06, d_min_m=1.0)
    assert m.t_conv_s == 6.0
    assert m.t_settle_s == 9.0
    e, _ = formation_error(traj2)
    assert m.f_rmse_m == pytest.approx(math.sqrt(np.mean(e[6:] ** 2)), rel=1e-12)


def test_settle_none_when_last_sample_outside():
    t = np.arange(5, dtype=float)
    assert convergence_times(t, np.array([3.0, 0.5, 0.2, 0.4, 1.5])) == (1.0, None)
    assert convergence_times(t, np.array([0.5, 0.2, 2.0, 0.4, 0.5])) == (0.0, 3.0)
    assert convergence_times(t, np.full(5, np.nan)) == (None, None)


def test_d_min_uav_two_uavs_crossing():
    # A moves along x through (0, 0, 0); B sits at (0, 2, 0): distance sqrt((t-5)^2 + 4).
    t = np.arange(0.0, 10.01, 0.5)
    p = np.zeros((t.size, 2, 3))
    p[:, 0, 0] = t - 5.0
    p[:, 1, 1] = 2.0
    m = compute_metrics(make_traj(p, t=t), r_o_m=0.06, d_min_m=1.0)
    assert m.d_min_uav_m == pytest.approx(2.0, abs=1e-12)
    assert m.d_min_obs_m is None
    assert m.d_min_m == m.d_min_uav_m
    assert m.collisions == 0 and not m.collided
    assert m.d_min_violations_uav == 0


def test_d_min_obs_fake_sphere():
    # UAV at (t - 5, 3, 0) passes a unit sphere at the origin: surface distance min 3 - 1 = 2.
    t = np.arange(11, dtype=float)
    p = np.zeros((11, 1, 3))
    p[:, 0, 0] = t - 5.0
    p[:, 0, 1] = 3.0
    obstacles = FakeSpheres([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0]], [1.0, 1.0])
    m = compute_metrics(make_traj(p, t=t), obstacles=obstacles, r_o_m=0.06, d_min_m=2.5)
    assert m.d_min_obs_m == pytest.approx(2.0, abs=1e-12)
    assert m.d_min_uav_m is None  # a single UAV has no pairs
    assert m.d_min_m == pytest.approx(2.0, abs=1e-12)
    # Surface distance < 2.5 when sqrt((t-5)^2 + 9) < 3.5: |t - 5| < 1.80 -> t = 4, 5, 6.
    assert m.d_min_violations_obs == 3
    assert m.collisions_obs == 0


def test_empty_obstacle_set_is_no_obstacles():
    p = np.zeros((3, 1, 3))
    m = compute_metrics(
        make_traj(p), obstacles=FakeSpheres(np.zeros((0, 3)), []), r_o_m=0.1, d_min_m=1
    )
    assert m.d_min_obs_m is None and m.d_min_m is None


def test_collision_and_violation_counts():
    # A and B approach and separate on the x axis (gap g(t)); C stays far away except at
    # sample 3, where it comes next to B so that three pairs touch in one sample.
    gaps = np.array([3.0, 2.0, 0.9, 0.5, 0.9, 2.0, 3.0])
    p = np.zeros((7, 3, 3))
    p[:, 0, 0] = -gaps / 2
    p[:, 1, 0] = gaps / 2
    p[:, 2, 0] = 50.0
    p[3, 2] = p[3, 1] + [0.0, 0.8, 0.0]  # C-B = 0.8, C-A = sqrt(0.25 + 0.64) = 0.94
    m = compute_metrics(make_traj(p), r_o_m=0.5, d_min_m=2.5)
    # contacts (< 2 r_o = 1.0): A-B at samples 2, 3, 4; C-B and C-A at sample 3
    assert m.collisions_uav == 5
    assert m.collisions == 5 and m.collided
    assert m.status is Status.COLLISION
    # samples with some pair < 2.5: 1..5
    assert m.d_min_violations_uav == 5
    assert m.d_min_uav_m == pytest.approx(0.5)


def test_obstacle_contacts_counted_per_uav_and_obstacle():
    obstacles = FakeSpheres([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]], [1.0, 1.0])
    p = np.zeros((3, 2, 3))
    p[:, 0] = [10.0, 10.0, 0.0]
    p[1, 0] = [1.5, 0.0, 0.0]  # 0.5 m from both spheres: two contacts
    p[:, 1] = [0.0, 1.2, 0.0]  # always 0.2 m from sphere 0: three contacts
    m = compute_metrics(make_traj(p), obstacles=obstacles, r_o_m=0.6, d_min_m=1.0)
    assert m.collisions_uav == 0
    assert m.collisions_obs == 5
    assert m.d_min_violations_obs == 3
    assert m.d_min_obs_m == pytest.approx(0.2)
    assert m.status is Status.COLLISION


def test_collision_takes_precedence_over_not_converged():
    p = np.zeros((3, 2, 3))
    p[:, 1, 0] = 0.05
    m = compute_metrics(make_traj(p, slots=[[0.0, 0, 0], [40.0, 0, 0]]), r_o_m=0.06, d_min_m=1)
    assert m.t_conv_s is None
    assert m.status is Status.COLLISION


def test_switches_counted_alive_only():
    slot_of = np.array([[0, 1, 2], [0, 1, 2], [1, 0, 2], [1, 0, 2], [0, 1, 2], [0, 1, 2]])
    alive = np.ones((6, 3), dtype=bool)
    alive[3:, 2] = False  # UAV 2 is lost at sample 3: its slot -> -1 is not a switch
    p = np.zeros((6, 3, 3))
    p[:, :, 0] = [0.0, 5.0, 10.0]
    m = compute_metrics(
        make_traj(p, slots=np.zeros((3, 3)), slot_of=slot_of, alive=alive), r_o_m=0.06, d_min_m=1
    )
    assert m.switches == 4
    np.testing.assert_array_equal(m.switches_per_uav, [2, 2, 0])


def test_path_length_straight_line_and_dead_segments():
    t = np.arange(11, dtype=float)
    p = np.zeros((11, 2, 3))
    p[:, 0] = np.outer(t / 10, [3.0, 4.0, 0.0])  # 5 m straight line
    p[:, 1] = np.outer(t, [0.0, 0.0, 1.0]) + [20.0, 0.0, 0.0]  # 1 m per step
    alive = np.ones((11, 2), dtype=bool)
    alive[4:, 1] = False  # alive at samples 0..3: three steps
    m = compute_metrics(make_traj(p, t=t, alive=alive), r_o_m=0.06, d_min_m=1)
    np.testing.assert_allclose(m.path_length_per_uav_m, [5.0, 3.0], atol=1e-12)
    assert m.path_length_mean_m == pytest.approx(4.0)
    assert m.path_length_total_m == pytest.approx(8.0)


def test_control_effort():
    t = 0.5 * np.arange(8)
    p = np.zeros((8, 2, 3))
    p[:, 1, 0] = 10.0
    u = np.zeros((8, 2, 3))
    u[:, 0] = [1.0, 2.0, 2.0]  # |u|^2 = 9
    u[:, 1] = [0.0, 1.0, 0.0]
    alive = np.ones((8, 2), dtype=bool)
    alive[6:, 1] = False
    m = compute_metrics(make_traj(p, t=t, u=u, alive=alive), r_o_m=0.06, d_min_m=1)
    np.testing.assert_allclose(m.effort_per_uav_m2ps3, [9.0 * 0.5 * 8, 1.0 * 0.5 * 6])
    assert m.effort_m2ps3 == pytest.approx(36.0 + 3.0)


def test_dead_vehicles_excluded():
    # UAV 2 is dead from the start of the window, sits on top of UAV 0 and far from its slot.
    p = np.zeros((5, 3, 3))
    p[:, 1, 0] = 10.0
    p[:, 2] = p[:, 0]
    alive = np.ones((5, 3), dtype=bool)
    alive[1:, 2] = False
    p[0, 2] = [0.0, 30.0, 0.0]
    slots = np.array([[0.0, 0, 0], [10.0, 0, 0], [0.0, 30.0, 0]])
    traj = make_traj(p, slots=slots, alive=alive)
    e, big_e = formation_error(traj)
    assert np.all(np.isnan(e[1:, 2]))
    np.testing.assert_allclose(big_e, 0.0, atol=1e-12)
    m = compute_metrics(traj, r_o_m=0.5, d_min_m=1.0)
    assert m.collisions == 0
    assert m.d_min_uav_m == pytest.approx(10.0)
    assert m.status is Status.OK


def test_no_alive_vehicle_at_a_sample():
    p = np.zeros((3, 1, 3))
    alive = np.array([[True], [False], [False]])
    m = compute_metrics(make_traj(p, alive=alive), r_o_m=0.06, d_min_m=1)
    _, big_e = formation_error(make_traj(p, alive=alive))
    assert np.isnan(big_e[1:]).all()
    assert m.t_conv_s == 0.0 and m.t_settle_s is None
    assert m.final_error_m is None


def test_allocation_times():
    m = compute_metrics(
        decaying_traj(), r_o_m=0.06, d_min_m=1.0, alloc_times_s=np.arange(1, 102) * 1e-3
    )
    assert m.n_alloc_calls == 101
    assert m.alloc_ms_median == pytest.approx(51.0)
    assert m.alloc_ms_p99 == pytest.approx(100.0)
    m = compute_metrics(decaying_traj(), r_o_m=0.06, d_min_m=1.0)
    assert m.alloc_ms_median is None and m.alloc_ms_p99 is None


def test_to_dict_and_summary_row_are_json():
    obstacles = FakeSpheres([[0.0, 0.0, 0.0]], [1.0])
    m = compute_metrics(
        decaying_traj(), obstacles=obstacles, r_o_m=0.06, d_min_m=1.0, alloc_times_s=[0.001]
    )
    d = m.to_dict()
    text = json.dumps(d, allow_nan=False)
    back = json.loads(text)
    assert back["status"] == "ok"
    assert back["f_rmse_m"] == pytest.approx(math.sqrt(0.3))
    assert isinstance(back["switches_per_uav"], list) and len(back["switches_per_uav"]) == 2
    row = m.summary_row()
    assert tuple(row) == SUMMARY_KEYS
    assert all(v is None or type(v) in (int, float) for v in row.values())
    json.dumps(row, allow_nan=False)


def test_never_converged_dict_has_no_nan():
    p = np.zeros((4, 1, 3))
    p[:, 0, 0] = 5.0
    m = compute_metrics(make_traj(p), r_o_m=0.06, d_min_m=1.0)
    json.dumps(m.to_dict(), allow_nan=False)


def test_per_uav_arrays_are_read_only():
    m = compute_metrics(decaying_traj(), r_o_m=0.06, d_min_m=1.0)
    with pytest.raises(ValueError):
        m.path_length_per_uav_m[0] = 1.0


def test_dense_and_kdtree_separation_agree():
    rng = np.random.default_rng(7)
    p = rng.uniform(0.0, 6.0, size=(40, 30, 3))
    alive = rng.random((40, 30)) > 0.2
    alive[5, :] = False
    alive[6, :] = False
    alive[6, 3] = True  # a single alive UAV: no pairs
    dense = uav_separation(p, alive, contact_m=0.8, method="dense")
    tree = uav_separation(p, alive, contact_m=0.8, method="kdtree")
    np.testing.assert_allclose(dense.min_m, tree.min_m, rtol=1e-12)
    np.testing.assert_array_equal(dense.contacts, tree.contacts)
    assert dense.contacts.sum() > 0
    assert np.isinf(dense.min_m[5]) and np.isinf(dense.min_m[6])
    # brute force on every sample: all pairs of alive UAVs at once
    ref_min, ref_contacts = _separation_brute_force(p, alive, contact_m=0.8)
    np.testing.assert_allclose(dense.min_m, ref_min, rtol=1e-12)
    np.testing.assert_array_equal(dense.contacts, ref_contacts)


def _separation_brute_force(p, alive, *, contact_m):
    """Minimum pair distance and contacts (d < contact_m) per sample, over alive UAV pairs."""
    n = p.shape[1]
    d = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=3)
    pair = alive[:, :, None] & alive[:, None, :] & np.triu(np.ones((n, n), dtype=bool), k=1)
    return (
        np.where(pair, d, np.inf).min(axis=(1, 2)),
        np.count_nonzero(pair & (d < contact_m), axis=(1, 2)),
    )


def test_obstacle_separation_chunks_match_brute_force(monkeypatch):
    rng = np.random.default_rng(3)
    p = rng.uniform(-3.0, 3.0, size=(25, 6, 3))
    alive = rng.random((25, 6)) > 0.3
    obstacles = FakeSpheres(rng.uniform(-2, 2, size=(4, 3)), rng.uniform(0.2, 1.0, size=4))
    whole = obstacle_separation(p, alive, obstacles, contact_m=0.3)
    monkeypatch.setattr(sys.modules["dpafsa.metrics.safety"], "_CHUNK_ELEMS", 30)
    chunked = obstacle_separation(p, alive, obstacles, contact_m=0.3)
    np.testing.assert_array_equal(whole.min_m, chunked.min_m)
    np.testing.assert_array_equal(whole.contacts, chunked.contacts)
    k = 4
    d = obstacles.distance(p[k][alive[k]])
    assert whole.min_m[k] == pytest.approx(d.min())
    assert whole.contacts[k] == np.count_nonzero(d < 0.3)


def test_large_swarm_uses_kdtree_quickly():
    rng = np.random.default_rng(0)
    n_t, n = 100, 1000
    p = rng.uniform(0.0, 500.0, size=(n_t, n, 3))
    traj = make_traj(p, t=0.1 * np.arange(n_t), slots=rng.uniform(0, 500, size=(n, 3)))
    m = compute_metrics(traj, r_o_m=0.06, d_min_m=1.0)
    brute = min(pdist(p[k]).min() for k in range(n_t))
    assert m.d_min_uav_m == pytest.approx(brute, rel=1e-12)
    assert m.d_min_violations_uav == sum(pdist(p[k]).min() < 1.0 for k in range(n_t))
    assert m.n_uav == n


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"r_o_m": -1.0, "d_min_m": 1.0}, "r_o_m"),
        ({"r_o_m": 0.1, "d_min_m": float("nan")}, "d_min_m"),
        ({"r_o_m": 0.1, "d_min_m": 1.0, "eps_m": 0.0}, "eps_m"),
        ({"r_o_m": 0.1, "d_min_m": 1.0, "alloc_times_s": [[1.0]]}, "alloc_times_s"),
    ],
)
def test_invalid_options_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        compute_metrics(decaying_traj(), **kwargs)


def test_invalid_trajectory_raises():
    traj = decaying_traj()
    bad = make_traj(traj.p, t=traj.t, leader_p=traj.leader_p[:-1], slots=traj.slots)
    with pytest.raises(ValueError, match="leader_p"):
        compute_metrics(bad, r_o_m=0.06, d_min_m=1.0)
    slot_of = traj.slot_of.copy()
    slot_of[3, 1] = -1
    bad = make_traj(traj.p, t=traj.t, leader_p=traj.leader_p, slots=traj.slots, slot_of=slot_of)
    with pytest.raises(ValueError, match="slot_of"):
        compute_metrics(bad, r_o_m=0.06, d_min_m=1.0)
    with pytest.raises(TypeError, match="Trajectory"):
        compute_metrics(object(), r_o_m=0.06, d_min_m=1.0)
    with pytest.raises(TypeError, match="distance"):
        compute_metrics(traj, obstacles=object(), r_o_m=0.06, d_min_m=1.0)


def test_metrics_does_not_import_matplotlib():
    import subprocess

    code = "import sys, dpafsa.metrics; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("method", ["dense", "kdtree"])
def test_contact_is_strict_at_exactly_two_radii(method):
    p = np.zeros((2, 3, 3))
    p[:, 1, 0] = 1.0  # exactly 2 r_o from UAV 0: touching is not a contact
    p[:, 2, 0] = [50.0, 1.5]  # sample 1: 0.5 from UAV 1, a contact
    sep = uav_separation(p, np.ones((2, 3), dtype=bool), contact_m=1.0, method=method)
    np.testing.assert_array_equal(sep.contacts, [0, 1])
    np.testing.assert_allclose(sep.min_m, [1.0, 0.5])
