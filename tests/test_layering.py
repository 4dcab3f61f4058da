"""The numeric core must not import the edges (STYLE.md: arrows point into the core)."""

import subprocess
import sys

CORE = [
    "dpafsa.types",
    "dpafsa.dynamics",
    "dpafsa.formation",
    "dpafsa.allocation",
    "dpafsa.fields",
    "dpafsa.control.controller",
    "dpafsa.sim",
    "dpafsa.metrics",
    "dpafsa.methods",
    "dpafsa.safety",
    "dpafsa.sensing",
]
EDGE_LIBS = [
    "matplotlib",
    "plotly",
    "yaml",
    "pymavlink",
    "dask",
    "distributed",
    "typer",
    "rich",
    "pydantic",
    "clarabel",  # the centralized safety filter imports it on first use only
    "foxglove",  # run.mcap and the live view: dpafsa.logs only
    "mcap",
    "orjson",
    "websockets",
]


def test_core_imports_no_edge_library():
    # numba's own start-up may import yaml; only what dpafsa itself pulls in counts
    code = (
        "import sys\nimport numpy, scipy, scipy.optimize, scipy.spatial, numba\n"
        "before = set(sys.modules)\n"
        + "".join(f"import {m}\n" for m in CORE)
        + f"bad = [m for m in {EDGE_LIBS!r} if m in sys.modules and m not in before]\n"
        + "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"core pulled in: {out.stdout.strip()}"
