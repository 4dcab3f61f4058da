"""dpafsa.envs: the PettingZoo/Gymnasium APIs, seeding, and the oracles of the step.

Oracles: the simulator (a zero residual flies ``dpafsa run``'s trajectory, with
sensing, faults and the safety filter), W separate one-world environments (the
vectorised form), a brute-force NumPy observation and reward, and free flight
(a zero full action coasts).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pettingzoo")

from gymnasium.utils.env_checker import check_env  # noqa: E402
from pettingzoo.test import parallel_api_test, parallel_seed_test  # noqa: E402

from dpafsa.envs import (  # noqa: E402
    FormationEnv,
    FormationParallelEnv,
    FormationVectorEnv,
    WorldBatch,
)
from dpafsa.envs.layout import ObservationLayout  # noqa: E402
from dpafsa.experiments.runner import run_config  # noqa: E402
from dpafsa.scenario import load_scenario  # noqa: E402

SHORT = ["sim.t_end_s=1"]


def _zero_residual_positions(cfg, trial):
    b = WorldBatch(cfg, n_worlds=1)
    b.reset([0], [trial])
    out = [b.worlds.p[0].copy()]
    zero = np.zeros((1, b.n_vehicles, 3))
    for _ in range(b.n_steps):
        b.step(zero)
        out.append(b.worlds.p[0].copy())
    return np.array(out), b


@pytest.mark.parametrize(
    ("scenario", "overrides"),
    [
        ("paper-obstacles", ["sim.t_end_s=2"]),
        ("paper-obstacles-noisy", ["sim.t_end_s=2"]),  # noise, latency, loss
        ("safety-forest", ["sim.t_end_s=2", "safety.filter=decentralized"]),
        (
            "paper-obstacles",
            ["sim.t_end_s=1.5", "faults.vehicle_failures=[{vehicle: 2, t_s: 0.5}]"],
        ),
        ("apf-trap", ["sim.t_end_s=12"]),  # escape proposals (draws between SA events)
    ],
)
def test_zero_residual_flies_dpafsa_run(scenario, overrides):
    cfg = load_scenario(scenario, overrides=[*overrides, "sim.record_every=1", "run.trial=3"])
    p_env, b = _zero_residual_positions(cfg, 3)
    out = run_config(cfg)
    ref = out.result.trajectory
    assert p_env.shape == ref.p.shape
    assert np.max(np.abs(p_env - ref.p)) <= 1e-9
    assert b.worlds.alive[0].tolist() == ref.alive[-1].tolist()
    ctrl = b.controllers[0]
    escape = {"accepted": ctrl.escape.n_accepted, "rejected": ctrl.escape.n_rejected}
    assert escape == (out.result.escape or {"accepted": 0, "rejected": 0})
    if scenario == "apf-trap":
        assert escape["accepted"] > 0


def test_reset_seed_is_the_compare_trial():
    cfg = load_scenario("paper-obstacles", overrides=SHORT)
    env = FormationParallelEnv(cfg)
    for k in (0, 5):
        env.reset(seed=k)
        ref = run_config(load_scenario("paper-obstacles", overrides=[*SHORT, f"run.trial={k}"]))
        np.testing.assert_array_equal(env.batch.worlds.p[0], ref.result.trajectory.p[0])
    assert env.trial == 5


def test_parallel_api():
    parallel_api_test(FormationParallelEnv("paper-obstacles", overrides=SHORT), num_cycles=60)


def test_parallel_seed():
    parallel_seed_test(
        lambda: FormationParallelEnv("paper-obstacles", overrides=SHORT), num_cycles=60
    )


@pytest.mark.filterwarnings("ignore:.*Box observation space m.*:UserWarning")
@pytest.mark.filterwarnings("ignore:.*alternative render modes.*:UserWarning")
def test_gymnasium_check_env():
    check_env(FormationEnv("paper-obstacles", overrides=SHORT), skip_render_check=True)


def _episode(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    rewards = []
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        out.append(obs)
        rewards.append(r)
        if term or trunc:
            break
    return np.array(out), np.array(rewards)


def test_episodes_bit_identical_for_a_seed():
    rng = np.random.default_rng(7)
    env1 = FormationEnv("paper-obstacles", overrides=SHORT)
    acts = rng.uniform(-1, 1, (60, *env1.action_space.shape)).astype(np.float32)
    o1, r1 = _episode(env1, 2, acts)
    o2, r2 = _episode(FormationEnv("paper-obstacles", overrides=SHORT), 2, acts)
    o3, _ = _episode(env1, 3, acts)
    assert np.array_equal(o1, o2) and np.array_equal(r1, r2)
    assert not np.array_equal(o1, o3)  # another trial is another start


def test_vector_env_equals_separate_worlds():
    w, steps = 3, 20
    vec = FormationVectorEnv("paper-obstacles", n_worlds=w, overrides=SHORT)
    rng = np.random.default_rng(1)
    acts = rng.uniform(-1, 1, (steps, *vec.action_space.shape)).astype(np.float32)
    obs, _ = vec.reset(seed=4)
    seq = [obs]
    rew = []
    for a in acts:
        obs, r, *_ = vec.step(a)
        seq.append(obs)
        rew.append(r)
    seq, rew = np.array(seq), np.array(rew)
    for j in range(w):
        o, r = _episode(FormationEnv("paper-obstacles", overrides=SHORT), 4 + j, acts[:, j])
        np.testing.assert_array_equal(seq[:, j], o)
        np.testing.assert_array_equal(rew[:, j], r)


def test_vector_env_autoresets_to_the_next_trials():
    vec = FormationVectorEnv("paper-obstacles", n_worlds=2, overrides=["sim.t_end_s=0.1"])
    vec.reset(seed=10)
    zero = np.zeros(vec.action_space.shape, np.float32)
    for _ in range(5):
        _, _, term, trunc, info = vec.step(zero)
    assert trunc.all() and not term.any()
    obs, r, term, trunc, info = vec.step(zero)  # the reset step
    assert info["trial"].tolist() == [12, 13]
    assert not (term.any() or trunc.any()) and np.all(r == 0.0)
    ref, _ = FormationEnv("paper-obstacles", overrides=["sim.t_end_s=0.1"]).reset(seed=13)
    np.testing.assert_array_equal(obs[1], ref)


def _brute_force_obs(b: WorldBatch, w: int):
    """The observation and reward of every agent of world w, recomputed in NumPy."""
    lay, wo, problem = b.layout, b.worlds, b.problems[w]
    k = int(wo.k[w])
    p, v, alive = wo.p[w], wo.v[w], wo.alive[w]
    slots = b.slots(w)
    lp, lv = b.missions[w].leader_p[k], b.missions[w].leader_v[k]
    rp = b.reward_params
    d_obs, g_obs = problem.obstacles.distance_and_gradient(p)
    n = b.n_vehicles
    obs = np.zeros((n, lay.size))
    rew = np.zeros(n)
    for i in range(n):
        if not alive[i]:
            continue
        s = wo.formations[w].slot_of[i]
        c = slots[s] if s >= 0 else np.zeros(3)
        e = p[i] - (lp + c) if s >= 0 else np.zeros(3)
        obs[i, lay.error], obs[i, lay.velocity], obs[i, lay.slot] = e, v[i] - lv, c
        others = [j for j in range(n) if j != i and alive[j]]
        dist = np.array([np.linalg.norm(p[j] - p[i]) for j in others])
        for q, jj in enumerate(np.argsort(dist, kind="stable")[: lay.k_neighbours]):
            j = others[jj]
            obs[i, lay.neighbour(q)] = [*(p[j] - p[i]), *(v[j] - v[i]), 1.0]
        for q, m in enumerate(np.argsort(d_obs[i], kind="stable")[: lay.m_obstacle_points]):
            obs[i, lay.obstacle(q)] = [*(-d_obs[i, m] * g_obs[i, m]), 1.0]
        short = (
            np.maximum(0.0, rp.d_min_m - dist).sum() + np.maximum(0.0, rp.d_min_m - d_obs[i]).sum()
        )
        hit = (dist < rp.contact_uav_m).any() or (d_obs[i] < rp.contact_obs_m).any()
        u2 = float(np.sum(b.u_applied[w, i] ** 2))
        rew[i] = (
            -b.dt_s * (rp.w_error * np.linalg.norm(e) + rp.w_separation * short + rp.w_effort * u2)
            - rp.w_collision * hit
        )
    return obs, rew


def test_observation_and_reward_match_brute_force():
    # after random actions and a failure, two vehicles are put in contact
    cfg = load_scenario(
        "paper-obstacles",
        overrides=[
            *SHORT,
            "env.observation.k_neighbours=3",
            "env.observation.m_obstacle_points=4",
            "faults.vehicle_failures=[{vehicle: 5, t_s: 0.2}]",
        ],
    )
    b = WorldBatch(cfg, n_worlds=2)
    b.reset([0, 1], [0, 1])
    rng = np.random.default_rng(3)
    for _ in range(15):
        res = b.step(rng.uniform(-3, 3, (2, b.n_vehicles, 3)))
    b.worlds.p[1, 1] = b.worlds.p[1, 0] + [0.05, 0.03, 0.02]  # 0.06 m < 2 r_o
    res = b.observe()
    assert not res.alive[0, 5] and res.contact[1, 0] and res.contact[1, 1]
    assert res.terminated.tolist() == [False, True]
    for w in range(2):
        obs, rew = _brute_force_obs(b, w)
        np.testing.assert_allclose(res.obs[w], obs.astype(np.float32), rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(res.reward[w], rew, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("m_points", [0, 1, 2, 3])
def test_observation_near_obstacles_matches_brute_force(m_points):
    # the observation evaluates an obstacle's distance only where its lower bound
    # cannot exclude it; vehicles scattered around (and into) the obstacles, some on
    # the same point (equal distances), must see what every distance evaluated gives
    cfg = load_scenario(
        "paper-obstacles", overrides=[*SHORT, f"env.observation.m_obstacle_points={m_points}"]
    )
    b = WorldBatch(cfg, n_worlds=1)
    b.reset([0], [0])
    geom = b.worlds.fields[0].geom
    rng = np.random.default_rng(7)
    for _ in range(40):
        around = geom[rng.integers(0, geom.shape[0], b.n_vehicles), :2]
        heights = rng.uniform(0, 45, b.n_vehicles)
        p = np.column_stack([around + rng.uniform(-12, 12, around.shape), heights])
        p[1] = p[0]  # a tie between two agents' views
        b.worlds.p[0] = p
        res = b.observe()
        obs, rew = _brute_force_obs(b, 0)
        np.testing.assert_allclose(res.obs[0], obs.astype(np.float32), rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(res.reward[0], rew, rtol=1e-12, atol=1e-12)


def test_work_arrays_are_capacities():
    # the batch sizes its work arrays to the most slots and obstacles a world brings;
    # larger ones (another world's) change nothing, and they never shrink
    cfg = load_scenario("paper-obstacles", overrides=SHORT)
    a, b = WorldBatch(cfg, n_worlds=1), WorldBatch(cfg, n_worlds=1)
    b._fit_scratch(40, 30)
    b._fit_scratch(2, 1)
    assert b.scratch.work.inv.shape[0] == 40 and b.scratch.d_ob.shape[0] == 30
    rng = np.random.default_rng(5)
    ra, rb = a.reset([0], [2]), b.reset([0], [2])
    for _ in range(20):
        act = rng.uniform(-2, 2, (1, a.n_vehicles, 3))
        ra, rb = a.step(act), b.step(act)
        np.testing.assert_array_equal(ra.obs, rb.obs)
        np.testing.assert_array_equal(ra.reward, rb.reward)
    np.testing.assert_array_equal(a.worlds.p, b.worlds.p)


def test_actions_are_checked_and_clipped():
    cfg = load_scenario("paper-obstacles", overrides=SHORT)
    b = WorldBatch(cfg, n_worlds=2)
    with pytest.raises(ValueError, match="reset every world"):
        b.step(np.zeros((2, b.n_vehicles, 3)))
    b.reset([0, 1], [0, 1])
    bad = np.zeros((2, b.n_vehicles, 3))
    bad[1, 3, 2] = np.nan
    with pytest.raises(ValueError, match="action: must be finite"):
        b.step(bad)
    with pytest.raises(ValueError, match=r"action: expected shape \(2, 8, 3\)"):
        b.step(np.zeros((2, 3)))
    b.step(bad, np.array([True, False]))  # a world not stepped: its actions are ignored
    assert b.worlds.k.tolist() == [1, 0]
    # full actions beyond a_max are scaled onto it: equal to a_max itself, bit for bit
    cfg = load_scenario("paper-obstacles", overrides=[*SHORT, "env.action=full"])
    big, edge = WorldBatch(cfg, n_worlds=1), WorldBatch(cfg, n_worlds=1)
    big.reset([0], [0])
    edge.reset([0], [0])
    up = np.zeros((1, big.n_vehicles, 3))
    up[..., 2] = 1.0
    big.step(up, scale=1e6)
    edge.step(up, scale=big.a_max_mps2)
    np.testing.assert_array_equal(big.u_cmd, edge.u_cmd)
    assert np.allclose(np.linalg.norm(big.u_cmd, axis=-1), big.a_max_mps2)


def test_layout_slices_tile_the_row():
    lay = ObservationLayout(2, 3)
    cover = np.zeros(lay.size, int)
    for s in (lay.error, lay.velocity, lay.slot, *map(lay.neighbour, range(2))):
        cover[s] += 1
    for q in range(3):
        cover[lay.obstacle(q)] += 1
    assert lay.size == 9 + 14 + 12 and np.all(cover == 1)
    with pytest.raises(IndexError):
        lay.neighbour(2)


def test_full_zero_action_coasts():
    cfg = load_scenario("paper-open", overrides=["sim.t_end_s=0.5", "env.action=full"])
    b = WorldBatch(cfg, n_worlds=1)
    b.reset([0], [0])
    p0, v0 = b.worlds.p[0].copy(), b.worlds.v[0].copy()
    for _ in range(b.n_steps):
        b.step(np.zeros((1, b.n_vehicles, 3)))
    np.testing.assert_allclose(b.worlds.p[0], p0 + v0 * 0.5, atol=1e-9)


def test_safety_filter_filters_the_actions():
    # vehicle 1 put 2 m from vehicle 0, closing at 4 m/s, both pushed together at a_max
    # (full actions): the step's input is what the scenario's filter (its public API)
    # makes of the actions
    over = ["sim.t_end_s=1", "safety.filter=decentralized", "env.action=full"]
    b = WorldBatch(load_scenario("paper-obstacles", overrides=over), n_worlds=1)
    b.reset([0], [0])
    b.step(np.zeros((1, b.n_vehicles, 3)))
    wo = b.worlds
    wo.p[0, 1] = wo.p[0, 0] + [2.0, 0.0, 0.0]
    wo.v[0, 0], wo.v[0, 1] = [2.0, 0.0, 0.0], [-2.0, 0.0, 0.0]
    a = np.zeros((1, b.n_vehicles, 3))
    a[0, 0, 0], a[0, 1, 0] = 5.0, -5.0
    p, v, alive = wo.p[0].copy(), wo.v[0].copy(), wo.alive[0].copy()
    b.step(a)
    u_nom = a[0]
    res = b.problems[0].safety.filter(p, v, u_nom, alive)
    assert res.n_modified >= 2
    np.testing.assert_array_equal(b.u_cmd[0], res.u)
    assert np.linalg.norm(b.u_cmd[0, :2] - u_nom[:2]) > 1.0


def test_unsupported_scenarios_fail_in_one_line():
    with pytest.raises(ValueError, match="safety.filter"):
        WorldBatch(load_scenario("paper-obstacles", overrides=["safety.filter=centralized"]))
    with pytest.raises(ValueError, match="n_worlds"):
        WorldBatch(load_scenario("paper-obstacles"), n_worlds=0)


# ---------------------------------------------------------------------------- learning, policies
LEARN = [
    "sim.t_end_s=4",
    "sim.dt_s=0.1",
    "run.method=static",
    "env.action=full",
    "env.observation.k_neighbours=0",
    "env.observation.m_obstacle_points=0",
]


def test_es_smoke_learns_to_fly_towards_the_slots():
    """What this shows: from the zero policy (full actions: the vehicles coast) 15 ES
    updates of a 30-parameter linear policy raise the return on held-out trials, i.e.
    the environment gives a usable learning signal.  Not that a learnt policy beats
    the method: the zero residual is the method, and this test does not compare with it."""
    from dpafsa.envs.es import episode_returns, evolve_linear_policy

    cfg = load_scenario("paper-open", overrides=LEARN)
    res = evolve_linear_policy(cfg, updates=15, pairs=4, sigma=0.02, learning_rate=0.001)
    b = WorldBatch(cfg, n_worlds=4)
    theta = np.concatenate([res.policy.weights.ravel(), res.policy.bias])
    held_out = np.arange(100, 104)
    learnt = episode_returns(b, np.tile(theta, (4, 1)), held_out)
    zero = episode_returns(b, np.zeros((4, theta.size)), held_out)
    assert np.all(learnt > zero)
    assert learnt.mean() > zero.mean() + 0.05 * abs(zero.mean())
    assert res.returns[-5:].mean() > res.returns[0]


def test_zero_policy_is_its_method_in_run_and_compare(tmp_path):
    from dpafsa.envs import LinearPolicy, load_policy, save_linear_policy
    from dpafsa.experiments.montecarlo import ExperimentError, parse_methods
    from dpafsa.experiments.trials import TrialTask, deterministic_view, run_trial
    from dpafsa.scenario import dump_scenario

    d = ObservationLayout(4, 2).size
    path = save_linear_policy(
        tmp_path / "zero.npz", LinearPolicy(np.zeros((d, 3)), np.zeros(3), "dpaf-sa")
    )
    back = load_policy(path)
    assert back.method == "dpaf-sa" and back.action == "residual" and back.k_neighbours == 4
    np.testing.assert_array_equal(back.weights, 0.0)
    method = f"policy:{path}"
    assert parse_methods(f"dpaf-sa,{method}") == ["dpaf-sa", method]
    cfg = load_scenario("paper-obstacles", overrides=["sim.t_end_s=2"])
    text = dump_scenario(cfg)
    recs = [deterministic_view(run_trial(TrialTask(text, m, 0, 2))) for m in ("dpaf-sa", method)]
    assert recs[1]["method"] == method
    for key in ("metrics", "error_curve", "initial_positions_m", "allocator_status_counts"):
        assert recs[0][key] == recs[1][key], key
    (tmp_path / "bad.npz").write_bytes(b"not a policy")
    with pytest.raises(ExperimentError, match="not a dpafsa policy file"):
        parse_methods(f"policy:{tmp_path / 'bad.npz'}")


def test_learn_policy_example_runs(tmp_path, capsys):
    # running an example only proves it does not crash; the oracles are above.  Its
    # main() runs in this process (as tests/test_examples.py runs the other examples):
    # a new interpreter would spend ~7 s compiling the typed-list methods WorldBatch
    # uses (numba does not cache those), which this process has compiled already
    from example_scripts import load_example

    out = tmp_path / "learn"
    load_example("learn_policy.py").main(["--quick", "--out", str(out)])
    assert (out / "policy.npz").is_file() and (out / "learning_curve.png").is_file()
    assert "held-out return" in capsys.readouterr().out
