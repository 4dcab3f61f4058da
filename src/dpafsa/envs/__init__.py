"""Learning environments on the compiled control step (PettingZoo, Gymnasium).

- :class:`WorldBatch`: W worlds of one scenario stepped together (the engine);
- :class:`FormationParallelEnv`: PettingZoo ``ParallelEnv``, one agent per vehicle;
- :class:`FormationEnv`: Gymnasium ``Env``, one centralised agent for the swarm;
- :class:`FormationVectorEnv`: Gymnasium ``VectorEnv``, W worlds per call.

``reset(seed=k)`` starts Monte Carlo trial k of the scenario's root seed, the
start ``dpafsa compare`` gives trial k.  See ``docs/learning.md``.
"""

from dpafsa.envs.batch import StepResult, WorldBatch
from dpafsa.envs.layout import ObservationLayout
from dpafsa.policies import LinearPolicy, load_policy, save_linear_policy

#: the classes that need the ``envs`` extra (gymnasium, pettingzoo), imported on first use
_LAZY = {
    "FormationEnv": "dpafsa.envs.centralised",
    "FormationVectorEnv": "dpafsa.envs.centralised",
    "FormationParallelEnv": "dpafsa.envs.parallel",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'dpafsa.envs' has no attribute {name!r}")


__all__ = [
    "FormationEnv",
    "FormationParallelEnv",
    "FormationVectorEnv",
    "LinearPolicy",
    "ObservationLayout",
    "StepResult",
    "WorldBatch",
    "load_policy",
    "save_linear_policy",
]
