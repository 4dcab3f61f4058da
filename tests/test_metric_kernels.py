"""The compiled metric kernels against the NumPy / Python code they replaced, bit for bit.

Oracles: ``_regret_reference`` below is the former Python implementation of
:func:`dpafsa.metrics.allocation_regret` (``swarm_cost`` + SciPy's
``linear_sum_assignment`` + NumPy sums per sample), kept verbatim; the
formation error's former NumPy form is ``np.linalg.norm`` of
:func:`dpafsa.metrics.formation_error_vectors`.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linear_sum_assignment
from test_metrics import make_traj

from dpafsa.allocation.cost import swarm_cost
from dpafsa.metrics import (
    allocation_regret,
    compute_metrics,
    compute_metrics_with_error,
    formation_error,
    formation_error_vectors,
)
from dpafsa.metrics.consistency import sample_epochs
from dpafsa.metrics.formation import rms_error


def _regret_reference(
    traj, *, centre="centroid", planar=False, max_samples=200, max_vehicles=250, slot_sets=None
):
    t = np.asarray(traj.t)
    n_t = t.shape[0]
    ks = np.unique(np.linspace(0, n_t - 1, min(n_t, int(max_samples))).round().astype(np.int64))
    p = np.ascontiguousarray(np.asarray(traj.p, dtype=float))
    alive = np.asarray(traj.alive, dtype=bool)
    slot_of = np.asarray(traj.slot_of)
    slots = np.asarray(traj.slots, dtype=float)
    leader_p = np.asarray(traj.leader_p, dtype=float)
    sets = list(slot_sets) if slot_sets else [(0.0, 0, slots.shape[0])]
    epoch = sample_epochs(t, slot_sets)
    set_slots = [np.ascontiguousarray(slots[f : f + c]) for _, f, c in sets]
    out = []
    for k in ks.tolist():
        idx = np.flatnonzero(alive[k])
        if idx.size == 0:
            continue
        if idx.size > max_vehicles:
            return None
        _, first, count = sets[int(epoch[k])]
        local = slot_of[k, idx] - first
        if np.any((local < 0) | (local >= count)):
            continue
        cost, _ = swarm_cost(
            p[k], idx, set_slots[int(epoch[k])], centre=centre, leader_p=leader_p[k],
            planar=planar,
        )  # fmt: skip
        rows = np.arange(idx.size)
        chosen = float(cost[rows, local].sum())
        r, c = linear_sum_assignment(cost)
        best = float(cost[r, c].sum())
        out.append(max(0.0, chosen - best))
    return np.asarray(out, dtype=float)


def _same(got, want):
    if want is None:
        assert got is None
        return
    assert got.dtype == want.dtype and got.shape == want.shape
    assert got.tobytes() == want.tobytes()  # bit for bit, signed zeros included


@st.composite
def _trajectories(draw):
    """Random runs: grid positions (ties in the optimum), losses, permuted slots, 1-2 slot sets."""
    n_t = draw(st.integers(1, 40))
    n = draw(st.integers(1, 9))
    n_sets = draw(st.integers(1, 2))
    counts = [draw(st.integers(n, n + 3)) for _ in range(n_sets)]
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    grid = draw(st.booleans())  # integer coordinates: many equal costs
    n_slots = sum(counts)
    if grid:
        slots = rng.integers(-4, 5, (n_slots, 3)).astype(float)
        p = rng.integers(-6, 7, (n_t, n, 3)).astype(float)
    else:
        slots, p = rng.normal(0, 5, (n_slots, 3)), rng.normal(0, 6, (n_t, n, 3))
    p += rng.normal(0, 100, 3)  # far from the origin: the centre matters
    leader = p.mean(axis=1) + rng.normal(0, 1, (n_t, 3))
    t = np.cumsum(rng.uniform(0.05, 0.5, n_t))
    change = int(rng.integers(1, n_t)) if n_sets == 2 and n_t > 1 else n_t
    sets = [(0.0, 0, counts[0])]
    if n_sets == 2:
        sets.append((float(t[min(change, n_t - 1)]), counts[0], counts[1]))
    epoch = sample_epochs(t, sets)
    slot_of = np.empty((n_t, n), dtype=np.int64)
    for k in range(n_t):
        _, first, count = sets[epoch[k]]
        slot_of[k] = first + rng.permutation(count)[:n]
    if n_sets == 2 and change < n_t and draw(st.booleans()):
        slot_of[change] = rng.permutation(counts[0])[:n]  # the old set at the change: skipped
    alive = rng.random((n_t, n)) > draw(st.sampled_from([0.0, 0.2, 0.6]))
    traj = make_traj(p, t=t, leader_p=leader, slots=slots, slot_of=slot_of, alive=alive)
    return traj, (sets if n_sets == 2 else None)


@settings(deadline=None, max_examples=60)
@given(
    case=_trajectories(),
    centre=st.sampled_from(["centroid", "leader"]),
    planar=st.booleans(),
    max_samples=st.sampled_from([1, 3, 200]),
    max_vehicles=st.sampled_from([4, 250]),
)
def test_regret_equals_the_python_loop_bit_for_bit(case, centre, planar, max_samples, max_vehicles):
    traj, sets = case
    kw = dict(
        centre=centre, planar=planar, max_samples=max_samples, max_vehicles=max_vehicles,
        slot_sets=sets,
    )  # fmt: skip
    _same(allocation_regret(traj, **kw), _regret_reference(traj, **kw))


@pytest.mark.parametrize(
    ("name", "method"),
    [("paper-open", "hungarian-dp"), ("paper-obstacles", "dpaf-sa"), ("paper-obstacles", "static")],
)
def test_regret_of_scenario_runs_equals_the_python_loop(name, method):
    from dpafsa.metrics import slot_sets_of
    from dpafsa.scenario import build_problem, load_scenario
    from dpafsa.sim import simulate

    cfg = load_scenario(name, overrides=[f"run.method={method}", "sim.t_end_s=20"])
    problem = build_problem(cfg, method=method, rng=np.random.default_rng(3))
    traj = simulate(problem, rng=np.random.default_rng(4)).trajectory
    kw = dict(
        centre=problem.centre, planar=problem.planar_centre, slot_sets=slot_sets_of(problem.epochs)
    )
    got = allocation_regret(traj, **kw)
    _same(got, _regret_reference(traj, **kw))
    assert got.size > 0


def test_regret_raises_where_the_python_loop_raises():
    traj = make_traj(np.zeros((2, 2, 3)), slots=np.eye(3)[:2])
    with pytest.raises(ValueError, match="centre"):
        allocation_regret(traj, centre="middle")
    empty = make_traj(np.zeros((2, 2, 3)), slots=np.eye(3)[:2], alive=np.zeros((2, 2), bool))
    assert allocation_regret(empty, centre="middle").size == 0  # nothing evaluated, as before


@settings(deadline=None, max_examples=40)
@given(case=_trajectories())
def test_formation_error_equals_the_numpy_norm_bit_for_bit(case):
    traj, _ = case
    want = np.linalg.norm(formation_error_vectors(traj), axis=2)
    e, big_e = formation_error(traj)
    _same(e, want)
    _same(big_e, rms_error(want))


def _per_uav_numpy(traj):
    """The NumPy the per-UAV kernel replaced (compute_metrics before the fused kernel)."""
    t = np.asarray(traj.t, dtype=float)
    p = np.asarray(traj.p, dtype=float)
    alive = np.asarray(traj.alive)
    slot_of = np.asarray(traj.slot_of)
    both = alive[1:] & alive[:-1]
    switches = np.count_nonzero(both & (slot_of[1:] != slot_of[:-1]), axis=0).astype(np.int64)
    path = np.where(both, np.linalg.norm(np.diff(p, axis=0), axis=2), 0.0).sum(axis=0)
    dt = np.diff(t)
    dt = np.append(dt, dt[-1]) if dt.size else np.zeros(1)
    u_sq = np.sum(np.asarray(traj.u, dtype=float) ** 2, axis=2)
    effort = np.where(alive, u_sq * dt[:, None], 0.0).sum(axis=0)
    return switches, path, effort


@settings(deadline=None, max_examples=60)
@given(case=_trajectories(), seed=st.integers(0, 2**32 - 1))
def test_switches_path_and_effort_equal_the_numpy_sums_bit_for_bit(case, seed):
    traj, sets = case
    u = np.random.default_rng(seed).normal(0, 3, np.shape(traj.p))  # a non-zero input
    traj = make_traj(
        traj.p, t=traj.t, leader_p=traj.leader_p, slots=traj.slots, slot_of=traj.slot_of,
        alive=traj.alive, u=u,
    )  # fmt: skip
    m, big_e = compute_metrics_with_error(traj, r_o_m=0.1, d_min_m=0.5, slot_sets=sets)
    switches, path, effort = _per_uav_numpy(traj)
    _same(np.asarray(m.switches_per_uav), switches)
    _same(np.asarray(m.path_length_per_uav_m), path)
    _same(np.asarray(m.effort_per_uav_m2ps3), effort)
    _same(big_e, formation_error(traj)[1])  # the E(t) the metrics were taken from
    assert m.to_dict() == compute_metrics(traj, r_o_m=0.1, d_min_m=0.5, slot_sets=sets).to_dict()


class _Generic:
    """An ObstacleSet seen only through ``distance`` and ``len``: the NumPy path of safety."""

    def __init__(self, obstacles):
        self._o = obstacles

    def distance(self, q):
        return self._o.distance(q)

    def __len__(self):
        return len(self._o)


@settings(deadline=None, max_examples=40)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_t=st.integers(1, 80),
    n=st.integers(1, 6),
    step=st.sampled_from([0.01, 0.3, 3.0]),
    loss=st.sampled_from([0.0, 0.3]),
)
def test_obstacle_separation_bounds_keep_the_exact_minimum(seed, n_t, n, step, loss):
    from dpafsa.fields import ObstacleSet
    from dpafsa.metrics import obstacle_separation

    rng = np.random.default_rng(seed)
    obstacles = ObstacleSet.from_lists(
        spheres=[(tuple(rng.uniform(-5, 5, 3)), float(rng.uniform(0.5, 2)))],
        cylinders=[((*rng.uniform(-5, 5, 2),), float(rng.uniform(0.5, 2)), -1.0, 2.0)],
        boxes=[((-1.0, 2.0, -1.0), (1.0, 3.0, 1.0)), ((3.0, -4.0, 0.0), (4.0, -2.0, 5.0))],
    )
    # random walks through and around the obstacles; jumps now and then
    walk = rng.normal(0, step, (n_t, n, 3))
    walk[rng.random((n_t, n)) < 0.05] *= 20
    p = rng.uniform(-6, 6, (1, n, 3)) + np.cumsum(walk, axis=0)
    # vehicle 0 flies straight at the sphere's centre: its bound is tight (d drops by the step)
    centre = np.asarray(obstacles.spheres_c[0])
    start = centre + rng.normal(0, 1, 3) * 3 + 6
    p[:, 0] = start + np.linspace(0, 1, n_t)[:, None] * (centre - start)
    alive = rng.random((n_t, n)) >= loss
    got = obstacle_separation(p, alive, obstacles, contact_m=0.5)
    want = obstacle_separation(p, alive, _Generic(obstacles), contact_m=0.5)
    _same(got.min_m, want.min_m)
    np.testing.assert_array_equal(got.contacts, want.contacts)
