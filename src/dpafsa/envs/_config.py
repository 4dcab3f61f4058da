"""How every environment class takes its scenario: a name, a path or a ``ScenarioConfig``."""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["scenario_config"]


def scenario_config(scenario, overrides: Sequence[str] = ()):
    """A validated ``ScenarioConfig`` from a built-in name, a .yaml path or a config.

    ``overrides`` are ``dotted.path=value`` strings as on the command line
    (``--set``); a bad file or override raises ``ScenarioError`` (one line).
    """
    from dpafsa.scenario import ScenarioConfig, dump_scenario, load_scenario, validate_scenario
    from dpafsa.scenario.io import parse_yaml

    if isinstance(scenario, ScenarioConfig):
        if not overrides:
            return scenario
        data = parse_yaml(dump_scenario(scenario), source=scenario.name)
        return validate_scenario(data, source=scenario.name, overrides=list(overrides))
    return load_scenario(str(scenario), overrides=list(overrides))
