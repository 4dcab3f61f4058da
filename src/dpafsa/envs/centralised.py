"""Gymnasium ``Env`` (one centralised agent for the swarm) and ``VectorEnv`` (W worlds)."""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from dpafsa.envs._config import scenario_config
from dpafsa.envs.batch import WorldBatch

__all__ = ["FormationEnv", "FormationVectorEnv"]


def _spaces(batch: WorldBatch):
    n, d = batch.n_vehicles, batch.layout.size
    obs = gymnasium.spaces.Box(-np.inf, np.inf, (n * d,), np.float32)
    act = gymnasium.spaces.Box(-1.0, 1.0, (n * 3,), np.float32)  # units of a_max
    return obs, act


def _team_reward(reward: np.ndarray) -> np.ndarray:
    """The swarm's reward: the mean of the vehicles' rewards (dead ones count 0)."""
    return reward.mean(axis=-1)


class FormationEnv(gymnasium.Env):
    """The whole swarm as one agent: observation (N * D,), action (N * 3,) in [-1, 1].

    Rows of the observation and the action are the vehicles in index order, each
    as in :class:`~dpafsa.envs.parallel.FormationParallelEnv`; the reward is the
    mean of the vehicles' rewards; ``terminated`` on a contact (with
    ``env.terminate_on_collision``), a non-finite state or no vehicle alive,
    ``truncated`` at t_end.  ``reset(seed=k)`` starts Monte Carlo trial k,
    ``reset()`` the next trial.  Arguments as for ``FormationParallelEnv``.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        scenario="paper-obstacles",
        *,
        overrides: Sequence[str] = (),
        method: str | None = None,
        field: str | None = None,
        seed: int | None = None,
    ) -> None:
        cfg = scenario_config(scenario, overrides)
        self.batch = WorldBatch(cfg, n_worlds=1, method=method, field=field, seed=seed)
        self.observation_space, self.action_space = _spaces(self.batch)
        self._next_trial = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        trial = self._next_trial if seed is None else int(seed)
        self._next_trial = trial + 1
        res = self.batch.reset(np.zeros(1, np.int64), np.array([trial]))
        return res.obs[0].reshape(-1).copy(), {"trial": trial}

    def step(self, action):
        a = np.asarray(action, dtype=np.float64).reshape(1, self.batch.n_vehicles, 3)
        res = self.batch.step(a, scale=self.batch.a_max_mps2)
        info = {"contact": res.contact[0].copy(), "alive": res.alive[0].copy()}
        return (
            res.obs[0].reshape(-1).copy(),
            float(_team_reward(res.reward[0])),
            bool(res.terminated[0]),
            bool(res.truncated[0]),
            info,
        )


class FormationVectorEnv(VectorEnv):
    """W worlds of :class:`FormationEnv` stepped by one call of the compiled stages.

    ``reset(seed=k)`` starts world w at trial k + w; every automatic reset takes
    the next trial not flown yet (k + W, k + W + 1, ...), so a run of episodes
    covers consecutive trials.  Autoreset mode ``NEXT_STEP`` (Gymnasium's
    default): the step after a world's episode ended resets it and ignores its
    action.  ``n_worlds``: W; the other arguments as for ``FormationEnv``.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        scenario="paper-obstacles",
        *,
        n_worlds: int = 8,
        overrides: Sequence[str] = (),
        method: str | None = None,
        field: str | None = None,
        seed: int | None = None,
    ) -> None:
        cfg = scenario_config(scenario, overrides)
        self.batch = WorldBatch(cfg, n_worlds=n_worlds, method=method, field=field, seed=seed)
        self.num_envs = n_worlds
        self.single_observation_space, self.single_action_space = _spaces(self.batch)
        self.observation_space = gymnasium.vector.utils.batch_space(
            self.single_observation_space, n_worlds
        )
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, n_worlds)
        self._next_trial = 0
        self._ended = np.zeros(n_worlds, np.bool_)
        self._everyone = np.ones(n_worlds, np.bool_)  # the mask when no episode ended

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        w = self.num_envs
        first = self._next_trial if seed is None else int(seed)
        trials = first + np.arange(w)
        self._next_trial = first + w
        res = self.batch.reset(np.arange(w), trials)
        self._ended[:] = False
        return res.obs.reshape(w, -1).copy(), {"trial": self.batch.trial.copy()}

    def step(self, actions):
        w, n = self.num_envs, self.batch.n_vehicles
        a = np.asarray(actions, dtype=np.float64).reshape(w, n, 3)
        ended = self._ended
        if not ended.any():
            running = self._everyone
            self.batch.step(a, scale=self.batch.a_max_mps2)
        else:
            running = ~ended
            if running.any():
                self.batch.step(a, running, scale=self.batch.a_max_mps2)
        if ended.any():
            idx = np.flatnonzero(ended)
            trials = self._next_trial + np.arange(idx.size)
            self._next_trial += idx.size
            self.batch.reset(idx, trials)
        b = self.batch
        terminated = running & b.buffers.terminated
        truncated = running & b.buffers.truncated
        reward = np.where(running, _team_reward(b.reward), 0.0)
        self._ended = terminated | truncated
        info = {"trial": b.trial.copy()}
        return b.obs.reshape(w, -1).copy(), reward, terminated, truncated, info
