"""The reading options of docs/MODEL.md sec. 18: scenario keys whose defaults are today's law.

``control.virtual_centre_weight`` / ``control.virtual_centre_for`` (the reference Eq. 8
tracks, ``pipeline.tracked_reference``), ``control.k_u0`` (the pinning gain) and
``metrics.reference`` (what the trajectory records as the leader, so what the metrics
measure against).

Oracles: neutral values fly the defaults bit for bit (and the goldens,
``tests/test_golden.py``, are unchanged); the compiled blend equals the NumPy one of
``tests/reference_law.py`` (whose differential cases with these options are in
``tests/test_step_kernel.py``); an analytic one: with every slot pinned, no obstacles
and no saturation, the mean of Eq. 8 over the vehicles gives, for the x-y centroid
error e = cbar - p_0 to the leader, e'' = -(1 - w) (k_u0 e + k_u2 e') (z: the full
gains), which the exact zero-order hold of Eq. 1 integrates as a linear recursion the
run must follow; and the one-step paths (``FormationController.step``, the learning
environments, a learnt policy's run) against a run.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference_law import tracked_reference as tracked_reference_np

from dpafsa.control import pipeline
from dpafsa.control.consensus import ConsensusGains
from dpafsa.control.controller import FormationController
from dpafsa.control.structures import Leader, VehicleState, control_params
from dpafsa.experiments.runner import run_config
from dpafsa.formation import PAPER_SQUARE
from dpafsa.methods import METHODS, MethodSpec
from dpafsa.scenario import ScenarioError, build_problem, load_scenario
from dpafsa.scenario.schema import MetricsConfig
from dpafsa.scenario.schema_control import ControlConfig
from dpafsa.sim import simulate

READING = "not in the paper; reading option (docs/MODEL.md sec. 18)"


# ----------------------------------------------------------------------------- the schema
def test_defaults_are_todays_law_and_say_they_are_readings():
    cfg = load_scenario("paper-obstacles")
    c = cfg.control
    assert (c.virtual_centre_weight, c.virtual_centre_for, c.k_u0) == (0.0, "dpaf-sa", None)
    assert cfg.metrics.reference == "leader"
    fields = ControlConfig.model_fields
    for name in ("virtual_centre_weight", "virtual_centre_for", "k_u0"):
        assert READING in fields[name].description, name
    assert READING in MetricsConfig.model_fields["reference"].description
    assert c.gains() == ConsensusGains(0.5, 1.4, 3.0)  # the reference keys are not gains
    prob = build_problem(cfg)
    assert (prob.virtual_centre_weight, prob.metrics_reference) == (0.0, "leader")
    ctl = control_params(prob)
    assert ctl.k0 == ctl.k1 and ctl.virtual_centre_weight == 0.0


@pytest.mark.parametrize(
    ("override", "path"),
    [
        ("control.virtual_centre_weight=1.5", "control.virtual_centre_weight"),
        ("control.virtual_centre_weight=-0.1", "control.virtual_centre_weight"),
        ("control.virtual_centre_for=hungarian-dp", "control.virtual_centre_for"),
        ("control.k_u0=0", "control.k_u0"),
        ("control.k_u0=-1.0", "control.k_u0"),
        ("metrics.reference=centroid", "metrics.reference"),
    ],
)
def test_bad_values_fail_in_one_line_naming_the_field(override, path):
    with pytest.raises(ScenarioError) as err:
        load_scenario("paper-open", overrides=[override])
    msg = str(err.value)
    assert "\n" not in msg and path in msg, msg


def test_core_checks_of_the_new_fields():
    with pytest.raises(ValueError, match="control.k_u0"):
        ConsensusGains(0.5, 1.4, 3.0, k_u0=0.0)
    with pytest.raises(ValueError, match="control.k_u0"):
        ConsensusGains(0.5, 1.4, 3.0, k_u0=float("nan"))
    assert ConsensusGains(0.5, 1.4, 3.0).k_pin == 0.5
    assert ConsensusGains(0.5, 1.4, 3.0, k_u0=2.0).k_pin == 2.0
    prob = build_problem(load_scenario("paper-open"))
    with pytest.raises(ValueError, match="virtual_centre_weight"):
        dataclasses.replace(prob, virtual_centre_weight=1.5)
    with pytest.raises(ValueError, match="metrics_reference"):
        dataclasses.replace(prob, metrics_reference="centroid")


@pytest.mark.parametrize("scope", ["dpaf-sa", "all"])
def test_each_method_gets_its_weight(scope):
    over = ["control.virtual_centre_weight=0.4", f"control.virtual_centre_for={scope}"]
    cfg = load_scenario("paper-open", overrides=over)
    for name, spec in METHODS.items():
        want = 0.4 if (scope == "all" or spec.virtual_centre) else 0.0
        assert build_problem(cfg, method=name).virtual_centre_weight == want, name
    assert METHODS["dpaf-sa"].virtual_centre and METHODS["dpaf-sa-penalised"].virtual_centre
    assert not any(METHODS[m].virtual_centre for m in ("hungarian-dp", "static", "milp"))
    # a plug-in's preset that does not say so flies the leader unless the scenario says all
    assert MethodSpec("mine", "hungarian", "cotangent", False, "a plug-in").virtual_centre is False


# ----------------------------------------------------------------------------- defaults
def _flight(scenario, overrides):
    out = run_config(load_scenario(scenario, overrides=overrides))
    return out.result.trajectory, out.metrics.to_dict(), out.metrics_document()


def _assert_same_flight(a, b):
    for name in ("p", "v", "u", "leader_p", "leader_v", "slot_of", "alive"):
        np.testing.assert_array_equal(getattr(a[0], name), getattr(b[0], name), err_msg=name)
    assert a[1] == {**b[1], **{k: a[1][k] for k in ("alloc_ms_median", "alloc_ms_p99")}}


def test_neutral_values_fly_the_defaults_bit_for_bit():
    base = ["run.method=dpaf-sa", "sim.t_end_s=25", "run.trial=1"]  # SA, escape, obstacles
    default = _flight("paper-obstacles", base)
    neutral = _flight(
        "paper-obstacles",
        [*base, "control.virtual_centre_weight=0.0", "control.virtual_centre_for=all",
         "control.k_u0=0.5", "metrics.reference=tracked"],  # k_u0 = k_u1; w = 0: the leader
    )  # fmt: skip
    _assert_same_flight(neutral, default)
    assert neutral[2]["virtual_centre_weight"] == 0.0
    assert neutral[2]["metrics_reference"] == "tracked"
    # a weight for the DPAF-SA presets does not reach Hungarian-DP
    hd = ["run.method=hungarian-dp", "sim.t_end_s=25", "run.trial=1"]
    _assert_same_flight(
        _flight("paper-obstacles", [*hd, "control.virtual_centre_weight=0.7"]),
        _flight("paper-obstacles", hd),
    )
    # ... and the options do act where they apply
    moved = _flight("paper-obstacles", [*base, "control.virtual_centre_weight=0.3"])
    assert moved[2]["virtual_centre_weight"] == 0.3
    assert np.abs(moved[0].p - default[0].p).max() > 1.0
    np.testing.assert_array_equal(moved[0].leader_p, default[0].leader_p)  # still the leader
    pinned = _flight("paper-obstacles", [*base, "control.k_u0=1.0"])
    assert np.abs(pinned[0].p - default[0].p).max() > 1.0


# ----------------------------------------------------------------------------- the blend
@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 12),
    seed=st.integers(0, 2**32 - 1),
    w=st.one_of(st.sampled_from([0.0, 1.0]), st.floats(0.0, 1.0)),
    dead=st.floats(0.0, 1.0),
)
def test_tracked_reference_equals_the_numpy_blend(n, seed, w, dead):
    rng = np.random.default_rng(seed)
    p, v = rng.normal(size=(n, 3)) * 80, rng.normal(size=(n, 3)) * 5
    alive = rng.uniform(size=n) >= dead
    lp, lv = rng.normal(size=3) * 50, rng.normal(size=3) * 3
    prob = build_problem(load_scenario("paper-open"))
    control = control_params(dataclasses.replace(prob, virtual_centre_weight=w))
    ref = pipeline.tracked_reference(VehicleState(p, v, alive), Leader(lp, lv), control)
    r, v_r = tracked_reference_np(p, v, alive, lp, lv, w)
    np.testing.assert_allclose(ref.p, r, rtol=1e-15, atol=1e-12)
    np.testing.assert_allclose(ref.v, v_r, rtol=1e-15, atol=1e-12)
    assert ref.p[2] == lp[2] and ref.v[2] == lv[2]  # the altitude stays the leader's
    if w == 0.0 or not alive.any():
        np.testing.assert_array_equal(ref.p, lp)
        np.testing.assert_array_equal(ref.v, lv)
    elif w == 1.0:  # the x-y centroid of the alive vehicles itself
        np.testing.assert_allclose(ref.p[:2], p[alive, :2].mean(axis=0), rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(ref.v[:2], v[alive, :2].mean(axis=0), rtol=1e-12, atol=1e-9)


# ----------------------------------------------------------------------------- analytic
def _pinned_square(w, k_u0, reference):
    """8 UAVs within 1.5 m (per axis) of the paper square's slots, every slot pinned, no
    obstacles, a slow leader: no saturation, no repulsion (slots 30 m apart, R_o = 8 m)."""
    rng = np.random.default_rng(4)
    start = np.array([0.0, 0.0, 40.0]) + PAPER_SQUARE + rng.uniform(-1.5, 1.5, size=(8, 3))
    rows = ", ".join(f"[{x!r}, {y!r}, {z!r}]" for x, y, z in start.tolist())
    over = [
        "run.method=static", "topology.kind=all-pinned", "sim.t_end_s=20",
        "leader.velocity_mps=[0.5, 0.5, 0.0]", f"vehicles.initial_positions_m=[{rows}]",
        f"control.virtual_centre_weight={w}", "control.virtual_centre_for=all",
        f"metrics.reference={reference}",
    ]  # fmt: skip
    if k_u0 is not None:
        over.append(f"control.k_u0={k_u0}")
    cfg = load_scenario("paper-open", overrides=over)
    return build_problem(cfg, method="static")


@pytest.mark.parametrize(
    ("w", "k_u0", "reference"),
    [(0.5, None, "tracked"), (0.3, 1.2, "leader"), (0.8, 0.3, "tracked"), (1.0, None, "tracked")],
)
def test_centroid_error_decays_with_the_reduced_gains(w, k_u0, reference):
    """e = cbar - p_0: e'' = -(1-w) (k_u0 e + k_u2 e') in x-y, -(k_u0 e + k_u2 e') in z, as
    the exact zero-order hold of Eq. 1 (w = 1: no restoring force at all, e drifts)."""
    prob = _pinned_square(w, k_u0, reference)
    res = simulate(prob, rng=np.random.default_rng(0))
    tr = res.trajectory
    g = prob.gains
    k0, k2, dt = g.k_pin, g.k_u2, prob.dt_s
    assert np.linalg.norm(tr.u, axis=-1).max() < 0.8 * prob.dynamics.a_max_mps2  # no saturation
    assert np.abs(res.trajectory.slot_of - np.arange(8)).max() == 0  # static: sum of c_i = 0
    lead = np.stack([prob.leader.state(t)[0] for t in tr.t])
    lead_v = np.stack([prob.leader.state(t)[1] for t in tr.t])
    e_run = tr.p.mean(axis=1) - lead
    e, de = e_run[0].copy(), tr.v[0].mean(axis=0) - lead_v[0]
    scale = np.array([1.0 - w, 1.0 - w, 1.0])
    e_pred = [e.copy()]
    for _ in range(len(tr.t) - 1):
        a = -scale * (k0 * e + k2 * de)
        e, de = e + de * dt + 0.5 * a * dt * dt, de + a * dt
        e_pred.append(e.copy())
    np.testing.assert_allclose(e_run, np.array(e_pred), rtol=0, atol=1e-8)
    if w < 1:  # it decays, and more slowly than w = 0 would make it
        assert np.abs(e_run[-1, :2]).max() < 0.5 * np.abs(e_run[0, :2]).max()
    cbar = tr.p.mean(axis=1)
    want = lead.copy()
    want[:, :2] = lead[:, :2] + w * (cbar[:, :2] - lead[:, :2])
    if reference == "tracked":  # the recorded leader is r(t) of the states flown
        np.testing.assert_allclose(tr.leader_p, want, rtol=1e-12, atol=1e-9)
    else:
        np.testing.assert_allclose(tr.leader_p, lead, rtol=1e-12, atol=1e-9)


def test_w_one_tracked_formation_error_is_the_shape_error():
    """w = 1, metrics.reference tracked: the formation error is the error of the shape about
    the swarm's own x-y centroid (at the leader's altitude), whatever the leader does."""
    prob = _pinned_square(1.0, None, "tracked")
    out = simulate(prob, rng=np.random.default_rng(0)).trajectory
    from dpafsa.metrics.formation import slot_error_vectors

    centre = out.p.mean(axis=1)
    centre[:, 2] = np.stack([prob.leader.state(t)[0] for t in out.t])[:, 2]
    shape = out.p - centre[:, None, :] - PAPER_SQUARE[None]
    err = slot_error_vectors(out.p, out.leader_p, out.slots, out.slot_of, out.alive)
    np.testing.assert_allclose(err, shape, rtol=0, atol=1e-9)


# ----------------------------------------------------------------------------- other paths
READ = ["control.virtual_centre_weight=0.3", "control.k_u0=0.8", "metrics.reference=tracked"]


def test_the_options_reach_formation_controller_step():
    """The HIL companion's path (FormationController.step, then Eq. 1) flies the run with the
    options, and ``recorded_leader`` is what the run records."""
    cfg = load_scenario("paper-obstacles", overrides=["run.method=dpaf-sa", "sim.t_end_s=8", *READ])
    prob = build_problem(cfg, method="dpaf-sa")
    ref = simulate(prob, rng=np.random.default_rng(3)).trajectory
    plain = simulate(build_problem(load_scenario("paper-obstacles", overrides=["sim.t_end_s=8"])),
                     rng=np.random.default_rng(3)).trajectory  # fmt: skip
    assert np.abs(plain.p - ref.p).max() > 0.1  # the options act
    ctrl = FormationController(prob, rng=np.random.default_rng(3))
    p, v = prob.p0.copy(), prob.v0.copy()
    alive = np.ones(prob.n_vehicles, dtype=bool)
    for k in range(prob.n_steps):
        np.testing.assert_array_equal(p, ref.p[k])
        lp, lv = ctrl.recorded_leader(*prob.leader.state(k * prob.dt_s), p, v, alive)
        np.testing.assert_allclose(lp, ref.leader_p[k], rtol=1e-15, atol=1e-12)
        np.testing.assert_allclose(lv, ref.leader_v[k], rtol=1e-15, atol=1e-12)
        out = ctrl.step(k * prob.dt_s, p, v, alive)
        p, v, _ = prob.dynamics.step(p, v, out.u, prob.dt_s)


@pytest.mark.parametrize("scenario", ["paper-obstacles", "paper-obstacles-noisy"])
def test_zero_residual_flies_the_run_with_the_options(scenario):
    pytest.importorskip("pettingzoo")
    from dpafsa.envs import WorldBatch

    cfg = load_scenario(
        scenario, overrides=["sim.t_end_s=2", "sim.record_every=1", "run.trial=3", *READ]
    )
    b = WorldBatch(cfg, n_worlds=1)
    b.reset([0], [3])
    p_env = [b.worlds.p[0].copy()]
    zero = np.zeros((1, b.n_vehicles, 3))
    for _ in range(b.n_steps):
        b.step(zero)
        p_env.append(b.worlds.p[0].copy())
    ref = run_config(cfg).result.trajectory
    assert np.max(np.abs(np.array(p_env) - ref.p)) <= 1e-9
    plain = run_config(load_scenario(scenario, overrides=["sim.t_end_s=2", "run.trial=3"]))
    assert np.abs(plain.result.trajectory.p - ref.p).max() > 1e-3  # the options act


def test_a_zero_policy_records_the_tracked_reference_as_its_method_does(tmp_path):
    pytest.importorskip("pettingzoo")
    from dpafsa.envs import LinearPolicy, save_linear_policy
    from dpafsa.envs.layout import ObservationLayout
    from dpafsa.experiments.trials import TrialTask, deterministic_view, run_trial
    from dpafsa.scenario import dump_scenario

    d = ObservationLayout(4, 2).size
    path = save_linear_policy(
        tmp_path / "zero.npz", LinearPolicy(np.zeros((d, 3)), np.zeros(3), "dpaf-sa")
    )
    cfg = load_scenario("paper-obstacles", overrides=["sim.t_end_s=2", *READ])
    text = dump_scenario(cfg)
    recs = [
        deterministic_view(run_trial(TrialTask(text, m, 0, 2)))
        for m in ("dpaf-sa", f"policy:{path}")
    ]
    assert (recs[0]["virtual_centre_weight"], recs[0]["metrics_reference"]) == (0.3, "tracked")
    for key in ("metrics", "error_curve", "virtual_centre_weight", "metrics_reference"):
        assert recs[0][key] == recs[1][key], key
