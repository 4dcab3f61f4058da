"""Throughput of the environments (for ``dpafsa bench``), beside a yardstick from the same run.

Rows have the keys of ``dpafsa.experiments.bench`` (``name``, ``median``,
``p99``, ``unit``, ``target``, ``yardstick``, ``yardstick_value``, ``ratio``);
the unit is agent-steps per second (one vehicle, one control step), and
``ratio`` = ours / yardstick (how many times the naive loop's rate).  The
yardstick is the naive NumPy loop of the same law on the same scenario
(``naive_run``: one Python iteration per step, what a user would write
without dpafsa), timed in the same process.  Timings depend on the machine and
its load: numbers from a shared machine are indicative only.
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ["bench_envs"]

SCENARIO = "paper-obstacles"


def _rate_row(name, rates, target, yardstick, yard_rate, **extra) -> dict:
    med = float(np.median(rates))
    return {
        "name": name,
        "median": med,
        "p99": float(np.min(rates)),  # the slowest repeat (rates: lower is worse)
        "unit": "agent-steps/s",
        "target": target,
        "yardstick": yardstick,
        "yardstick_value": float(yard_rate),
        "ratio": med / float(yard_rate),
        **extra,
    }


def _naive_rate(method: str, t_end_s: float) -> float:
    """Agent-steps/s of the naive NumPy loop on paper-obstacles (``naive_run``)."""
    try:  # the yardstick is moving to dpafsa.bench; import whichever exists
        from dpafsa.bench.naive import naive_run
    except ImportError:
        from dpafsa.experiments.bench_naive import naive_run
    from dpafsa.scenario import build_problem, load_scenario

    cfg = load_scenario(SCENARIO, overrides=[f"run.method={method}"])
    prob = build_problem(cfg, method=method, field=None, rng=None)
    alloc = "static" if method == "static" else "hungarian"
    r = naive_run(prob, allocation=alloc, t_end_s=t_end_s)
    return prob.n_vehicles * r["steps"] / r["wall_s"]


def _parallel_rate(method: str, steps: int, rng: np.random.Generator) -> float:
    from dpafsa.envs.parallel import FormationParallelEnv

    env = FormationParallelEnv(SCENARIO, method=method)
    env.reset(seed=0)
    n = len(env.possible_agents)
    acts = rng.uniform(-0.1, 0.1, (steps, n, 3)).astype(np.float32)
    agent_steps = 0
    t0 = time.perf_counter()
    for k in range(steps):
        live = env.agents
        agent_steps += len(live)
        env.step({a: acts[k, i] for i, a in enumerate(live)})
        if not env.agents:
            env.reset()
    return agent_steps / (time.perf_counter() - t0)


def _vector_rate(method: str, n_worlds: int, steps: int, rng: np.random.Generator) -> float:
    from dpafsa.envs.centralised import FormationVectorEnv

    env = FormationVectorEnv(SCENARIO, n_worlds=n_worlds, method=method)
    env.reset(seed=0)
    acts = rng.uniform(-0.1, 0.1, (steps, *env.action_space.shape)).astype(np.float32)
    n = env.batch.n_vehicles
    t0 = time.perf_counter()
    for k in range(steps):
        env.step(acts[k])
    return n_worlds * n * steps / (time.perf_counter() - t0)


def bench_envs(
    *,
    repeats: int = 3,
    steps: int = 1000,
    n_worlds: int = 64,
    methods: tuple[str, ...] = ("dpaf-sa", "static"),
    seed: int = 0,
) -> list[dict]:
    """ParallelEnv (N = 8, residual actions) and the vectorised form (``n_worlds``) on
    paper-obstacles, agent-steps/s, for each method; beside the naive loop.

    Residual actions are uniform in +-0.1 a_max per axis (seeded).  Each figure is the
    median of ``repeats`` timings of ``steps`` steps after a warm-up (JIT caches);
    episodes that end are reset (the reset is timed too).  ``dpaf-sa`` pays its SA
    reallocation every 0.1 s per world in Python; ``static`` shows the environment's
    own cost.  Targets: >= 100,000 (ParallelEnv) and >= 1,000,000 (W = 64) agent-steps/s.
    """
    rows = []
    for method in methods:
        yard = float(np.median([_naive_rate(method, 4.0) for _ in range(repeats)]))
        label = f"naive NumPy loop, {'static' if method == 'static' else 'hungarian'} allocation"
        _parallel_rate(method, 50, np.random.default_rng(seed))  # warm-up
        par = [_parallel_rate(method, steps, np.random.default_rng(seed)) for _ in range(repeats)]
        rows.append(
            _rate_row(f"envs_parallel_n8_{method}", par, ">= 100,000", label, yard, steps=steps)
        )
        _vector_rate(method, n_worlds, 20, np.random.default_rng(seed))
        vec = [
            _vector_rate(method, n_worlds, max(1, steps // 10), np.random.default_rng(seed))
            for _ in range(repeats)
        ]
        rows.append(
            _rate_row(
                f"envs_vector_w{n_worlds}_n8_{method}",
                vec,
                ">= 1,000,000",
                label,
                yard,
                steps=max(1, steps // 10),
                n_worlds=n_worlds,
            )  # fmt: skip
        )
    return rows
