"""Self-contained HTML and Markdown reports (``dpafsa reproduce``).

The content is plain data (:class:`ReportData`: sections of paragraphs,
tables, PNG figures, interactive replays, collapsible text blocks), built by
:mod:`dpafsa.experiments.reproduce`; this module only renders it.

- ``report.html`` works offline and keeps working when moved alone: PNGs are
  embedded as base64 ``data:`` URIs and plotly.js is inlined once (no CDN, no
  ``http(s)`` script source). Its scripts set ``data-rendered="ok"`` (or
  ``"error"``) and ``data-js-errors="<count>"`` on the ``<html>`` element
  once every replay is drawn; page errors and ``console.error`` calls are
  listed in ``<pre id="js-errors">``. A headless browser test reads these.
- ``report.md`` references the PNGs by paths relative to the output folder.

Both files are written atomically (temporary file + rename).
"""

from __future__ import annotations

import base64
import html
import json
import os
import re
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dpafsa.types import Trajectory


@dataclass(frozen=True)
class Table:
    """A table: ``rows`` of cell strings; ``row_classes`` optional CSS class per row
    (``"ok"``, ``"bad"``, ``"warn"``) used to colour verdicts in the HTML."""

    columns: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    title: str = ""
    note: str = ""
    row_classes: tuple[str, ...] = ()


@dataclass(frozen=True)
class FigureRef:
    """A PNG on disk and its caption."""

    path: Path
    caption: str = ""


@dataclass(frozen=True)
class FigureGrid:
    """PNG figures shown side by side, ``columns`` per row."""

    figures: tuple[FigureRef, ...]
    title: str = ""
    caption: str = ""
    columns: int = 2


@dataclass(frozen=True)
class Replay:
    """An interactive 3-D replay (:func:`dpafsa.viz.replay.replay_figure`) of one run."""

    title: str
    trajectory: Trajectory
    obstacles: Any = None
    max_frames: int = 150


@dataclass(frozen=True)
class Details:
    """A collapsible block of preformatted text (e.g. a resolved scenario YAML)."""

    summary: str
    text: str


@dataclass(frozen=True)
class Section:
    """One report section; its parts render in the order paragraphs, tables,
    figures, replays, details. Paragraph text may use ``code`` and **bold**."""

    title: str
    paragraphs: tuple[str, ...] = ()
    tables: tuple[Table, ...] = ()
    figures: tuple[FigureGrid, ...] = ()
    replays: tuple[Replay, ...] = ()
    details: tuple[Details, ...] = ()
    anchor: str = ""


@dataclass(frozen=True)
class ReportData:
    """Everything the report shows."""

    title: str
    sections: tuple[Section, ...]
    meta: tuple[tuple[str, str], ...] = ()
    summary: tuple[str, ...] = field(default=())


_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0;color:#1d2330;
     background:#fafbfc;line-height:1.45}
main{max-width:1200px;margin:0 auto;padding:1rem 1.5rem 4rem}
h1{font-size:1.7rem;margin:.6rem 0}h2{margin-top:2.2rem;border-bottom:2px solid #d7dce4;
   padding-bottom:.2rem}h3{margin-top:1.4rem}
