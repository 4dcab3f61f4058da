"""Named method presets (Sec. 4.1): which allocator, field and escape a run uses.

All methods share the inner-loop controller (Eq. 8) and the potential-field
module; only the allocation layer, the field kind and the escape switch differ.

Plug-ins: an installed package adds its own allocator and method through the
entry-point group ``dpafsa.plugins`` (``[project.entry-points."dpafsa.plugins"]
mine = "my_package.dpafsa_plugin"`` in its pyproject.toml).  The entry point
names a module (imported) or a callable (called) that registers an allocator
with :func:`dpafsa.allocation.register_allocator` and a preset with
:func:`register_method`; then ``--method <name>`` works everywhere (run,
compare, sweep, Dask workers, hil fly).  Plug-ins load when this module is
imported; one that fails is recorded in :data:`PLUGIN_ERRORS` and named when
its method is asked for.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from importlib import metadata


def field_names() -> list[str]:
    """Names of the registered repulsive fields (``dpafsa.fields.register_field``), sorted."""
    from dpafsa.fields.potentials import available_fields

    return available_fields()


#: allocation references a preset can allocate against (docs/MODEL.md, "Which reference
#: each method allocates against"): the swarm centroid (Eq. 4's dynamic virtual centre)
#: or the virtual leader (absolute slot targets)
CENTRES = ("centroid", "leader")


@dataclass(frozen=True)
class MethodSpec:
    """allocator: registry name; field: default field kind; escape: local-minimum escape on.

    centre: the reference the allocation cost is built around when the scenario's
    ``allocation.centre`` is ``method`` (its default): ``"centroid"`` (Eq. 4) or
    ``"leader"``.  Defaults to ``"centroid"``, what every preset used before it
    existed, so a plug-in's ``MethodSpec`` without it behaves as before.

    virtual_centre: the method's Eq. 8 tracks the dynamic virtual centre when the
    scenario sets ``control.virtual_centre_weight`` > 0 with ``control.virtual_centre_for:
    dpaf-sa`` (the default; ``all`` gives it to every method).  True for DPAF-SA (the
    paper: "our method dynamically adjusts the virtual leader's position", docs/MODEL.md
    sec. 18) and our dpaf-sa-penalised; defaults to False, so a plug-in's preset
    without it flies the leader unless the scenario says ``all``.
    """

    name: str
    allocator: str
    field: str
    escape: bool
    description: str
    centre: str = "centroid"
    virtual_centre: bool = False


METHODS: dict[str, MethodSpec] = {
    m.name: m
    for m in (
        # The centre of each paper preset is our reading of the paper (docs/MODEL.md,
        # "Which reference each method allocates against"): the dynamic virtual centre
        # is DPAF-SA's own contribution; the baselines pair UAVs with the slots around
        # the virtual leader ("shortest Euclidean distance").  Our own methods (sparse-dp,
        # consistent-dp, dpaf-sa-penalised) solve Eq. 4, hence the centroid.
        MethodSpec(
            "dpaf-sa",
            "sa",
            "cotangent",
            True,
            "SA allocation + improved field + escape",
            centre="centroid",
            virtual_centre=True,
        ),
        MethodSpec(
            "hungarian-dp",
            "hungarian",
            "cotangent",
            False,
            "memoryless Hungarian + improved field",
            centre="leader",
        ),
        MethodSpec(
            "static",
            "static",
            "cotangent",
            False,
            "static allocation (UAV i -> slot i) + improved field",
            centre="leader",
        ),
        MethodSpec(
            "sparse-dp",
            "exact-sparse",
            "cotangent",
            False,
            "exact warm-started sparse assignment (scales to 10k) + improved field",
            centre="centroid",
        ),
        MethodSpec(
            "milp",
            "milp",
            "cotangent",
            False,
            "receding-horizon MILP allocation (HiGHS) + improved field",
            centre="leader",
        ),
        # Not in the paper: switching-cost allocation; on a scenario that fixes
        # allocation.centre (the allocation-study scenes: centroid) the pairs differ from
        # hungarian-dp / dpaf-sa only in the allocator, so a compare isolates it.
        MethodSpec(
            "consistent-dp",
            "consistent",
            "cotangent",
            False,
            "exact Eq. 4 + switching price/margin (allocation.switching) + improved field",
            centre="centroid",
        ),
        MethodSpec(
            "dpaf-sa-penalised",
            "sa-penalised",
            "cotangent",
            True,
            "SA on Eq. 4 + switching price/margin + improved field + escape",
            centre="centroid",
            virtual_centre=True,
        ),
    )
}


#: entry-point group of plug-ins (see the module docstring)
PLUGIN_GROUP = "dpafsa.plugins"
#: plug-ins loaded: entry-point name -> "distribution version" (part of the code fingerprint)
PLUGINS: dict[str, str] = {}
#: plug-ins that failed to load: entry-point name -> one-line reason
PLUGIN_ERRORS: dict[str, str] = {}
_NAME = re.compile(r"^[a-z0-9][a-z0-9_.-]*$")


def register_method(spec: MethodSpec) -> MethodSpec:
    """Add a method preset (a plug-in's); its allocator must be registered by name.

    Raises ValueError for a malformed name, an unknown field kind or a name taken
    by another preset (registering the same spec again is a no-op).
    """
    if not isinstance(spec, MethodSpec):
        raise TypeError(f"register_method: expected a MethodSpec, got {type(spec).__name__}")
    if not _NAME.match(spec.name):
        raise ValueError(f"method name {spec.name!r}: use lower-case letters, digits, '-', '_'")
    if spec.field not in field_names():
        raise ValueError(
            f"method {spec.name!r}: field {spec.field!r}; allowed: {', '.join(field_names())}"
        )
    if spec.centre not in CENTRES:
        raise ValueError(
            f"method {spec.name!r}: centre {spec.centre!r}; allowed: {', '.join(CENTRES)}"
        )
    if not isinstance(spec.virtual_centre, bool):
        raise ValueError(
            f"method {spec.name!r}: virtual_centre {spec.virtual_centre!r}; allowed: True, False"
        )
    if spec.name in METHODS and METHODS[spec.name] != spec:
        raise ValueError(f"method name {spec.name!r} is already taken")
    METHODS[spec.name] = spec
    return spec


def load_plugins() -> dict[str, str]:
    """Load the ``dpafsa.plugins`` entry points not loaded yet; return :data:`PLUGINS`."""
    try:
        eps = metadata.entry_points(group=PLUGIN_GROUP)
    except Exception as exc:  # noqa: BLE001 - broken metadata must not break dpafsa
        PLUGIN_ERRORS["(entry points)"] = f"cannot list entry points: {exc}"
        return PLUGINS
    for ep in sorted(eps, key=lambda e: e.name):
        if ep.name in PLUGINS or ep.name in PLUGIN_ERRORS:
            continue
        try:
            obj = ep.load()
            if callable(obj):
                obj()
        except Exception as exc:  # noqa: BLE001 - a broken plug-in is reported, not fatal
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            PLUGIN_ERRORS[ep.name] = f"{ep.value}: {type(exc).__name__}: {first}"
            continue
        dist = getattr(ep, "dist", None)
        PLUGINS[ep.name] = f"{dist.name} {dist.version}" if dist is not None else ep.value
    return PLUGINS


def plugin_failures() -> str:
    """``"; plug-in NAME failed: WHY"`` for every plug-in that did not load ('' if none).

    Appended to every "unknown method" message, so a method missing because its
    plug-in is broken says why.
    """
    return "".join(f"; plug-in {k} failed: {v}" for k, v in PLUGIN_ERRORS.items())


def resolve_method(name: str, field: str | None = None) -> MethodSpec:
    """Look up a preset, optionally overriding its field kind (``--field classic``)."""
    try:
        spec = METHODS[name]
    except KeyError:
        raise ValueError(
            f"method: unknown {name!r}; allowed: {', '.join(METHODS)}{plugin_failures()}"
        ) from None
    if field is None:
        return spec
    if field not in field_names():
        raise ValueError(f"field: unknown {field!r}; allowed: {', '.join(field_names())}")
    return replace(spec, field=field)


load_plugins()
