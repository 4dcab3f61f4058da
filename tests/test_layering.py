"""The numeric core must not import the edges (STYLE.md: arrows point into the core)."""

import ast
import subprocess
import sys
from pathlib import Path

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
    "dpafsa.numerics",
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
    "optuna",  # dpafsa calibrate only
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


# ----------------------------------------------------------------------------- import graph
# Read with ast from the sources (nothing is imported): every ``import`` / ``from ... import``
# of a dpafsa module anywhere in a module, at top level, inside functions or under
# ``if TYPE_CHECKING:``.  ``from dpafsa import __version__`` and the like (the root package)
# do not count: everything is under it.
SRC = Path(__file__).resolve().parents[1] / "src"

#: Import cycles still to break, each with its owner; remove an entry once it is gone.
KNOWN_CYCLES: set[frozenset[str]] = set()

#: Private names (or private modules) still imported across top-level packages, as
#: "importing file: module.name"; each with its owner.  Remove entries as they are fixed.
#: Empty: shared numeric kernels live in dpafsa.numerics, under public names.
KNOWN_PRIVATE_IMPORTS: set[str] = set()


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in (SRC / "dpafsa").rglob("*.py")}


def _imports(name: str, path: Path):
    """(module, imported name or None, line) of every dpafsa import in one source file."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, None, node.lineno
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([node.module] if node.module else []))
            for alias in node.names:
                yield base, alias.name, node.lineno


def _import_graph() -> dict[str, set[str]]:
    graph = {}
    for name, path in MODULES.items():
        edges = set()
        for base, imported, _ in _imports(name, path):
            if imported and f"{base}.{imported}" in MODULES:
                edges.add(f"{base}.{imported}")
            elif base in MODULES:
                edges.add(base)
        graph[name] = edges - {name, "dpafsa"}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[frozenset[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            w = next(children, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = set()
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.add(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    found.append(frozenset(comp))
    return found


def test_cycle_finder_finds_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert _cycles(graph) == [frozenset({"a", "b", "c"})]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles_among_dpafsa_modules():
    cycles = set(_cycles(_import_graph()))
    new = [sorted(c) for c in cycles - KNOWN_CYCLES]
    assert not new, f"import cycles: {new}"
    gone = [sorted(c) for c in KNOWN_CYCLES - cycles]
    assert not gone, f"no longer cycles, remove from KNOWN_CYCLES: {gone}"


def _private(part: str) -> bool:
    return part.startswith("_") and not part.startswith("__")


def _top(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def test_no_private_name_is_imported_across_top_level_packages():
    found = set()
    for name, path in MODULES.items():
        for base, imported, _ in _imports(name, path):
            if not base.startswith("dpafsa.") or _top(base) == _top(name):
                continue
            target = f"{base}.{imported}" if imported else base
            if any(_private(p) for p in target.split(".")):
                rel = path.relative_to(SRC / "dpafsa").as_posix()
                found.add(f"{rel}: {target}")
    new = sorted(found - KNOWN_PRIVATE_IMPORTS)
    assert not new, "private names imported across packages:\n" + "\n".join(new)
    gone = sorted(KNOWN_PRIVATE_IMPORTS - found)
    assert not gone, "fixed, remove from KNOWN_PRIVATE_IMPORTS:\n" + "\n".join(gone)


def test_numerics_imports_no_other_dpafsa_package():
    # the shared primitives sit below every package that uses them
    found = sorted(
        f"{name}: {base}"
        for name, path in MODULES.items()
        if _top(name) == "numerics"
        for base, _, _ in _imports(name, path)
        if base.startswith("dpafsa.") and _top(base) != "numerics"
    )
    assert len([m for m in MODULES if _top(m) == "numerics"]) >= 5
    assert not found, f"dpafsa.numerics imports: {found}"
