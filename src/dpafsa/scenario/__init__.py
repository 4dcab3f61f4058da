"""Scenario files: the only place YAML is read (STYLE.md, ARCHITECTURE.md).

- :func:`load_scenario` (built-in name or .yaml path, ``overrides``) ->
  :class:`ScenarioConfig` (closed pydantic schema, :mod:`.schema`);
- :func:`dump_scenario` -> YAML of the resolved config (loads back equal);
- :func:`build_problem` -> :class:`dpafsa.sim.Problem`; :func:`prepare_run`
  adds the seeding of :mod:`.seeding` (:func:`trial_rngs`, :func:`run_rng`);
- :func:`list_scenarios`, :func:`scenario_text`: the files in ``builtin/``.

Every failure is a :class:`ScenarioError` (a ``ValueError``) whose ``str`` is
one line ``"<file or name>: <dotted.field.path>: <what is wrong>; allowed: ..."``.
"""

from dpafsa.scenario.build import (
    allocation_centre,
    build_problem,
    prepare_run,
    randomised_starts,
)
from dpafsa.scenario.errors import ScenarioError
from dpafsa.scenario.io import (
    apply_overrides,
    builtin_names,
    dump_scenario,
    list_scenarios,
    load_scenario,
    scenario_text,
    validate_scenario,
)
from dpafsa.scenario.schema import ScenarioConfig
from dpafsa.scenario.seeding import run_rng, trial_rngs, trial_seed_sequence

__all__ = [
    "ScenarioConfig",
    "ScenarioError",
    "allocation_centre",
    "apply_overrides",
    "build_problem",
    "builtin_names",
    "dump_scenario",
    "list_scenarios",
    "load_scenario",
    "prepare_run",
    "randomised_starts",
    "run_rng",
    "scenario_text",
    "trial_rngs",
    "trial_seed_sequence",
    "validate_scenario",
]
