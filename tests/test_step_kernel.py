"""The compiled control pipeline (control/pipeline.py) against the NumPy oracle.

The oracle is ``tests/reference_law.py`` (not importable from production code),
flown step by step with ``fly_reference``: allocation, field, escape, Eq. 8,
the neighbour view of the sensing model, MILP plan tracking and the safety filter.

Tolerance: trajectories agree to 1e-9 m in position (rtol 1e-12) and exactly in
slot assignments and escape counts.  On the x86-64 machines we run on they
agree bit for bit (the kernels repeat NumPy's floating-point operations in
NumPy's order); the slack absorbs the few places where NumPy's result depends on
the platform (BLAS ``ddot`` for 3-vector dot products, SIMD ``exp``).  Above
``DENSE_FORCE_LIMIT`` vehicles the UAV pairs are summed in another order than
the reference's KD-tree order, so there the tolerance is what is tested.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference_law import fly_reference

from dpafsa.control import _neighbours, pipeline, structures
from dpafsa.control.controller import FormationController
from dpafsa.fields import CotangentField, ObstacleSet, repulsive_force
from dpafsa.fields.kernels import dense_pair_forces
from dpafsa.formation import ConstantVelocityLeader
from dpafsa.numerics.summation import pairwise_sum
from dpafsa.scenario import build_problem, load_scenario, trial_rngs
from dpafsa.sim import simulate

CASES = {
    "paper-open-dpaf-sa": ("paper-open", ["run.method=dpaf-sa", "sim.t_end_s=8"]),
    "paper-obstacles-hd-trial3": (
        "paper-obstacles",
        ["run.method=hungarian-dp", "run.trial=3", "sim.t_end_s=40"],
    ),
    "paper-obstacles-static-classic": (
        "paper-obstacles",
        ["run.method=static", "run.field=classic", "sim.t_end_s=40"],
    ),
    # the escape proposes, accepts and detours several times in these 40 s
    "apf-trap-dpaf-sa": ("apf-trap", ["run.method=dpaf-sa", "sim.t_end_s=40"]),
    "paper-open-failures": (
        "paper-open",
        [
            "run.method=hungarian-dp",
            "sim.t_end_s=10",
            "faults.vehicle_failures=[{vehicle: 2, t_s: 3.0}, {vehicle: 5, t_s: 6.01}]",
            "sim.record_every=7",
        ],
    ),
    # the filter changes inputs on many steps
    "paper-obstacles-safety": (
        "paper-obstacles",
        [
            "run.method=hungarian-dp",
            "safety.filter=decentralized",
            "sim.t_end_s=20",
            "safety.margin_obs_m=6.0",
        ],
    ),  # fmt: skip
    # noise, held measurements, neighbour latency and loss (the exchange's view)
    "paper-obstacles-noisy-sa": (
        "paper-obstacles-noisy",
        ["run.method=dpaf-sa", "sim.t_end_s=8", "sensing.neighbour_compensation=extrapolate"],
    ),
    # the vehicles track the MILP plan (offsets and damping from the plan)
    "paper-open-milp-plan": ("paper-open", ["run.method=milp", "sim.t_end_s=3"]),
    # reading options (docs/MODEL.md sec. 18): the reference moved towards the dynamic
    # virtual centre, recorded as the leader (metrics.reference: tracked) or not
    "paper-obstacles-sa-centre-0.3-tracked": (
        "paper-obstacles",
        [
            "run.method=dpaf-sa",
            "sim.t_end_s=25",
            "control.virtual_centre_weight=0.3",
            "metrics.reference=tracked",
            "sim.record_every=3",
        ],
    ),  # fmt: skip
    "paper-open-hd-centre-1-all": (
        "paper-open",
        [
            "run.method=hungarian-dp",
            "sim.t_end_s=8",
            "control.virtual_centre_weight=1.0",
            "control.virtual_centre_for=all",
        ],
    ),  # fmt: skip
    "paper-obstacles-hd-k_u0-trial3": (
        "paper-obstacles",
        ["run.method=hungarian-dp", "run.trial=3", "sim.t_end_s=20", "control.k_u0=1.2"],
    ),
    "paper-obstacles-noisy-centre-k_u0-tracked": (
        "paper-obstacles-noisy",
        [
            "run.method=dpaf-sa",
            "sim.t_end_s=6",
            "control.virtual_centre_weight=0.3",
            "control.k_u0=0.8",
            "metrics.reference=tracked",
            "sensing.neighbour_compensation=extrapolate",
        ],
    ),  # fmt: skip
    "paper-open-failures-centre-tracked": (
        "paper-open",
        [
            "run.method=hungarian-dp",
            "sim.t_end_s=8",
            "control.virtual_centre_weight=0.5",
            "control.virtual_centre_for=all",
            "metrics.reference=tracked",
            "faults.vehicle_failures=[{vehicle: 2, t_s: 3.0}, {vehicle: 5, t_s: 6.01}]",
            "sim.record_every=7",
        ],
    ),  # fmt: skip
    "paper-open-milp-centre-tracked": (
        "paper-open",
        [
            "run.method=milp",
            "sim.t_end_s=2",
            "control.virtual_centre_weight=0.5",
            "control.virtual_centre_for=all",
            "metrics.reference=tracked",
        ],
    ),  # fmt: skip
    "apf-trap-centre-0.3": (
        "apf-trap",
        ["run.method=dpaf-sa", "sim.t_end_s=30", "control.virtual_centre_weight=0.3"],
    ),
}


def _problem(name):
    scenario, overrides = CASES[name]
    cfg = load_scenario(scenario, overrides=overrides)
    scen_rng, sim_rng = (
        (None, np.random.default_rng(np.random.SeedSequence(cfg.run.seed)))
        if cfg.run.trial is None
        else trial_rngs(cfg.run.seed, cfg.run.trial)
    )
    prob = build_problem(cfg, method=cfg.run.method, field=cfg.run.field, rng=scen_rng)

    def sim_rngs():  # fresh from the seed sequence (sensing spawns per-vehicle generators)
        if cfg.run.trial is None:
            return np.random.default_rng(np.random.SeedSequence(cfg.run.seed))
        return trial_rngs(cfg.run.seed, cfg.run.trial)[1]

    return prob, sim_rngs


def _assert_same(a, b):
    """SimResult ``a`` of the compiled pipeline against ``fly_reference``'s dict ``b``."""
    ta = a.trajectory
    np.testing.assert_array_equal(ta.slot_of, b["slot_of"])
    np.testing.assert_array_equal(ta.alive, b["alive"])
    for name in ("p", "v", "u", "leader_p", "leader_v"):
        np.testing.assert_allclose(getattr(ta, name), b[name], rtol=1e-12, atol=1e-9)
    assert a.escape == b["escape"]
    assert a.alloc_status == b["alloc_status"]
    assert a.status == b["status"]
    if a.safety:
        assert a.safety["steps"] == len(ta.t) - 1
        for key in ("modified", "fallbacks", "inside_margin"):
            assert a.safety[key] == b["safety"][key], key
    if a.milp:
        te, (ss, cnt, mx) = a.milp["tracking_error"], b["plan_stats"]
        assert te["samples"] == cnt
        np.testing.assert_allclose([te["rms_m"], te["max_m"]], [np.sqrt(ss / cnt), mx], rtol=1e-12)


