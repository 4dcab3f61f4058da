"""Learning environments on the compiled control step (PettingZoo, Gymnasium).

- :class:`WorldBatch`: W worlds of one scenario stepped together (the engine);
- :class:`FormationParallelEnv`: PettingZoo ``ParallelEnv``, one agent per vehicle;
- :class:`FormationEnv`: Gymnasium ``Env``, one centralised agent for the swarm;
- :class:`FormationVectorEnv`: Gymnasium ``VectorEnv``, W worlds per call.

``reset(seed=k)`` starts Monte Carlo trial k of the scenario's root seed, the
start ``dpafsa compare`` gives trial k.  See ``docs/learning.md``.
"""

from dpafsa.envs.batch import StepResult, WorldBatch
from dpafsa.envs.centralised import FormationEnv, FormationVectorEnv
from dpafsa.envs.layout import ObservationLayout
from dpafsa.envs.parallel import FormationParallelEnv

__all__ = [
    "FormationEnv",
    "FormationParallelEnv",
    "FormationVectorEnv",
    "ObservationLayout",
    "StepResult",
    "WorldBatch",
]
