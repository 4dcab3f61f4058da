"""dpafsa: DPAF-SA formation control for UAV swarms (Electronics 2026, 15(2), 257)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("dpafsa")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"
