"""Calibration files (``dpafsa calibrate --space FILE --targets FILE``): YAML -> validated specs.

YAML is read only in :mod:`dpafsa.scenario`, so the two calibration files are
parsed here with the scenario loader (:func:`dpafsa.scenario.io.parse_yaml`:
duplicate keys are errors, ``1e-3`` is a float) and validated by closed
pydantic models.  Every failure is a one-line :class:`ScenarioError`
``"<file>: <field path>: <what is wrong>; allowed: ..."``.

Search space::

    parameters:
      - path: control.k_u1      # a scenario key as accepted by --set (checked against the schema)
        low: 0.1
        high: 3.0
        scale: log              # log | linear (default linear); log needs low > 0
      - path: allocation.period_s
        low: 1
        high: 10
        int: true               # integer parameter (default false): low, high are integers

Targets::

    targets:
      - metric: t_conv_s        # a Monte Carlo summary metric (see load_targets' ``metrics``)
        method: dpaf-sa         # a method preset
        value: 17.0
        tolerance: 1.0          # > 0, in the metric's unit: one tolerance = distance 1
        weight: 1.0             # >= 0 (default 1)
        statistic: mean         # mean | median | min | max | std over the trials (default mean)
        scenario: paper-open    # optional: measured on this scenario (built-in name or YAML path)
                                # instead of the one calibrate is given; every evaluation then
                                # runs one paired comparison per scenario, with the same overrides

What a value does to the scenario (range, type) is checked by the caller
against the scenario itself (:mod:`dpafsa.experiments.calibration`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from dpafsa.scenario.errors import FieldError, ScenarioError
from dpafsa.scenario.io import (
    check_override_key,
    parse_yaml,
    read_text_file,
    translate_validation_error,
)

__all__ = [
    "STATISTICS",
    "CalibrationSpace",
    "CalibrationTargets",
    "Parameter",
    "Target",
    "load_space",
    "load_targets",
    "scenario_label",
]

#: Statistics of a metric over the Monte Carlo trials that a target may name
#: (keys of :func:`dpafsa.experiments.stats.describe`).
STATISTICS = ("mean", "median", "min", "max", "std")


def _check_unique(keys: list[str], suffix: str) -> None:
    """FieldError at ``[i]<suffix>`` for the first key that repeats an earlier one."""
    seen: set[str] = set()
    for i, key in enumerate(keys):
        if key in seen:
            raise FieldError(f"[{i}]{suffix}", f"{key} given more than once")
        seen.add(key)


class _Closed(BaseModel):
    model_config = ConfigDict(
        extra="forbid", frozen=True, allow_inf_nan=False, populate_by_name=True
    )


class Parameter(_Closed):
    """One searched scenario value: ``path`` in ``[low, high]`` on a linear or log scale."""

    path: str = Field(min_length=1, description="scenario key as for --set, e.g. control.k_u1")
    low: float
    high: float
    scale: Literal["linear", "log"] = "linear"
    int_: bool = Field(False, alias="int", description="integer parameter")

    @field_validator("path")
    @classmethod
    def _known_path(cls, path: str) -> str:
        path = path.strip()
        if path == "run" or path.startswith("run."):
            raise FieldError("", f"{path} is set by calibrate itself; allowed: any other key")
        try:
            check_override_key(path, source="path")
        except ScenarioError as exc:
            raise FieldError(
                "", f"{path!r} is not a scenario key ({exc.path}: {exc.message})"
            ) from None
        return path

    @model_validator(mode="after")
    def _range(self) -> Parameter:
        if not self.low < self.high:
            raise FieldError("high", f"got {self.high!r}; allowed: > low ({self.low!r})")
        if self.scale == "log" and self.low <= 0:
            raise FieldError("low", f"got {self.low!r}; allowed: > 0 with scale: log")
        if self.int_:
            for name in ("low", "high"):
                v = getattr(self, name)
                if v != math.floor(v):
                    raise FieldError(name, f"got {v!r}; allowed: an integer with int: true")
        return self


class CalibrationSpace(_Closed):
    """The search space: one or more :class:`Parameter`, each path at most once."""

    parameters: list[Parameter] = Field(min_length=1)

    @field_validator("parameters")
    @classmethod
    def _unique(cls, params: list[Parameter]) -> list[Parameter]:
        _check_unique([p.path for p in params], ".path")
        return params


class Target(_Closed):
    """One target: ``statistic`` of ``metric`` for ``method`` is ``value`` +- ``tolerance``."""

    metric: str
    method: str
    value: float
    tolerance: float = Field(gt=0)
    weight: float = Field(1.0, ge=0)
    statistic: Literal["mean", "median", "min", "max", "std"] = "mean"
    scenario: str | None = Field(
        None,
        min_length=1,
        description="built-in name or YAML path of the scenario this target is measured on "
        "(default: the scenario calibrate is given)",
    )

    @property
    def label(self) -> str:
        """``dpaf-sa:t_conv_s:mean`` (or ``paper-open/dpaf-sa:t_conv_s:mean`` for a target
        on another scenario): the column name of this target's metric."""
        own = f"{self.method}:{self.metric}:{self.statistic}"
        return own if self.scenario is None else f"{scenario_label(self.scenario)}/{own}"


def scenario_label(scenario: str) -> str:
    """A target scenario's short name: the file stem of a YAML path, else the built-in name."""
    path = Path(scenario)
    return path.stem if path.suffix.lower() in (".yaml", ".yml") else scenario


class CalibrationTargets(_Closed):
    """The targets: one or more :class:`Target`, with a positive total weight."""

    targets: list[Target] = Field(min_length=1)

    @field_validator("targets")
    @classmethod
    def _weights(cls, targets: list[Target]) -> list[Target]:
        _check_unique([t.label for t in targets], "")
        if sum(t.weight for t in targets) <= 0:
            raise FieldError("", "all weights are 0; allowed: at least one weight > 0")
        return targets


def _read(path: str | os.PathLike) -> tuple[object, str]:
    source = str(path)
    data = parse_yaml(read_text_file(Path(path), source), source=source)
    if not isinstance(data, dict):
        kind = "an empty file" if data is None else type(data).__name__
        raise ScenarioError(source, "(top level)", f"expected a mapping, got {kind}")
    return data, source


def load_space(path: str | os.PathLike) -> CalibrationSpace:
    """Read and validate a search-space file (format in the module docstring)."""
    data, source = _read(path)
    try:
        return CalibrationSpace.model_validate(data)
    except ValidationError as exc:
        raise translate_validation_error(exc, source, root=CalibrationSpace) from None


def load_targets(
    path: str | os.PathLike, *, metrics: Sequence[str], methods: Sequence[str]
) -> CalibrationTargets:
    """Read and validate a targets file; ``metrics`` and ``methods`` are the allowed names."""
    data, source = _read(path)
    try:
        targets = CalibrationTargets.model_validate(data)
    except ValidationError as exc:
        raise translate_validation_error(exc, source, root=CalibrationTargets) from None
    for i, t in enumerate(targets.targets):
        if t.metric not in metrics:
            raise ScenarioError(
                source, f"targets[{i}].metric", f"got {t.metric!r}; allowed: {', '.join(metrics)}"
            )
        if t.method not in methods:
            raise ScenarioError(
                source, f"targets[{i}].method", f"got {t.method!r}; allowed: {', '.join(methods)}"
            )
    return targets
