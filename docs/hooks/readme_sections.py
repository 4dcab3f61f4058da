"""mkdocs hook: pages pull sections of README.md, so the home page never drifts from it.

A line ``<!-- readme: TITLE -->`` in a page is replaced by the README section
whose heading is TITLE (``## TITLE`` or ``### TITLE``, up to the next heading
of the same or a higher level); ``<!-- readme: (intro) -->`` is the text
between the title and the first section. Links into the repository are
rewritten for the site: ``docs/X.md`` -> ``X.md``; links to other files
become plain code text (the site holds only the docs). An unknown TITLE fails
the build.
"""

from __future__ import annotations

import re
from pathlib import Path

_MARK = re.compile(r"^<!-- readme: (.+?) -->$", re.MULTILINE)
_HEADING = re.compile(r"^(#{1,6}) (.+)$")
_LINK = re.compile(r"\[([^\]]+)\]\(([^)#\s]+)(#[^)]*)?\)")


def _sections(text: str) -> dict[str, str]:
    lines = text.splitlines()
    heads = [
        (k, len(m.group(1)), m.group(2).strip())
        for k, line in enumerate(lines)
        if (m := _HEADING.match(line))
    ]
    out = {"(intro)": "\n".join(lines[heads[0][0] + 1 : heads[1][0]]) if len(heads) > 1 else ""}
    for i, (k, level, title) in enumerate(heads):
        end = next((j for j, lv, _ in heads[i + 1 :] if lv <= level), len(lines))
        out[title] = "\n".join(lines[k:end])
    return out


def _relink(md: str) -> str:
    def fix(m: re.Match) -> str:
        label, target, anchor = m.group(1), m.group(2), m.group(3) or ""
        if target.startswith(("http://", "https://")):
            return m.group(0)
        if target.startswith("docs/") and target.endswith(".md"):
            return f"[{label}]({target[len('docs/') :]}{anchor})"
        return label if label.startswith("`") else f"`{label}`"

    return _LINK.sub(fix, md)


def on_page_markdown(markdown: str, page, config, files) -> str:
    if "<!-- readme:" not in markdown:
        return markdown
    readme = Path(config["config_file_path"]).parent / "README.md"
    sections = _sections(readme.read_text(encoding="utf-8"))

    def repl(m: re.Match) -> str:
        title = m.group(1).strip()
        if title not in sections:
            raise KeyError(f"{page.file.src_path}: README.md has no section {title!r}")
        return _relink(sections[title])

    return _MARK.sub(repl, markdown)
