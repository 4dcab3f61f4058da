"""The README is a front door: short, two commands, an API example that runs, links that resolve.

The example is executed as written (in this process, from a temporary folder) and what it prints
is checked against the folders it writes; the links are checked against the
files and the headings they point at (the anchors as mkdocs' ``toc`` makes
them), so a page that moves or a heading that is renamed fails here.
"""

from __future__ import annotations

import json
import re
import unicodedata
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"


def _sections(text: str) -> dict[str, str]:
    """``## Title`` -> the text up to the next ``##`` heading."""
    parts = re.split(r"^## (.+)$", text, flags=re.MULTILINE)
    return {parts[i].strip(): parts[i + 1] for i in range(1, len(parts) - 1, 2)}


def _code_blocks(text: str, lang: str) -> list[str]:
    return re.findall(rf"^```{lang}\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL)


def _slug(title: str) -> str:
    """Python-Markdown's default ``toc`` slugify (what mkdocs uses for heading ids)."""
    value = unicodedata.normalize("NFKD", title).encode("ascii", "ignore").decode("ascii")
    value = re.sub(r"[^\w\s-]", "", value).strip().lower()
    return re.sub(r"[-\s]+", "-", value)


def test_readme_is_short_and_quick_start_is_the_two_commands():
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 300
    (block,) = _code_blocks(_sections(text)["Quick start"], "bash")
    commands = [line.split("#")[0].strip() for line in block.splitlines() if line.strip()]
    assert commands == ["make run", "make test"]
    makefile = (ROOT / "Makefile").read_text(encoding="utf-8")
    assert re.search(r"^run:", makefile, re.MULTILINE) and re.search(r"^test:", makefile, re.M)
    ci = [ln for ln in (ROOT / ".ci" / "run").read_text().splitlines() if ln and ln[0] != "#"]
    assert ci[-1] == "make test"


def test_readme_links_resolve_to_files_and_headings():
    text = README.read_text(encoding="utf-8")
    links = re.findall(r"\]\(([^)\s]+)\)", text)
    assert any(link.startswith("docs/") for link in links)
    for link in links:
        if link.startswith(("http://", "https://")):
            continue
        path, _, anchor = link.partition("#")
        target = ROOT / path
        assert target.exists(), f"README links to {link}: no such file"
        if anchor:
            headings = re.findall(r"^#{1,6} (.+)$", target.read_text(encoding="utf-8"), re.M)
            assert anchor in {_slug(h) for h in headings}, f"README links to {link}: no heading"


def test_no_internal_issue_numbers_in_readme_or_docs():
    pattern = re.compile(r"\bissues?\s*#?\d+|(?<![\w&/])#\d+\b|the issue's", re.IGNORECASE)
    for page in [README, *sorted((ROOT / "docs").glob("*.md"))]:
        for k, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1):
            hit = pattern.search(line)
            assert hit is None, f"{page.relative_to(ROOT)}:{k}: {hit.group(0)!r}"


def test_readme_api_example_runs_and_prints_what_it_writes(tmp_path, monkeypatch, capsys):
    section = _sections(README.read_text(encoding="utf-8"))["Python API in ten lines"]
    (example,) = _code_blocks(section, "python")
    assert len([ln for ln in example.splitlines() if ln.strip()]) <= 12
    monkeypatch.chdir(tmp_path)
    capsys.readouterr()
    exec(compile(example, "README.md", "exec"), {"__name__": "__main__"})
    lines = capsys.readouterr().out.splitlines()
    doc = json.loads((tmp_path / "runs" / "mine" / "metrics.json").read_text())
    assert doc["method"] == "dpaf-sa" and doc["seed"] == 0
    m = doc["metrics"]
    assert lines[0].split() == [str(m["f_rmse_m"]), str(m["d_min_m"]), str(m["t_conv_s"])]
    manifest = json.loads((tmp_path / "runs" / "cmp" / "manifest.json").read_text())
    assert manifest["methods"] == ["dpaf-sa", "hungarian-dp", "static"]
    stats = json.loads((tmp_path / "runs" / "cmp" / "summary.json").read_text())["per_method"]
    assert [ln.split()[0] for ln in lines[1:]] == manifest["methods"]
    for line in lines[1:]:  # what it prints is the folder's summary, rounded
        s = stats[line.split()[0]]["stats"]["t_conv_s"]
        want = f"{s['mean']:.1f} s [{s['ci95_low']:.1f}, {s['ci95_high']:.1f}]"
        assert line.endswith(f"T_Conv {want}"), line
