"""Scenario files <-> :class:`ScenarioConfig`: loading, overrides, dumping, built-ins.

This is the only module of dpafsa that reads YAML.  Files are parsed with a
subclass of ``yaml.SafeLoader`` that differs in two ways, both stricter or
closer to YAML 1.2: a repeated key in a mapping is an error (PyYAML would
silently keep the last), and ``1e-3`` is a float (YAML 1.1, hence PyYAML,
reads it as the string "1e-3").
"""

from __future__ import annotations

import copy
import os
import re
import types
from collections.abc import Iterable, Mapping
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Union, get_args, get_origin

import yaml
from pydantic import BaseModel, ValidationError

from dpafsa.scenario.errors import FieldError, ScenarioError, format_loc, join_path, short_repr
from dpafsa.scenario.schema import ScenarioConfig

__all__ = [
    "apply_overrides",
    "builtin_names",
    "dump_scenario",
    "list_scenarios",
    "load_scenario",
    "check_override_key",
    "parse_yaml",
    "read_text_file",
    "scenario_text",
    "translate_validation_error",
    "validate_scenario",
]


def _builtin_dir():
    return resources.files("dpafsa.scenario").joinpath("builtin")


# ----------------------------------------------------------------------------- YAML
class _Loader(yaml.SafeLoader):
    """SafeLoader + duplicate-key errors + YAML 1.2 floats without a dot (``1e-3``)."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: set = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                try:
                    dup = key in seen
                except TypeError:  # unhashable key: let SafeLoader report it
                    break
                if dup:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"duplicate key {key!r}", key_node.start_mark
                    )
                seen.add(key)
        return super().construct_mapping(node, deep=deep)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


class _Dumper(yaml.SafeDumper):
    """Flow style for lists of scalars (``[x, y, z]``), block style elsewhere."""


def _represent_list(dumper: yaml.SafeDumper, data: list):
    flow = all(not isinstance(x, list | dict) for x in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow)


_Dumper.add_representer(list, _represent_list)


def parse_yaml(text: str, *, source: str = "<string>") -> Any:
    """Parse YAML text with the scenario loader; syntax errors become :class:`ScenarioError`."""
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "(yaml)"
        what = getattr(exc, "problem", None) or str(exc)
        raise ScenarioError(source, where, f"YAML syntax error: {what}") from None


# ----------------------------------------------------------------------------- schema walking
def _unwrap(tp: Any) -> Any:
    """Strip Annotated[...] and Optional[...] from a type."""
    return _collect(tp, [])


def _is_model(tp: Any) -> bool:
    return isinstance(tp, type) and issubclass(tp, BaseModel)


def _model_at(
    loc: Iterable[str | int], root: type[BaseModel] = ScenarioConfig
) -> type[BaseModel] | None:
    """The schema model that holds the last element of ``loc`` (for 'allowed' lists)."""
    tp: Any = root
    for part in loc:
        tp = _unwrap(tp)
        if isinstance(part, int):
            if get_origin(tp) is list:
                tp = get_args(tp)[0]
                continue
            return None
        if not _is_model(tp) or part not in tp.model_fields:
            return None
        tp = tp.model_fields[part].annotation
    tp = _unwrap(tp)
    return tp if _is_model(tp) else None


def _allowed_keys(loc: tuple, root: type[BaseModel] = ScenarioConfig) -> str:
    model = _model_at(loc[:-1], root)
    return ", ".join(model.model_fields) if model is not None else "?"


# ----------------------------------------------------------------------------- errors
_RANGE = {
    "greater_than": ("gt", ">"),
    "greater_than_equal": ("ge", ">="),
    "less_than": ("lt", "<"),
    "less_than_equal": ("le", "<="),
}
_TYPES = {
    "float_type": "a number",
    "int_type": "an integer",
    "bool_type": "true or false",
    "string_type": "a string",
    "list_type": "a list",
    "model_type": "a mapping",
    "dict_type": "a mapping",
}


def translate_validation_error(
    exc: ValidationError, source: str, *, root: type[BaseModel] = ScenarioConfig
) -> ScenarioError:
    """The first pydantic error of a ``root`` model as a one-line ScenarioError."""
    err = exc.errors(include_url=False)[0]
    loc = tuple(err.get("loc", ()))
    path = format_loc(loc)
    kind = err.get("type", "")
    ctx = err.get("ctx") or {}
    got = short_repr(err.get("input"))
    if kind == "value_error" and isinstance(ctx.get("error"), FieldError):
        fe: FieldError = ctx["error"]
        return ScenarioError(source, join_path(format_loc(loc) if loc else "", fe.path), fe.message)
    if kind == "extra_forbidden":
        msg = f"unknown key; allowed: {_allowed_keys(loc, root)}"
    elif kind == "missing":
        msg = "required field is missing"
    elif kind == "literal_error":
        msg = f"got {got}; allowed: {ctx.get('expected', '?')}"
    elif kind in _RANGE:
        key, op = _RANGE[kind]
        msg = f"got {got}; allowed: {op} {ctx.get(key)}"
    elif kind == "finite_number":
        msg = f"got {got}; allowed: finite numbers (no NaN or inf)"
    elif kind in _TYPES:
        msg = f"expected {_TYPES[kind]}, got {got}"
    elif kind in ("too_short", "too_long"):
        lo, hi = _length_bounds(loc, root)
        want = f"{lo}" if lo == hi else f"{lo}..{hi if hi is not None else ''}"
        msg = f"has {ctx.get('actual_length')} items; allowed: {want} items"
    elif kind == "string_pattern_mismatch":
        msg = f"got {got}; allowed: letters, digits, '.', '_', '-'"
    elif kind == "string_too_short":
        msg = "must not be empty"
    else:
        msg = f"{err.get('msg', kind)} (got {got})"
    return ScenarioError(source, path, msg)


def _length_bounds(
    loc: tuple, root: type[BaseModel] = ScenarioConfig
) -> tuple[int | None, int | None]:
    """min/max length of the list at ``loc`` from the schema metadata (best effort)."""
    tp: Any = root
    meta: list = []
    for part in loc:
        meta = []
        tp = _collect(tp, meta)
        if isinstance(part, int):
            if get_origin(tp) is not list:
                return None, None
            tp, meta = get_args(tp)[0], []
        elif _is_model(tp) and part in tp.model_fields:
            info = tp.model_fields[part]
            meta = list(info.metadata)
            tp = info.annotation
        else:
            return None, None
    tp = _collect(tp, meta)
    lo = next((getattr(m, "min_length", None) for m in meta if hasattr(m, "min_length")), None)
    hi = next((getattr(m, "max_length", None) for m in meta if hasattr(m, "max_length")), None)
    return lo, hi


def _collect(tp: Any, meta: list) -> Any:
    """Strip Annotated[...] and Optional[...], gathering Annotated metadata into ``meta``."""
    while True:
        origin = get_origin(tp)
        if origin is Annotated:
            tp, *extra = get_args(tp)
            for m in extra:
                meta.extend(getattr(m, "metadata", [m]))
        elif origin in (Union, types.UnionType):
            args = [a for a in get_args(tp) if a is not type(None)]
            if len(args) != 1:
                return tp
            tp = args[0]
        else:
            return tp


# ----------------------------------------------------------------------------- overrides
_TOKEN = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]|(\.)")


def _parse_key(key: str, source: str, item: str) -> list[str | int]:
    parts: list[str | int] = []
    pos, expect_name = 0, True
    while pos < len(key):
        m = _TOKEN.match(key, pos)
        if m is None or (m.group(3) and expect_name) or (m.group(1) and not expect_name):
            raise ScenarioError(source, f"override {item!r}", "malformed key; use e.g. a.b[0].c")
        if m.group(1):
            parts.append(m.group(1))
            expect_name = False
        elif m.group(2):
            if not parts:
                raise ScenarioError(source, f"override {item!r}", "key cannot start with [i]")
            parts.append(int(m.group(2)))
        else:
            expect_name = True
        pos = m.end()
    if not parts or expect_name:
        raise ScenarioError(source, f"override {item!r}", "malformed key; use e.g. a.b[0].c")
    return parts


def _check_key(parts: list[str | int], source: str) -> None:
    """The key must name a field of the schema (list indices through list-typed fields)."""
    tp: Any = ScenarioConfig
    done: list[str | int] = []
    for part in parts:
        tp = _unwrap(tp)
        if isinstance(part, int):
            if get_origin(tp) is not list:
                raise ScenarioError(source, format_loc(done), "is not a list; cannot index it")
            tp = get_args(tp)[0]
        else:
            if not _is_model(tp):
                raise ScenarioError(source, format_loc(done), "is a value; it has no sub-keys")
            if part not in tp.model_fields:
                raise ScenarioError(
                    source,
                    format_loc([*done, part]),
                    f"unknown key; allowed: {', '.join(tp.model_fields)}",
                )
            tp = tp.model_fields[part].annotation
        done.append(part)


def check_override_key(key: str, *, source: str = "<overrides>") -> None:
    """Raise :class:`ScenarioError` unless ``key`` is a ``--set`` path of the schema."""
    _check_key(_parse_key(key.strip(), source, key), source)


def apply_overrides(
    data: Mapping[str, Any], overrides: Iterable[str], *, source: str = "<overrides>"
) -> dict[str, Any]:
    """Return a copy of raw scenario ``data`` with ``"dotted.key=value"`` overrides applied.

    The key is a path in the schema (``sim.t_end_s``, ``obstacles.spheres[0].radius_m``);
    the value is parsed as YAML (``20``, ``[[0, 0, 0]]``, ``null``, ``classic``).
    Unknown keys and malformed items raise :class:`ScenarioError`; values are
    checked later, by the schema.
    """
    out = copy.deepcopy(dict(data))
    if isinstance(overrides, str):
        raise TypeError("overrides: expected a sequence of 'key=value' strings, got one string")
    for item in overrides:
        if not isinstance(item, str) or "=" not in item:
            raise ScenarioError(source, f"override {item!r}", "expected 'dotted.key=value'")
        key, text = item.split("=", 1)
        parts = _parse_key(key.strip(), source, item)
        _check_key(parts, source)
        value = (
            parse_yaml(text, source=f"{source}: override {key.strip()}") if text.strip() else None
        )
        node: Any = out
        for k, (part, nxt) in enumerate(zip(parts[:-1], parts[1:], strict=True)):
            here = format_loc(parts[: k + 1])
            if isinstance(part, int):
                if not isinstance(node, list) or part >= len(node):
                    raise ScenarioError(source, here, "index out of range in the scenario")
                child = node[part]
            else:
                if not isinstance(node, dict):
                    raise ScenarioError(source, here, "parent is not a mapping in the scenario")
                child = node.get(part)
                if child is None and isinstance(nxt, str):
                    child = node[part] = {}
            if isinstance(nxt, int) and not isinstance(child, list):
                raise ScenarioError(source, here, "is not a list in the scenario; cannot index it")
            if isinstance(nxt, str) and not isinstance(child, dict):
                raise ScenarioError(source, here, "is not a mapping in the scenario")
            node = child
        last = parts[-1]
        if isinstance(last, int):
            if last >= len(node):
                raise ScenarioError(source, format_loc(parts), "index out of range in the scenario")
        node[last] = value
    return out


# ----------------------------------------------------------------------------- load / dump
def validate_scenario(
    data: Any, *, source: str = "<dict>", overrides: Iterable[str] = ()
) -> ScenarioConfig:
    """Validate a raw mapping (what a scenario file holds) after applying ``overrides``."""
    if not isinstance(data, Mapping):
        kind = "an empty file" if data is None else type(data).__name__
        raise ScenarioError(source, "(top level)", f"expected a mapping of sections, got {kind}")
    data = apply_overrides(data, overrides, source=source)
    try:
        return ScenarioConfig.model_validate(data)
    except ValidationError as exc:
        raise translate_validation_error(exc, source) from None


def builtin_names() -> list[str]:
    """Names of the built-in scenarios, sorted."""
    root = _builtin_dir()
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml"))


def scenario_text(name: str) -> str:
    """The text (with comments) of built-in scenario ``name``."""
    names = builtin_names()
    if name not in names:
        raise ScenarioError(
            str(name), "(scenario)", f"unknown built-in scenario; allowed: {', '.join(names)}"
        )
    return _builtin_dir().joinpath(f"{name}.yaml").read_text(encoding="utf-8")


def _is_path(name_or_path: str | os.PathLike) -> bool:
    if isinstance(name_or_path, os.PathLike):
        return True
    s = str(name_or_path)
    return s.endswith((".yaml", ".yml")) or os.sep in s or "/" in s or os.path.isfile(s)


def read_text_file(path: Path, source: str) -> str:
    """The UTF-8 text of a YAML file; a missing or unreadable file is a one-line ScenarioError."""
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(source, "(file)", "no such file") from None
    except OSError as exc:
        raise ScenarioError(source, "(file)", f"cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            source, "(file)", f"not UTF-8 text (byte {exc.start}); allowed: a YAML file"
        ) from None


def load_scenario(
    name_or_path: str | os.PathLike, *, overrides: Iterable[str] = ()
) -> ScenarioConfig:
    """Load a built-in scenario by name or a ``.yaml`` file, apply overrides, validate.

    Parameters
    ----------
    name_or_path : built-in name (see :func:`list_scenarios`) or path of a YAML file.
    overrides : ``"dotted.key=value"`` strings applied before validation
        (``"sim.t_end_s=20"``, ``"run.seed=3"``); see :func:`apply_overrides`.

    A file without ``name`` gets its file stem as the name.

    Raises
    ------
    ScenarioError
        One line ``"<file or name>: <field path>: <what is wrong>; allowed: ..."``.
    """
    if _is_path(name_or_path):
        path = Path(name_or_path)
        source = str(path)
        text = read_text_file(path, source)
        default_name = re.sub(r"[^A-Za-z0-9._-]", "-", path.stem) or "scenario"
    else:
        source = str(name_or_path)
        text = scenario_text(source)
        default_name = source
    data = parse_yaml(text, source=source)
    if isinstance(data, dict):
        data.setdefault("name", default_name)
    return validate_scenario(data, source=source, overrides=overrides)


def dump_scenario(cfg: ScenarioConfig) -> str:
    """YAML of the fully resolved scenario (every default filled in).

    ``load_scenario`` of the dumped text (saved as a .yaml file) returns a
    config equal to ``cfg``.
    """
    header = f"# resolved scenario {cfg.name!r}: every value explicit (dpafsa dump_scenario)\n"
    body = yaml.dump(
        cfg.model_dump(mode="python"),
        Dumper=_Dumper,
        sort_keys=False,
        allow_unicode=True,
        width=100,
    )
    return header + body


def list_scenarios() -> list[tuple[str, str]]:
    """Built-in scenarios as ``(name, description)`` pairs, sorted by name."""
    out = []
    for name in builtin_names():
        data = parse_yaml(scenario_text(name), source=name)
        desc = data.get("description", "") if isinstance(data, dict) else ""
        out.append((name, " ".join(str(desc).split())))
    return out