def _both(prob, sim_rngs):
    rng_a, rng_b = sim_rngs(), sim_rngs()
    a = simulate(prob, rng=rng_a)
    b = fly_reference(prob, rng=rng_b)
    # both consumed the run's generator identically (SA seeds, escape proposals, sensing)
    assert rng_a.bit_generator.state == rng_b.bit_generator.state
    return a, b


@pytest.mark.parametrize("name", sorted(CASES))
def test_compiled_pipeline_equals_reference(name):
    prob, sim_rngs = _problem(name)
    a, b = _both(prob, sim_rngs)
    _assert_same(a, b)
    if name.startswith("apf-trap"):
        assert a.escape["accepted"] >= 1  # the case really exercises the escape
    if "failures" in name:
        assert not a.trajectory.alive[-1, [2, 5]].any()
    lead = np.stack([prob.leader.state(t)[0] for t in a.trajectory.t])
    moved = np.abs(a.trajectory.leader_p - lead).max()
    if prob.metrics_reference == "tracked" and prob.virtual_centre_weight > 0:
        assert moved > 1.0  # the tracked reference is recorded, and it is not the leader
    else:
        assert moved <= 1e-9  # the leader is recorded
    if name.endswith("safety"):
        assert a.safety["modified"] > 0  # the filter acts
    if name.endswith("milp-plan"):
        assert a.milp["tracking_error"]["samples"] == prob.n_vehicles * prob.n_steps


