"""Named method presets (Sec. 4.1): which allocator, field and escape a run uses.

All methods share the inner-loop controller (Eq. 8) and the potential-field
module; only the allocation layer, the field kind and the escape switch differ.
"""

from __future__ import annotations

from dataclasses import dataclass

FIELDS = ("cotangent", "classic")


@dataclass(frozen=True)
class MethodSpec:
    """allocator: registry name; field: default field kind; escape: local-minimum escape on."""

    name: str
    allocator: str
    field: str
    escape: bool
    description: str


METHODS: dict[str, MethodSpec] = {
    m.name: m
    for m in (
        MethodSpec("dpaf-sa", "sa", "cotangent", True, "SA allocation + improved field + escape"),
        MethodSpec(
            "hungarian-dp", "hungarian", "cotangent", False, "memoryless Hungarian + improved field"
        ),
        MethodSpec(
            "static",
            "static",
            "cotangent",
            False,
            "static allocation (UAV i -> slot i) + improved field",
        ),
        MethodSpec(
            "milp",
            "milp",
            "cotangent",
            False,
            "receding-horizon MILP allocation (HiGHS) + improved field",
        ),
    )
}


def resolve_method(name: str, field: str | None = None) -> MethodSpec:
    """Look up a preset, optionally overriding its field kind (``--field classic``)."""
    try:
        spec = METHODS[name]
    except KeyError:
        raise ValueError(f"method: unknown {name!r}; allowed: {', '.join(METHODS)}") from None
    if field is None:
        return spec
    if field not in FIELDS:
        raise ValueError(f"field: unknown {field!r}; allowed: {', '.join(FIELDS)}")
    return MethodSpec(spec.name, spec.allocator, field, spec.escape, spec.description)
