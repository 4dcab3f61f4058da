"""Scenario section ``env``: the learning environments of :mod:`dpafsa.envs`.

Part of :mod:`dpafsa.scenario.schema` (registered there as ``ScenarioConfig.env``);
read only by :mod:`dpafsa.envs`, so a run, a compare or a sweep never looks at it.
Not in the paper: every default below is our choice, documented in
``docs/learning.md``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from dpafsa.scenario._schema_base import Bool, Int, NonNegFloat, _Model

__all__ = ["EnvConfig", "EnvObservationConfig", "EnvRewardConfig"]


class EnvObservationConfig(_Model):
    """Fixed sizes of an agent's observation (layout: ``docs/learning.md``)."""

    k_neighbours: Int = Field(
        4,
        ge=0,
        description="nearest other vehicles in the observation (relative position and "
        "velocity each, zero-padded with a 0 mask when fewer are alive); our default 4: the "
        "neighbours a vehicle of a square or grid formation has",
    )
    m_obstacle_points: Int = Field(
        2,
        ge=0,
        description="nearest obstacle surface points in the observation (one per obstacle, "
        "the nearest ones, zero-padded with a 0 mask); our default 2: an agent between two "
        "obstacles sees both",
    )


class EnvRewardConfig(_Model):
    """Weights of an agent's reward per step (each term is >= 0 and subtracted).

    ``r_i = -dt (w_e |e_i| + w_s s_i + w_u |u_i|^2) - w_c c_i`` with e_i the formation
    error [m], s_i the sum of separation shortfalls below ``safety.d_min_m`` [m] (other
    vehicles and obstacle surfaces), u_i the applied acceleration [m/s^2] and c_i = 1 if
    the vehicle is in contact (metrics' contact: 2 r_o to a vehicle, r_o to an obstacle).
    """

    formation_error: NonNegFloat = Field(
        1.0, description="w_e per m of formation error and s; our default 1"
    )
    separation: NonNegFloat = Field(
        10.0,
        description="w_s per m below d_min per s; our default 10: a metre inside d_min "
        "costs as much as 10 m of formation error",
    )
    effort: NonNegFloat = Field(
        0.01,
        description="w_u per (m/s^2)^2 per s; our default 0.01: full a_max = 5 m/s^2 costs "
        "0.25 per s, a quarter of a metre of error",
    )
    collision: NonNegFloat = Field(
        100.0, description="w_c per contact step; our default 100 (a collision ends the episode)"
    )


class EnvConfig(_Model):
    """The environments of :mod:`dpafsa.envs` built from this scenario."""

    observation: EnvObservationConfig = Field(default_factory=EnvObservationConfig)
    action: Literal["residual", "full"] = Field(
        "residual",
        description="residual: the agent's acceleration is added to the method's control "
        "input before the safety filter; full: it replaces it (both clipped to a_max); our "
        "default residual (zero action = the method)",
    )
    reward: EnvRewardConfig = Field(default_factory=EnvRewardConfig)
    terminate_on_collision: Bool = Field(
        True, description="end the episode at the first contact; our default true"
    )
