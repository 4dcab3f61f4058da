"""Load a script of examples/ as a module (for the tests that run its ``main(argv)``)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def load_example(name: str):
    """examples/NAME as a module of its own (not left in sys.modules)."""
    stem = name.removesuffix(".py")
    spec = importlib.util.spec_from_file_location(f"example_{stem}", EXAMPLES / name)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
