"""A minimal evolution-strategies trainer of a shared linear policy (no deep-learning library).

Antithetic ES (Salimans et al. 2017, with centred ranks): each update flies
2 P worlds of one :class:`~dpafsa.envs.batch.WorldBatch` at once, world 2i with
the parameters theta + sigma eps_i and world 2i+1 with theta - sigma eps_i, all
from the same Monte Carlo trial (common random numbers: the pair differs only
in the policy), and moves theta along the rank-weighted eps.  The trials cycle
through ``train_trials``.  It is here to show that the environments give a
learning signal and to train small policies for :mod:`dpafsa.envs.policy`; it is
not a tuned RL algorithm.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dpafsa.policies import LinearPolicy

__all__ = ["ESResult", "episode_returns", "evolve_linear_policy"]


@dataclass(frozen=True)
class ESResult:
    """policy: the final parameters; returns (U,): the mean return of the 2 P perturbed
    worlds at each update (the learning curve); trials (U,): the trial of each update."""

    policy: LinearPolicy
    returns: np.ndarray
    trials: np.ndarray


def _params(theta: np.ndarray, d: int) -> tuple[np.ndarray, np.ndarray]:
    """(..., D*3 + 3) parameter vectors -> weights (..., D, 3), bias (..., 3)."""
    return theta[..., : d * 3].reshape(*theta.shape[:-1], d, 3), theta[..., d * 3 :]


def episode_returns(batch, thetas: np.ndarray, trials: np.ndarray) -> np.ndarray:
    """Fly every world of ``batch`` once from ``trials`` (W,) with parameters ``thetas``
    (W, 3 D + 3); return each world's episode return (the sum of its team rewards, the
    mean over vehicles per step, as ``FormationEnv``; nothing after the episode ends)."""
    w = batch.n_worlds
    d = batch.layout.size
    weights, bias = _params(thetas, d)
    res = batch.reset(np.arange(w), trials)
    total = np.zeros(w)
    running = np.ones(w, np.bool_)
    while running.any():
        act = np.clip(np.einsum("wnd,wdk->wnk", res.obs, weights) + bias[:, None, :], -1, 1)
        res = batch.step(act * batch.a_max_mps2, running)
        total += np.where(running, res.reward.mean(axis=1), 0.0)
        running &= ~(res.terminated | res.truncated)
    return total


def evolve_linear_policy(
    config,
    *,
    updates: int = 100,
    pairs: int = 4,
    sigma: float = 0.05,
    learning_rate: float = 0.02,
    train_trials: Sequence[int] = (0, 1, 2, 3),
    seed: int = 0,
    method: str | None = None,
) -> ESResult:
    """Train a :class:`LinearPolicy` on scenario ``config`` (its ``env`` section).

    ``updates`` ES steps of ``pairs`` antithetic pairs (2 ``pairs`` worlds flown per
    update), perturbation ``sigma`` and step ``learning_rate`` in parameter units,
    from theta = 0 (zero action: the method itself in residual mode); the
    perturbations are drawn from ``default_rng(seed)``.  Our defaults are small
    and fast, for a smoke test and the example, not tuned.
    """
    from dpafsa.envs.batch import WorldBatch

    if updates < 1 or pairs < 1 or not train_trials:
        raise ValueError("updates, pairs: must be >= 1; train_trials: at least one trial")
    batch = WorldBatch(config, n_worlds=2 * pairs, method=method)
    d = batch.layout.size
    rng = np.random.default_rng(seed)
    theta = np.zeros(3 * d + 3)
    curve = np.empty(updates)
    used = np.empty(updates, np.int64)
    ranks = np.linspace(-0.5, 0.5, 2 * pairs)  # centred ranks of the 2 P returns
    for u in range(updates):
        trial = int(train_trials[u % len(train_trials)])
        eps = rng.standard_normal((pairs, theta.size))
        signs = np.repeat([[1.0], [-1.0]], pairs, axis=1).T.reshape(-1, 1)  # +, -, +, - ...
        thetas = theta + sigma * np.repeat(eps, 2, axis=0) * signs
        ret = episode_returns(batch, thetas, np.full(2 * pairs, trial))
        weight = np.empty(2 * pairs)
        weight[np.argsort(ret, kind="stable")] = ranks
        grad = ((weight[0::2] - weight[1::2])[:, None] * eps).sum(axis=0) / (pairs * sigma)
        theta = theta + learning_rate * grad
        curve[u] = ret.mean()
        used[u] = trial
    w, b = _params(theta, d)
    lay = batch.layout
    policy = LinearPolicy(
        w, b, batch.method, config.env.action, lay.k_neighbours, lay.m_obstacle_points
    )
    return ESResult(policy, curve, used)