nav{background:#1d2330;color:#fff;padding:.5rem 1.5rem;position:sticky;top:0;z-index:10}
nav a{color:#cfe3ff;margin-right:1rem;text-decoration:none;font-size:.9rem}
table{border-collapse:collapse;margin:.6rem 0 1rem;font-size:.9rem;background:#fff}
th,td{border:1px solid #d7dce4;padding:.3rem .55rem;text-align:left;vertical-align:top}
th{background:#eef1f6}td.num{text-align:right;font-variant-numeric:tabular-nums}
tr.ok td.verdict{background:#dff3e3;font-weight:600}tr.bad td.verdict{background:#fbe0e0;
   font-weight:600}tr.warn td.verdict{background:#fff3cd;font-weight:600}
.grid{display:grid;gap:.8rem}figure{margin:0;background:#fff;border:1px solid #e3e7ee;padding:.4rem}
figure img{width:100%;height:auto}figcaption{font-size:.8rem;color:#56607a}
.replay{width:100%;min-height:560px;background:#fff;border:1px solid #e3e7ee;margin:.5rem 0 2rem}
details{margin:.5rem 0;background:#fff;border:1px solid #e3e7ee;padding:.3rem .6rem}
summary{cursor:pointer;font-weight:600}pre{overflow:auto;font-size:.8rem;background:#f4f6f9;
   padding:.6rem}code{background:#eef1f6;padding:0 .2rem;border-radius:3px}
.meta td:first-child{font-weight:600}.summary{background:#fff;border-left:4px solid #3b6fd8;
   padding:.4rem 1rem;margin:1rem 0}#js-errors:empty{display:none}
#js-errors{color:#a00;background:#fee}
"""

# Runs before plotly.js: records page errors and console.error calls so a
# headless browser (tests/test_browser.py) can read them from the DOM.
_ERROR_HOOK_JS = """
(function(){
  var root = document.documentElement, errs = [];
  root.dataset.jsErrors = "0"; root.dataset.rendered = "pending";
  function note(msg){
    errs.push(String(msg)); root.dataset.jsErrors = String(errs.length);
    var pre = document.getElementById("js-errors"); if (pre) pre.textContent = errs.join("\\n");
  }
  window.__reportNote = note;
  window.addEventListener("error", function(e){ note("error: " + (e.message || e)); });
  window.addEventListener("unhandledrejection",
                          function(e){ note("unhandled rejection: " + e.reason); });
  var ce = console.error;
  console.error = function(){ note("console.error: " + Array.prototype.join.call(arguments, " "));
                              return ce.apply(console, arguments); };
})();
"""

# Draws every replay from its embedded JSON, then marks the page as rendered.
_LOADER_JS = """
(function(){
  var root = document.documentElement;
  try {
    var divs = Array.prototype.slice.call(document.querySelectorAll("div.replay[data-figure]"));
    var jobs = divs.map(function(div){
      var fig = JSON.parse(document.getElementById(div.dataset.figure).textContent);
      return Plotly.newPlot(div, fig.data, fig.layout, {responsive: true, displaylogo: false})
        .then(function(){ return fig.frames ? Plotly.addFrames(div, fig.frames) : null; });
    });
    Promise.all(jobs).then(function(){
      root.dataset.plots = String(document.querySelectorAll(".js-plotly-plot").length);
      root.dataset.rendered = "ok";
    }, function(e){ window.__reportNote("plot failed: " + e); root.dataset.rendered = "error"; });
  } catch (e) {
    window.__reportNote("plot failed: " + e); root.dataset.rendered = "error";
  }
})();
"""


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "section"


def _inline_html(text: str) -> str:
    out = html.escape(text)
    out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
    return re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", out)


def _is_number(cell: str) -> bool:
    return bool(re.fullmatch(r"[-+\u2212]?[0-9][0-9.,eE+\-%\u2212 ]*( ?[a-z%]+)?", cell.strip()))


def _table_html(t: Table) -> str:
    parts = []
    if t.title:
        parts.append(f"<h3>{_inline_html(t.title)}</h3>")
    head = "".join(f"<th>{_inline_html(c)}</th>" for c in t.columns)
    body = []
    for k, row in enumerate(t.rows):
        cls = t.row_classes[k] if k < len(t.row_classes) else ""
        cells = []
        for name, cell in zip(t.columns, row, strict=True):
            css = []
            if name.lower() == "verdict":
                css.append("verdict")
            elif _is_number(cell):
                css.append("num")
            attr = f' class="{" ".join(css)}"' if css else ""
            cells.append(f"<td{attr}>{_inline_html(cell)}</td>")
        attr = f' class="{cls}"' if cls else ""
        body.append(f"<tr{attr}>{''.join(cells)}</tr>")
    parts.append(f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>")
    if t.note:
        parts.append(f"<p><small>{_inline_html(t.note)}</small></p>")
    return "\n".join(parts)


def _png_data_uri(path: Path) -> str:
    return "data:image/png;base64," + base64.b64encode(Path(path).read_bytes()).decode("ascii")


def _grid_html(g: FigureGrid) -> str:
    parts = []
    if g.title:
        parts.append(f"<h3>{_inline_html(g.title)}</h3>")
    cols = max(1, int(g.columns))
    parts.append(f'<div class="grid" style="grid-template-columns:repeat({cols},1fr)">')
    for f in g.figures:
        alt = html.escape(f.caption or Path(f.path).name, quote=True)
        cap = f"<figcaption>{_inline_html(f.caption)}</figcaption>" if f.caption else ""
        parts.append(f'<figure><img alt="{alt}" src="{_png_data_uri(f.path)}">{cap}</figure>')
    parts.append("</div>")
    if g.caption:
        parts.append(f"<p><small>{_inline_html(g.caption)}</small></p>")
    return "\n".join(parts)


def _figure_json(fig: Any) -> str:
    # Inside <script type="application/json"> only "</" could end the element early.
    return fig.to_json().replace("</", "<\\/")


def render_html(data: ReportData) -> str:
    """The report as one offline HTML document (plotly.js inlined once if there are replays)."""
    from plotly.offline import get_plotlyjs

    from dpafsa.viz.replay import replay_figure

    anchors = [s.anchor or _slug(s.title) for s in data.sections]
    nav = "".join(
        f'<a href="#{a}">{html.escape(s.title)}</a>'
        for a, s in zip(anchors, data.sections, strict=True)
    )
    body = [f"<h1>{html.escape(data.title)}</h1>"]
    if data.meta:
        rows = "".join(
            f"<tr><td>{html.escape(k)}</td><td>{_inline_html(v)}</td></tr>" for k, v in data.meta
        )
        body.append(f'<table class="meta"><tbody>{rows}</tbody></table>')
    if data.summary:
        items = "".join(f"<li>{_inline_html(s)}</li>" for s in data.summary)
        body.append(f'<div class="summary"><ul>{items}</ul></div>')
    body.append('<pre id="js-errors"></pre>')
    scripts = []
    n_replay = 0
    for anchor, sec in zip(anchors, data.sections, strict=True):
        body.append(f'<section id="{anchor}"><h2>{html.escape(sec.title)}</h2>')
        body += [f"<p>{_inline_html(p)}</p>" for p in sec.paragraphs]
        body += [_table_html(t) for t in sec.tables]
        body += [_grid_html(g) for g in sec.figures]
        for r in sec.replays:
            n_replay += 1
            fig = replay_figure(r.trajectory, r.obstacles, title=r.title, max_frames=r.max_frames)
            fid = f"replay-data-{n_replay}"
            body.append(f"<h3>{html.escape(r.title)}</h3>")
            body.append(f'<div class="replay" id="replay-{n_replay}" data-figure="{fid}"></div>')
            scripts.append(
                f'<script type="application/json" id="{fid}">{_figure_json(fig)}</script>'
            )
        for d in sec.details:
            body.append(
                f"<details><summary>{html.escape(d.summary)}</summary>"
                f"<pre>{html.escape(d.text)}</pre></details>"
            )
        body.append("</section>")
    plotly_js = ""
    if n_replay:
        # plotly.js, inline, once for the whole page (offline; no CDN).
        plotly_js = f"<script>{get_plotlyjs()}</script>"
    loader = (
        f"<script>{_LOADER_JS}</script>"
        if n_replay
        else (
            '<script>document.documentElement.dataset.plots="0";'
            'document.documentElement.dataset.rendered="ok";</script>'
        )
    )
    return "\n".join(
        [
            "<!DOCTYPE html>",
            '<html lang="en">',
            "<head>",
            '<meta charset="utf-8">',
            '<meta name="viewport" content="width=device-width, initial-scale=1">',
            f"<title>{html.escape(data.title)}</title>",
            f"<style>{_CSS}</style>",
            f"<script>{_ERROR_HOOK_JS}</script>",
            plotly_js,
            "</head>",
            "<body>",
            f"<nav>{nav}</nav>",
            "<main>",
            *body,
            "</main>",
            *scripts,
            loader,
            "</body>",
            "</html>",
            "",
        ]
    )


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _table_md(t: Table) -> list[str]:
    out = []
    if t.title:
        out += [f"### {t.title}", ""]
    out.append("| " + " | ".join(_md_cell(c) for c in t.columns) + " |")
    out.append("|" + "|".join("---" for _ in t.columns) + "|")
    out += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in t.rows]
    out.append("")
    if t.note:
        out += [f"*{t.note}*", ""]
    return out


def render_markdown(data: ReportData, base_dir: str | Path) -> str:
    """The report as Markdown; figures are linked relative to ``base_dir`` (the report folder)."""
    base = Path(base_dir)
    out = [f"# {data.title}", ""]
    if data.meta:
        out += ["| | |", "|---|---|"]
        out += [f"| {_md_cell(k)} | {_md_cell(v)} |" for k, v in data.meta]
        out.append("")
    if data.summary:
        out += [f"- {s}" for s in data.summary]
        out.append("")
    for sec in data.sections:
        out += [f"## {sec.title}", ""]
        for p in sec.paragraphs:
            out += [p, ""]
        for t in sec.tables:
            out += _table_md(t)
        for g in sec.figures:
            if g.title:
                out += [f"### {g.title}", ""]
            for f in g.figures:
                rel = Path(os.path.relpath(Path(f.path), base)).as_posix()
                out += [f"![{f.caption or Path(f.path).name}]({rel})", ""]
            if g.caption:
                out += [f"*{g.caption}*", ""]
        for r in sec.replays:
            out += [f"*Interactive 3-D replay \u201c{r.title}\u201d: open `report.html`.*", ""]
        for d in sec.details:
            out += ["<details>", f"<summary>{html.escape(d.summary)}</summary>", ""]
            out += ["```yaml" if d.summary.lower().endswith("yaml") else "```", d.text.rstrip()]
            out += ["```", "", "</details>", ""]
    return "\n".join(out).rstrip() + "\n"


def _atomic_write(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; a report is meant to be shared
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_report(out_dir: str | Path, data: ReportData) -> tuple[Path, Path]:
    """Write ``report.html`` and ``report.md`` into ``out_dir``; returns their paths.

    Both are rendered fully in memory first, then each is written atomically
    (Markdown first, HTML last), so a crash never leaves a partial file.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md_text = render_markdown(data, out)
    html_text = render_html(data)
    md_path, html_path = out / "report.md", out / "report.html"
    _atomic_write(md_path, md_text)
    _atomic_write(html_path, html_text)
    return html_path, md_path


def dumps_compact(value: Any, limit: int = 120) -> str:
    """Short one-line JSON-ish rendering of a config value for tables."""
    text = json.dumps(value, default=str, separators=(", ", ": "))
    return text if len(text) <= limit else text[: limit - 3] + "..."
