"""Learnt policies as methods: the ``policy:FILE`` method names and the policy file format.

File format (``.npz``, :func:`save_linear_policy` / :func:`load_policy`): a
linear policy shared by every vehicle, ``action_i = clip(W^T o_i + b, -1, 1)``
with o_i the vehicle's observation row (``dpafsa.envs.layout``) and the action
in units of a_max, as the environments take it:

- ``weights`` (D, 3) float64, ``bias`` (3,) float64;
- ``meta``: a JSON string ``{"format": "dpafsa.linear-policy/1", "method": the
  preset whose control input the residual is added to, "action": "residual" |
  "full", "k_neighbours": k, "m_obstacle_points": m}`` (D = 9 + 7 k + 4 m).

This module only names and reads policies (numpy and json, nothing else), so
the scenario validator and the experiments can resolve ``policy:FILE`` to its
preset without the learning environments; :func:`dpafsa.envs.policy.fly_policy`
flies one.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "FORMAT",
    "POLICY_PREFIX",
    "LinearPolicy",
    "base_method",
    "load_policy",
    "policy_path",
    "save_linear_policy",
]

POLICY_PREFIX = "policy:"
FORMAT = "dpafsa.linear-policy/1"


@dataclass(frozen=True)
class LinearPolicy:
    """``action = clip(obs @ weights + bias, -1, 1)`` per vehicle (units of a_max).

    weights (D, 3), bias (3,); method: the preset it runs on; action: residual | full;
    k_neighbours, m_obstacle_points: the observation sizes it was trained with.
    """

    weights: np.ndarray
    bias: np.ndarray
    method: str
    action: str = "residual"
    k_neighbours: int = 4
    m_obstacle_points: int = 2

    def __post_init__(self) -> None:
        from dpafsa.envs.layout import ObservationLayout

        d = ObservationLayout(self.k_neighbours, self.m_obstacle_points).size
        w = np.asarray(self.weights, dtype=np.float64)
        b = np.asarray(self.bias, dtype=np.float64)
        if w.shape != (d, 3) or b.shape != (3,):
            raise ValueError(
                f"policy: weights must be ({d}, 3) and bias (3,) for k_neighbours = "
                f"{self.k_neighbours}, m_obstacle_points = {self.m_obstacle_points}; got "
                f"{w.shape} and {b.shape}"
            )
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
            raise ValueError("policy: weights and bias must be finite")
        if self.action not in ("residual", "full"):
            raise ValueError(f"policy: action {self.action!r}; allowed: residual, full")
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "bias", b)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions (..., 3) in [-1, 1] for observations (..., D)."""
        return np.clip(np.asarray(obs, dtype=np.float64) @ self.weights + self.bias, -1.0, 1.0)

    def overrides(self) -> list[str]:
        """The scenario ``env`` settings the policy needs (``--set`` strings)."""
        return [
            f"env.observation.k_neighbours={self.k_neighbours}",
            f"env.observation.m_obstacle_points={self.m_obstacle_points}",
            f"env.action={self.action}",
            "env.terminate_on_collision=false",
        ]


def save_linear_policy(path, policy: LinearPolicy) -> Path:
    """Write ``policy`` as an .npz file (the format of the module docstring)."""
    path = Path(path)
    meta = {
        "format": FORMAT,
        "method": policy.method,
        "action": policy.action,
        "k_neighbours": int(policy.k_neighbours),
        "m_obstacle_points": int(policy.m_obstacle_points),
    }
    with path.open("wb") as f:
        np.savez(f, weights=policy.weights, bias=policy.bias, meta=np.array(json.dumps(meta)))
    return path


def load_policy(path) -> LinearPolicy:
    """Read a policy file; ValueError naming the file and what is wrong."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            weights, bias = z["weights"], z["bias"]
    except (OSError, KeyError, ValueError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ValueError(f"policy {path}: not a dpafsa policy file ({first})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(f"policy {path}: meta.format must be {FORMAT!r}")
    from dpafsa.methods import METHODS

    method = meta.get("method")
    if method not in METHODS:
        raise ValueError(f"policy {path}: meta.method {method!r}; allowed: {', '.join(METHODS)}")
    try:
        return LinearPolicy(
            weights, bias, method, str(meta.get("action", "residual")),
            int(meta.get("k_neighbours", 4)), int(meta.get("m_obstacle_points", 2)),
        )  # fmt: skip
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{path}: {exc}") from None


def policy_path(method: str) -> str | None:
    """The file of a ``policy:FILE`` method name, or None for a preset."""
    if method.startswith(POLICY_PREFIX):
        return method[len(POLICY_PREFIX) :]
    return None


def base_method(method: str) -> str:
    """The preset a method name runs: itself, or a policy file's ``meta.method``."""
    path = policy_path(method)
    return method if path is None else load_policy(path).method
