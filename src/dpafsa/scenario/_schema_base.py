"""Shared pieces of the scenario schema: strict scalar types, the base model, mirrors.

:mod:`dpafsa.scenario.schema` and its section modules build on these; the
mirrors generate pydantic fields from the core's parameter dataclasses so the
schema cannot drift from the numeric core.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict

from dpafsa.formation import SLOT_SHAPES, TOPOLOGIES
from dpafsa.scenario.errors import FieldError

Float = Annotated[float, Strict()]
Int = Annotated[int, Strict()]
Bool = Annotated[bool, Strict()]
Str = Annotated[str, Strict()]
PosFloat = Annotated[float, Strict(), Field(gt=0)]
NonNegFloat = Annotated[float, Strict(), Field(ge=0)]
Vec3 = Annotated[list[Float], Field(min_length=3, max_length=3)]
Vec2 = Annotated[list[Float], Field(min_length=2, max_length=2)]
Bit = Annotated[int, Strict(), Field(ge=0, le=1)]

ShapeName = Literal[(*SLOT_SHAPES, "explicit")]  # type: ignore[valid-type]
TopologyName = Literal[tuple(TOPOLOGIES)]  # type: ignore[valid-type]


class _Model(BaseModel):
    model_config = ConfigDict(
        extra="forbid", allow_inf_nan=False, frozen=True, validate_default=True
    )


# ----------------------------------------------------------------------------- mirrors
_SCALAR_TYPES = {"float": Float, "int": Int, "bool": Bool, "str": Str}


def _mirror_fields(dc: type, *, skip: tuple[str, ...] = ()) -> dict:
    """pydantic field definitions for the defaulted fields of dataclass ``dc``.

    Scalar types (``float``, ``int``, ``bool``, ``str``, each optionally
    ``| None``) map to strict pydantic types; numbers get ``>= 0``.  The
    dataclass's own ``__post_init__`` checks the rest (run by the model
    validator), so the schema cannot drift from the core.
    """
    out = {}
    for f in dataclasses.fields(dc):
        if f.name in skip or f.default is dataclasses.MISSING:
            continue
        name = str(f.type).replace("builtins.", "").replace(" ", "")
        optional = name.endswith("|None")
        tp = _SCALAR_TYPES.get(name.removesuffix("|None"))
        if tp is None:  # pragma: no cover - guards a future non-scalar field
            raise TypeError(f"{dc.__name__}.{f.name}: cannot mirror type {f.type!r}")
        if tp is Float or tp is Int:
            tp = Annotated[tp, Field(ge=0)]
        out[f.name] = (tp | None if optional else tp, f.default)
    return out


def _run_core(model: BaseModel, dc: type, section: str, *, exclude: tuple[str, ...] = ()) -> None:
    """Construct ``dc`` from the model's values (but ``exclude``); its ValueError/TypeError
    becomes a FieldError."""
    try:
        dc(**model.model_dump(exclude=set(exclude)))
    except (ValueError, TypeError) as exc:
        msg = str(exc)
        m = re.match(rf"^(?:{section}\.)?([a-z_0-9]+)(?: and [^:]*)?: (.*)$", msg)
        if m and m.group(1) in type(model).model_fields:
            raise FieldError(m.group(1), m.group(2)) from None
        raise FieldError("", _strip_prefix(msg)) from None


_PREFIX = re.compile(r"^[a-z_]+(\.[a-z_]+)*: ")


def _strip_prefix(msg: str) -> str:
    """Core messages start with their own field name ("topology.matrix: ..."); drop it."""
    return _PREFIX.sub("", msg, count=1)
