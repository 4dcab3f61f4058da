"""One-line scenario errors and the translation of pydantic/YAML failures into them."""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["FieldError", "ScenarioError", "format_loc"]


class ScenarioError(ValueError):
    """A scenario file, override or build step is invalid.

    ``str(err)`` is a single line ``"<source>: <path>: <message>"``, where
    ``source`` is the file path or built-in name, ``path`` the dotted field path
    (list indices as ``[i]``; a line number for YAML syntax errors) and
    ``message`` says what is wrong and, where it is a closed set or a range,
    ``"; allowed: ..."``.

    Attributes
    ----------
    source, path, message : str
        The three parts of the line (each already free of newlines).
    """

    def __init__(self, source: str, path: str, message: str) -> None:
        self.source = _one_line(str(source))
        self.path = _one_line(str(path))
        self.message = _one_line(str(message))
        super().__init__(f"{self.source}: {self.path}: {self.message}")


class FieldError(ValueError):
    """Raised inside schema validators: ``path`` is relative to the model that raised it."""

    def __init__(self, path: str, message: str) -> None:
        super().__init__(message)
        self.path = path
        self.message = message


def _one_line(text: str) -> str:
    return " ".join(text.split())


def format_loc(loc: Sequence[str | int]) -> str:
    """``("vehicles", "initial_positions_m", 3, 1)`` -> ``"vehicles.initial_positions_m[3][1]"``."""
    out = ""
    for part in loc:
        if isinstance(part, int) and not isinstance(part, bool):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def join_path(prefix: str, rel: str) -> str:
    """Join a model location with a validator's relative path (which may start with ``[i]``)."""
    if not prefix or prefix == "(top level)":
        return rel or "(top level)"
    if not rel:
        return prefix
    return prefix + rel if rel.startswith("[") else f"{prefix}.{rel}"


def short_repr(value: object, limit: int = 60) -> str:
    """``repr`` clipped to ``limit`` characters (inputs can be whole sections)."""
    text = _one_line(repr(value))
    return text if len(text) <= limit else text[: limit - 3] + "..."