def test_one_step_per_call_equals_many():
    """The HIL companion's path (FormationController.step + Eq. 1) is the simulator's."""
    prob, sim_rngs = _problem("apf-trap-dpaf-sa")
    rng_a, rng_b = sim_rngs(), sim_rngs()
    ref = simulate(prob, rng=rng_a).trajectory
    ctrl = FormationController(prob, rng=rng_b)
    assert ctrl.field.compiled
    p, v = prob.p0.copy(), prob.v0.copy()
    alive = np.ones(prob.n_vehicles, dtype=bool)
    every = int(prob.record_every)
    for k in range(prob.n_steps):
        if k % every == 0:
            np.testing.assert_array_equal(p, ref.p[k // every])
        out = ctrl.step(k * prob.dt_s, p, v, alive)
        p, v, _ = prob.dynamics.step(p, v, out.u, prob.dt_s)
    assert ctrl.escape.n_accepted >= 1


class _KeepingAllocator:
    """Wraps an allocator and keeps every context it is given, with copies taken then."""

    def __init__(self, inner):
        self.inner, self.kept = inner, []

    def allocate(self, cost, previous, *, rng=None, context=None):
        arrays = (context.p, context.v, context.leader_p, context.leader_v, context.desired)
        self.kept.append((arrays, [np.array(a, copy=True) for a in arrays]))
        return self.inner.allocate(cost, previous, rng=rng, context=context)


def test_step_keeps_no_memory_of_its_callers():
    """FormationController.step writes its own structures in place each step: what it
    returned, what it was given and what an allocator kept are never written again."""
    prob, _ = _problem("apf-trap-dpaf-sa")
    keeper = _KeepingAllocator(prob.allocator)
    moving = ConstantVelocityLeader(prob.leader.p0_m, np.array([3.0, 3.0, 0.0]))
    prob = replace(prob, allocator=keeper, leader=moving)
    ctrl = FormationController(prob, rng=np.random.default_rng(0))
    rng = np.random.default_rng(1)
    alive = np.ones(prob.n_vehicles, dtype=bool)
    seen = []
    for k in range(int(3 * prob.alloc_period_s / prob.dt_s) + 2):
        p = prob.p0 + rng.normal(size=prob.p0.shape)
        v = rng.normal(size=p.shape)
        if k == 5:
            alive = alive.copy()
            alive[-1] = False  # a loss: reallocation and the alive path
        given = (p, v, alive)
        out = ctrl.step(k * prob.dt_s, p, v, alive)
        mine = (out.u, out.slot_of, out.escaping)
        seen.append((given, [a.copy() for a in given], mine, [a.copy() for a in mine]))
    assert len(keeper.kept) >= 3
    for arrays, copies in keeper.kept:
        for a, c in zip(arrays, copies, strict=True):
            np.testing.assert_array_equal(a, c)
    for given, given_then, mine, mine_then in seen:
        for a, c in zip(given + mine, given_then + mine_then, strict=True):
            np.testing.assert_array_equal(a, c)


def test_large_swarm_cell_list_matches_kdtree_reference():
    cfg = load_scenario("large-swarm", overrides=["sim.t_end_s=0.3", "vehicles.initial_grid.n=200"])
    prob = build_problem(cfg, method="hungarian-dp", field=None, rng=None)
    assert prob.n_vehicles > 64  # above DENSE_FORCE_LIMIT: cell list vs KD-tree
    a = simulate(prob, rng=np.random.default_rng(1))
    b = fly_reference(prob, rng=np.random.default_rng(1))
    _assert_same(a, b)


class _PlugInField(CotangentField):
    """A user's field: the cotangent field's maths without compiled parameters."""

    def _kernel_params(self):
        return None


def _plug_in(prob):
    f = prob.field
    mine = _PlugInField(k=f.k, influence_uav_m=f.influence_uav_m,
                        influence_obs_m=f.influence_obs_m, r_o_m=f.r_o_m)  # fmt: skip
    return replace(prob, field=mine)


@pytest.mark.parametrize(
    "name, t_end", [("paper-obstacles-hd-trial3", 4.0), ("apf-trap-dpaf-sa", 40.0),
                    ("paper-obstacles-safety", 20.0), ("paper-obstacles-noisy-sa", 4.0)],
)  # fmt: skip
def test_plug_in_field_is_a_force_stage_of_the_same_pipeline(name, t_end):
    """A field without compiled parameters: its forces (and the escape's potentials) come
    from Python, the law, safety filter, sensing and dynamics stay the compiled stages:
    it flies what the built-in field flies (the same maths) and what the oracle flies."""
    prob, sim_rngs = _problem(name)
    prob = replace(prob, t_end_s=t_end)
    mine = _plug_in(prob)
    ctrl = FormationController(mine, rng=np.random.default_rng(0))
    assert not ctrl.field.compiled
    a, b = _both(mine, sim_rngs)
    _assert_same(a, b)
    built_in = simulate(prob, rng=sim_rngs())
    np.testing.assert_allclose(a.trajectory.p, built_in.trajectory.p, rtol=1e-12, atol=1e-9)
    assert a.escape == built_in.escape and a.safety.keys() == built_in.safety.keys()
    if name.startswith("apf-trap"):
        assert a.escape["accepted"] >= 1  # the plug-in escape asked for potentials
    if "safety" in name:
        assert a.safety["modified"] == built_in.safety["modified"] > 0


COT = CotangentField(k=5.0, influence_uav_m=8.0, influence_obs_m=15.0, r_o_m=0.06)


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(2, 150),
    spread=st.floats(1.0, 200.0),
    seed=st.integers(0, 2**32 - 1),
    dead=st.floats(0.0, 0.5),
)
def test_cell_list_forces_equal_all_pairs(n, spread, seed, dead):
    """Cell-list pair forces equal the all-pairs kernel bit for bit (same pairs, same order)."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(-spread, spread, (n, 3))
    p[: n // 3] = p[: n // 3] * 0.01  # a dense cluster
    alive = rng.uniform(size=n) >= dead
    par = np.array(COT._kernel_params(), order="C")
    out = [np.zeros((n, 3)), np.zeros(n)]
    ref = [np.zeros((n, 3)), np.zeros(n)]
    n_cell = _neighbours.cell_forces(p, alive, par, *out)
    n_dense = dense_pair_forces(p, alive, par, *ref)
    assert n_cell == n_dense
    np.testing.assert_array_equal(out[0], ref[0])
    np.testing.assert_array_equal(out[1], ref[1])
    # and the pair count equals the KD-tree's (fields.repulsive_force)
    if alive.sum() > 64:
        assert repulsive_force(p, COT, ObstacleSet.empty(), alive=alive).n_pairs == n_cell


def _brute_pairs(p, alive, range_m):
    """All pairs i < j of alive rows within range_m, in the double loop's order (the oracle)."""
    out = []
    for i in range(len(p)):
        for j in range(i + 1, len(p)):
            if alive[i] and alive[j]:
                d = p[i] - p[j]
                if d[0] * d[0] + d[1] * d[1] + d[2] * d[2] <= range_m * range_m:
                    out.append((i, j))
    return np.array(out, dtype=np.int64).reshape(-1, 2)


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(0, 120),
    spread=st.sampled_from([0.01, 1.0, 30.0, 1e3, 1e6]),
    range_m=st.sampled_from([0.5, 8.0, 30.0]),
    flat=st.booleans(),
    seed=st.integers(0, 2**32 - 1),
    dead=st.floats(0.0, 0.5),
)
def test_cell_pairs_equal_brute_force(n, spread, range_m, flat, seed, dead):
    """The cell list's pairs are the double loop's, same order: dense cell table (a compact
    swarm), sorted keys (a spread one: 1e6 m), crowded cells (insertion sort and ``sort``)."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(-spread, spread, (n, 3))
    p[: n // 2] = p[: n // 2] * 1e-3  # a dense cluster: many candidates per vehicle
    if flat:
        p[:, 2] = 40.0
    alive = rng.uniform(size=n) >= dead
    got = _neighbours.cell_pairs(p, alive, range_m)
    np.testing.assert_array_equal(got, _brute_pairs(p, alive, range_m))


def test_pairwise_sum_is_numpys_sum():
    rng = np.random.default_rng(3)
    for n in (1, 5, 7, 8, 9, 16, 31, 128, 129, 257, 1000, 5003):
        a = rng.standard_normal(n) * rng.uniform(1, 1e4, n)
        assert pairwise_sum(a, 0, n) == a.sum()


@pytest.mark.parametrize("mode", ["decentralized", "centralized"])
def test_safety_filter_in_the_loop(mode):
    """The filter runs in the simulator's compiled loop and in the controller's step alike."""
    cfg = load_scenario(
        "paper-obstacles",
        overrides=["run.method=hungarian-dp", f"safety.filter={mode}", "sim.t_end_s=30",
                   "safety.margin_obs_m=6.0"],
    )  # fmt: skip
    prob = build_problem(cfg, method="hungarian-dp", field=None, rng=None)
    res = simulate(prob, rng=np.random.default_rng(0))
    assert res.safety["mode"] == mode and res.safety["steps"] == prob.n_steps
    assert res.safety["modified"] > 0 and res.safety["fallbacks"] == 0
    off = simulate(replace(prob, safety=None), rng=np.random.default_rng(0))
    assert off.safety == {}
    assert not np.array_equal(off.trajectory.p, res.trajectory.p)  # the filter acted
    if mode == "decentralized":  # the one-step path (HIL companion) flies the same
        ctrl = FormationController(prob, rng=np.random.default_rng(0))
        p, v = prob.p0.copy(), prob.v0.copy()
        alive = np.ones(prob.n_vehicles, dtype=bool)
        for k in range(prob.n_steps):
            np.testing.assert_array_equal(p, res.trajectory.p[k])
            p, v, _ = prob.dynamics.step(p, v, ctrl.step(k * prob.dt_s, p, v, alive).u, prob.dt_s)
        assert ctrl.safety_summary()["modified"] == res.safety["modified"]


@pytest.mark.parametrize("comp", ["none", "extrapolate"])
def test_sensing_in_the_compiled_loop_equals_the_sensor_wrapper(comp):
    """Noise, held measurements, neighbour latency and loss: compiled loop == Sensor + step.

    With ``extrapolate`` the compiled step predicts inside ``position_terms``, the
    Sensor in NumPy before ``FormationController.step``: the two must agree bit for bit.
    """
    from dpafsa.sensing import Sensor

    over = ["run.method=dpaf-sa", "sim.t_end_s=12", f"sensing.neighbour_compensation={comp}"]
    cfg = load_scenario("paper-obstacles-noisy", overrides=over)
    prob = build_problem(cfg, method="dpaf-sa", field=None, rng=None)
    res = simulate(prob, rng=np.random.default_rng(5))
    exact = simulate(replace(prob, sensing=None), rng=np.random.default_rng(5))
    assert not np.array_equal(res.trajectory.p, exact.trajectory.p)  # the noise acts
    if comp == "extrapolate":  # the compensation acts
        plain = replace(prob, sensing=replace(prob.sensing, neighbour_compensation="none"))
        assert not np.array_equal(
            simulate(plain, rng=np.random.default_rng(5)).trajectory.p, res.trajectory.p
        )
    rng = np.random.default_rng(5)
    sensor = Sensor(prob.sensing, rng, n_vehicles=8, dt_s=prob.dt_s, n_steps=prob.n_steps)
    assert sensor.draws.exchange and sensor.draws.latency_steps == 5
    assert sensor.draws.compensate == (comp == "extrapolate")
    ctrl = FormationController(prob, rng=rng)
    p, v = prob.p0.copy(), prob.v0.copy()
    alive = np.ones(8, dtype=bool)
    for k in range(prob.n_steps):
        np.testing.assert_array_equal(p, res.trajectory.p[k])
        seen = sensor.step(k, p, v)
        out = ctrl.step(k * prob.dt_s, seen.p, seen.v, alive, neighbours=seen.neighbours)
        p, v, _ = prob.dynamics.step(p, v, out.u, prob.dt_s)


def test_position_terms_extrapolate_received_states_to_the_true_positions():
    """Kernel oracle: a view lagged by its age at constant velocity, compensated, gives the
    position terms of the true current positions (to 1e-12); uncompensated it does not."""
    rng = np.random.default_rng(11)
    n, dt, k1 = 6, 0.02, 0.5
    p = rng.normal(size=(n, 3)) * 50
    vel = rng.normal(size=(n, 3)) * 4
    offsets = rng.normal(size=(n, 3)) * 10
    slot_of = rng.permutation(n).astype(np.int64)
    leader_p = rng.normal(size=3)
    receivers = np.arange(1, n, dtype=np.int64)  # a chain over the slots
    senders = np.arange(0, n - 1, dtype=np.int64)
    pinned = np.zeros(n, dtype=np.bool_)
    pinned[0] = True
    age = rng.integers(0, 12, size=(n, n)).astype(np.int64)
    np.fill_diagonal(age, 0)
    rx_step = 40 - age  # own measurement at step 40, neighbour j's at 40 - age[i, j]
    view = np.empty((n, n, 6))
    view[..., :3] = p[None] - vel[None] * (age * dt)[..., None]
    view[..., 3:] = vel[None]
    work = pipeline.step_scratch(n, n)
    form = structures.Formation(np.zeros((n, 3)), receivers, senders, pinned, slot_of, 0)

    def terms(v_, use_view, comp):
        out = np.empty((n, 3))
        view = structures.NeighbourView(use_view, v_, rx_step, comp)
        pipeline.position_terms(p, offsets, form, leader_p, view, k1, k1, dt, work, out)
        return out

    truth = terms(np.zeros((0, 0, 6)), False, False)
    np.testing.assert_allclose(terms(view, True, True), truth, rtol=0, atol=1e-12)
    assert np.abs(terms(view, True, False) - truth).max() > 1e-3
    # all ages zero: compensation is the identity, bit for bit
    now = np.concatenate([np.broadcast_to(p, (n, n, 3)), view[..., 3:]], axis=-1)
    rx_step[:] = 40
    np.testing.assert_array_equal(terms(now, True, True), terms(now, True, False))


def test_kernel_call_types_each_layout_and_reuses_structures():
    """KernelCall: the same results as numba's own dispatch for C-contiguous, strided and
    read-only arrays inside a structure (each gets its own specialisation)."""
    from numba import njit

    @njit
    def weighted(vehicles, w):
        s = 0.0
        for i in range(vehicles.p.shape[0]):
            if vehicles.alive[i]:
                s += w * (vehicles.p[i, 0] + 2.0 * vehicles.v[i, 2])
        return s

    call = structures.KernelCall(weighted)
    rng = np.random.default_rng(0)
    big = rng.normal(size=(10, 6))
    ro = big[:, :3].copy()
    ro.flags.writeable = False
    alive = rng.uniform(size=10) > 0.3
    for p in (big[:, :3].copy(), big[:, 3:], big[::2, :3], ro):
        n = p.shape[0]
        vs = structures.VehicleState(p, big[:n, 3:].copy(), alive[:n].copy())
        assert call(vs, 0.5) == weighted(vs, 0.5)
        assert call(vs, 0.5) == weighted(vs, 0.5)  # the structure again, by identity
