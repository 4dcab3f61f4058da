"""The reference documentation builds offline with warnings as errors, and covers the API.

``mkdocs build --strict`` (mkdocs + mkdocstrings-python, the ``docs`` extra)
fails on a broken link or cross-reference and on a docstring that documents
a parameter the signature does not have; a second build of a deliberately
broken page checks that it does. A public name without a docstring does not
make mkdocs warn, so that is checked here directly.
"""

from __future__ import annotations

import inspect
import re
import subprocess
import sys
from pathlib import Path

import pytest

import dpafsa.api

ROOT = Path(__file__).resolve().parent.parent


def _mkdocs(config: Path, site: Path) -> subprocess.CompletedProcess:
    try:
        import mkdocs  # noqa: F401
        import mkdocstrings_handlers.python  # noqa: F401
    except ImportError:
        pytest.fail("mkdocs / mkdocstrings-python missing: install the docs extra (make install)")
    return subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(config), "-d", str(site)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=config.parent,
    )


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("docs") / "site"
    r = _mkdocs(ROOT / "mkdocs.yml", out)
    assert r.returncode == 0, r.stderr[-3000:]
    return out


def test_docs_build_strict_and_document_every_public_name(site):
    ref = (site / "reference.html").read_text(encoding="utf-8")
    for name in dpafsa.api.__all__:
        assert f'id="dpafsa.api.{name}"' in ref, f"{name} is not on the reference page"
    guide = (site / "guide.html").read_text(encoding="utf-8")
    assert "Monte Carlo experiments" in guide and "Built-in scenarios" in guide
    home = (site / "index.html").read_text(encoding="utf-8")
    assert "Results at a glance" in home and "-46.1" in home  # pulled from README.md
    for page, text in {
        "results": "The MILP baseline flies its plan",
        "sensing": "Where allocation matters",
        "safety": "safety-forest",
        "scale": "swarm-10k",
        "performance": "What one SA reallocation costs",
        "plugins": "dpafsa.plugins",
        "model-in-code": "Local-minimum escape",
    }.items():
        assert text in (site / f"{page}.html").read_text(encoding="utf-8"), page
    hil = (site / "hil.html").read_text(encoding="utf-8")
    assert "ardupilot-tcp" in hil and "14540" in hil
    api_page = re.sub(r"<[^>]+>", "", (site / "python-api.html").read_text("utf-8"))
    assert "HysteresisHungarian" in api_page and "sw.table" in api_page  # the examples
    for page in ("MODEL", "ARCHITECTURE"):
        assert (site / f"{page}.html").is_file()


def test_pages_load_nothing_from_the_network(site):
    remote = re.compile(r"""<(?:script|link|img)\b[^>]*\b(?:src|href)=["']?(?:https?:)?//""")
    for page in site.rglob("*.html"):
        hit = remote.search(page.read_text(encoding="utf-8"))
        assert hit is None, f"{page.relative_to(site)}: {hit.group(0)}"


def test_strict_build_fails_on_a_broken_reference_and_a_wrong_docstring(tmp_path):
    (tmp_path / "src" / "badpkg").mkdir(parents=True)
    (tmp_path / "src" / "badpkg" / "__init__.py").write_text(
        'def f(x: int) -> int:\n    """Double.\n\n    Parameters\n    ----------\n'
        '    y : int\n        Not a parameter of f.\n    """\n    return 2 * x\n'
    )
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "index.md").write_text("# t\n\n::: badpkg.f\n\nSee [g][badpkg.g].\n")
    (tmp_path / "mkdocs.yml").write_text(
        "site_name: t\nplugins:\n  - autorefs\n  - mkdocstrings:\n      handlers:\n"
        "        python:\n          paths: [src]\n          options:\n"
        "            docstring_style: numpy\n"
    )
    r = _mkdocs(tmp_path / "mkdocs.yml", tmp_path / "site")
    assert r.returncode != 0
    assert "badpkg.g" in r.stderr  # the unresolved cross-reference
    assert "does not appear in the function signature" in r.stderr  # griffe on the docstring


def _own_doc(obj) -> str:
    doc = obj.__dict__.get("__doc__") if inspect.isclass(obj) else obj.__doc__
    return (doc or "").strip()


def test_every_public_name_and_member_has_a_docstring():
    missing = []
    for name in dpafsa.api.__all__:
        obj = getattr(dpafsa.api, name)
        if not _own_doc(obj):
            missing.append(name)
        if inspect.isclass(obj) and obj.__module__.startswith("dpafsa.api."):
            for attr, member in vars(obj).items():
                if attr.startswith("_"):
                    continue
                target = member.__func__ if isinstance(member, classmethod) else member
                if isinstance(target, property):
                    target = target.fget
                if callable(target) and not (target.__doc__ or "").strip():
                    missing.append(f"{name}.{attr}")
    assert not missing, f"public names without a docstring: {missing}"
