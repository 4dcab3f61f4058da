"""PettingZoo ``ParallelEnv``: one agent per vehicle of a scenario (one world of a WorldBatch)."""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

from dpafsa.envs._config import scenario_config
from dpafsa.envs.batch import WorldBatch

__all__ = ["FormationParallelEnv"]


class FormationParallelEnv(ParallelEnv):
    """The vehicles of a scenario as PettingZoo agents ``uav_0`` ... ``uav_{N-1}``.

    Parameters
    ----------
    scenario : built-in name, .yaml path or ``ScenarioConfig``; its ``env``
        section gives the observation sizes, the action mode and the rewards.
    overrides : ``dotted.path=value`` strings (``--set``).
    method, field, seed : override the scenario's ``run.method``, ``run.field``,
        ``run.seed`` (the root seed of the Monte Carlo trials).

    ``reset(seed=k)`` starts Monte Carlo trial k (the start ``dpafsa compare``
    gives trial k); ``reset()`` the next trial.  Observation of an agent:
    :class:`~dpafsa.envs.layout.ObservationLayout` (float32, D = 9 + 7 k + 4 m);
    action: (3,) float32 in [-1, 1]^3, an acceleration in units of a_max, a residual
    added to the method's input (``env.action: residual``) or the input itself
    (``full``), the vehicle's input clipped to |u| <= a_max, then the scenario's
    safety filter.  An agent whose vehicle fails is terminated; a contact
    terminates every agent (``env.terminate_on_collision``); t_end truncates
    every agent.  ``infos[agent]`` holds ``contact`` (the vehicle is in contact);
    ``batch.slot_numbers(0)`` gives the vehicles' slots.
    """

    metadata = {"name": "dpafsa_formation_v0", "render_modes": []}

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
        n = self.batch.n_vehicles
        self.possible_agents = [f"uav_{i}" for i in range(n)]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        d = self.batch.layout.size
        self._obs_space = gymnasium.spaces.Box(-np.inf, np.inf, (d,), np.float32)
        self._act_space = gymnasium.spaces.Box(-1.0, 1.0, (3,), np.float32)
        self.observation_spaces = dict.fromkeys(self.possible_agents, self._obs_space)
        self.action_spaces = dict.fromkeys(self.possible_agents, self._act_space)
        self._next_trial = 0
        self._action = np.zeros((1, n, 3))

    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        """The same space object for every agent (the API test checks identity)."""
        return self._obs_space

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._act_space

    @property
    def trial(self) -> int:
        """The Monte Carlo trial the current episode flies."""
        return int(self.batch.trial[0])

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start trial ``seed`` (an int >= 0), or the next trial when None."""
        trial = self._next_trial if seed is None else int(seed)
        self._next_trial = trial + 1
        res = self.batch.reset(np.zeros(1, np.int64), np.array([trial]))
        alive = res.alive[0]
        self.agents = [a for a, ok in zip(self.possible_agents, alive, strict=True) if ok]
        obs = res.obs[0].copy()
        return {a: obs[self._index[a]] for a in self.agents}, self._infos(res, self.agents)

    def step(self, actions: dict):
        act = self._action
        act[:] = 0.0
        index = self._index
        for a, u in actions.items():
            act[0, index[a]] = u
        res = self.batch.step(act, scale=self.batch.a_max_mps2)
        obs = res.obs[0].copy()
        live = self.agents
        rew = res.reward[0].tolist()
        alive = res.alive[0].tolist()
        contact = res.contact[0].tolist()
        term_all = bool(res.terminated[0])
        trunc_all = bool(res.truncated[0])
        observations, rewards, terminations, truncations, infos = {}, {}, {}, {}, {}
        still = []
        for a in live:
            i = index[a]
            observations[a] = obs[i]
            rewards[a] = rew[i]
            term = term_all or not alive[i]
            terminations[a] = term
            truncations[a] = trunc_all and not term
            infos[a] = {"contact": contact[i]}
            if not (term or trunc_all):
                still.append(a)
        self.agents = still
        return observations, rewards, terminations, truncations, infos

    def _infos(self, res, agents) -> dict:
        contact = res.contact[0].tolist()
        return {a: {"contact": contact[self._index[a]]} for a in agents}

    def state(self) -> np.ndarray:
        """Every vehicle's observation row stacked (N * D,) float32 (zeros for dead ones)."""
        return self.batch.obs[0].reshape(-1).copy()

    def render(self) -> None:
        """No renderer: fly the same trial with ``dpafsa run`` and open its replay."""
        return None
