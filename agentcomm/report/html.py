"""A report as one self-contained HTML page: figures embedded as base64 PNG, tables sortable
by a click on a column header (a few lines of inline JavaScript), no external resource (no CDN,
no web font), so the file opens offline in any browser and can be mailed as one attachment.

:func:`page` renders the sections of a :class:`~agentcomm.report.build.Report`; the Markdown
that sections carry as text is the small subset the report writes (headings, paragraphs,
lists, pipe tables, bold, italic, code, links), converted here.
"""

from __future__ import annotations

import base64
import html
import math
import re
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from agentcomm.report.figures import Figure
from agentcomm.report.tables import Table

if TYPE_CHECKING:  # pragma: no cover
    from agentcomm.report.build import Report

CSS = """
body{font:15px/1.45 system-ui,-apple-system,"Segoe UI",sans-serif;max-width:1200px;
margin:2em auto;padding:0 1em;color:#111}
h1,h2,h3,h4{line-height:1.2}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;margin:.6em 0 .3em;font-size:13px}
caption{text-align:left;font-weight:600;padding:.3em 0}
th,td{border-bottom:1px solid #ddd;padding:.25em .6em;text-align:left;vertical-align:top}
td.num{text-align:right;font-variant-numeric:tabular-nums}
table.sortable th{cursor:pointer;user-select:none;background:#f4f4f4}
th[aria-sort=ascending]::after{content:" \\25B2"}th[aria-sort=descending]::after{content:" \\25BC"}
.wrap{overflow-x:auto}.note{font-size:13px;color:#444;margin-top:0}.files{font-weight:400}
figure{margin:1.2em 0}figure img{max-width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:13px;color:#333;max-width:1000px}code{font-size:90%}
"""

#: Click a header: sort by that column, again: reverse. Numbers (data-v, else the cell's
#: leading number) compare as numbers, text as text; empty cells stay last.
SORT_JS = """
function sortBy(th){const t=th.closest("table"),b=t.tBodies[0],c=th.cellIndex,
asc=th.getAttribute("aria-sort")!=="ascending";
for(const h of th.parentNode.cells)h.removeAttribute("aria-sort");
th.setAttribute("aria-sort",asc?"ascending":"descending");
const key=r=>{const d=r.cells[c],v=(d.dataset.v??d.textContent).trim();
if(v==="")return null;const n=parseFloat(v);return /^[-+]?[0-9.]/.test(v)&&!isNaN(n)?n:v};
const rows=Array.from(b.rows).map(r=>[key(r),r]);
rows.sort(([x],[y])=>{if(x===null||y===null)return(x===null)-(y===null);
const o=typeof x==="number"&&typeof y==="number"?x-y:String(x).localeCompare(String(y),
undefined,{numeric:true});return asc?o:-o});
for(const[,r]of rows)b.appendChild(r)}
document.querySelectorAll("table.sortable th").forEach(h=>h.addEventListener("click",
()=>sortBy(h)));
"""


def page(report: Report, preamble: str = "") -> str:
    """The whole report as one HTML document."""
    body = [f"<h1>{html.escape(report.title)}</h1>"]
    if preamble:
        body.append(markdown(preamble))
    toc = [s for s in report.sections if s.level == 2]
    if len(toc) > 2:
        body.append("<p>Contents: " + " · ".join(
            f'<a href="#{_anchor(s.heading)}">{html.escape(s.heading)}</a>' for s in toc)
            + "</p>")
    for s in report.sections:
        lvl = min(6, s.level)
        body.append(f'<h{lvl} id="{_anchor(s.heading)}">{html.escape(s.heading)}</h{lvl}>')
        if s.text:
            body.append(markdown(s.text))
        for item in s.items:
            body.append(_item(item))
    lacks = list(report.lacks)   # what report.md lists, whether or not it was written yet
    for s in report.sections:
        for item in s.items:
            if isinstance(item, Figure):
                lacks += [x for m in item.missing
                          if (x := f"figure `{item.name}`: {m}") not in lacks]
    if lacks:
        body.append('<h2 id="lacks">What this report lacks</h2><ul>'
                    + "".join(f"<li>{_inline(x)}</li>" for x in lacks) + "</ul>")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<meta name=\"viewport\" content=\"width=device-width,initial-scale=1\">"
            f"<title>{html.escape(report.title)}</title><style>{CSS}</style></head>\n<body>\n"
            + "\n".join(body) + f"\n<script>{SORT_JS}</script>\n</body></html>\n")


def _item(item: Table | Figure | str) -> str:
    if isinstance(item, str):
        return markdown(item)
    if isinstance(item, Table):
        return table(item)
    return figure(item)


def figure(fig: Figure) -> str:
    """A figure with its PNG inlined as a data URI and its caption."""
    cap = f"<b>Figure: {html.escape(fig.name)}.</b> {_inline(fig.caption)}"
    if fig.png is None or not fig.png.exists():
        return f"<p>{cap}</p><p><em>Not drawn: {_inline('; '.join(fig.missing))}.</em></p>"
    data = base64.b64encode(fig.png.read_bytes()).decode("ascii")
    lacks = (f"<br><em>Lacks: {_inline('; '.join(fig.missing))}.</em>" if fig.missing
             else "")
    return (f'<figure id="fig-{html.escape(fig.name)}"><img alt="{html.escape(fig.name)}" '
            f'src="data:image/png;base64,{data}"><figcaption>{cap}{lacks}</figcaption>'
            "</figure>")


def table(t: Table) -> str:
    """A sortable table; numeric cells carry their unrounded value in ``data-v``."""
    files = " · ".join(f'<a href="tables/{html.escape(t.name)}.{e}">{e}</a>'
                       for e in ("md", "csv", "tex"))
    head = "".join(f'<th title="click to sort">{html.escape(c)}</th>' for c in t.columns)
    rows = []
    texts = t.text_rows()
    for raw, text in zip(t.rows, texts, strict=True):
        cells = []
        for v, s in zip(raw, text, strict=True):
            if _is_number(v):
                cells.append(f'<td class="num" data-v="{float(v)!r}">{html.escape(s)}</td>')
            else:
                cells.append(f"<td>{html.escape(s)}</td>")
        rows.append("<tr>" + "".join(cells) + "</tr>")
    shown = "" if t.inline else (
        f'<p class="note">{len(t.rows):,} rows (all of them here; report.md links them).</p>')
    note = f'<p class="note">{_inline(t.note)}</p>' if t.note else ""
    return (f'<div class="wrap"><table class="sortable" id="tab-{html.escape(t.name)}">'
            f'<caption>{html.escape(t.title)} <span class="files">({files})</span></caption>'
            f"<thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table></div>"
            f"{shown}{note}")


def _is_number(v: object) -> bool:
    return (isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
            and math.isfinite(float(v)))


# ------------------------------------------------------------------ the Markdown subset

_CODE = re.compile(r"`([^`]+)`")
_LINK = re.compile(r"\[([^\]]+)\]\(([^)\s]+)\)")
_BOLD = re.compile(r"\*\*(.+?)\*\*")
_EM = re.compile(r"(?<![\w*])\*(?!\s)(.+?)(?<!\s)\*(?![\w*])")


def _inline(text: str) -> str:
    """Escape, then code, links, bold and italic (code spans are not formatted further)."""
    codes: list[str] = []

    def keep(m: re.Match) -> str:
        codes.append(f"<code>{m.group(1)}</code>")
        return f"\x00{len(codes) - 1}\x00"

    s = _CODE.sub(keep, html.escape(text, quote=False))
    s = _LINK.sub(lambda m: f'<a href="{m.group(2)}">{m.group(1)}</a>', s)
    s = _BOLD.sub(r"<strong>\1</strong>", s)
    s = _EM.sub(r"<em>\1</em>", s)
    return re.sub("\x00(\\d+)\x00", lambda m: codes[int(m.group(1))], s)


def _cells(line: str) -> list[str]:
    line = line.strip().strip("|")
    return [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", line)]


def markdown(text: str) -> str:
    """The report's Markdown subset as HTML (pipe tables become sortable tables)."""
    out: list[str] = []
    blocks = re.split(r"\n\s*\n", text.strip())
    for block in blocks:
        lines = block.splitlines()
        if not lines:
            continue
        first = lines[0]
        if first.startswith("#"):
            level = min(6, len(first) - len(first.lstrip("#")))
            heading = first.lstrip("#").strip()
            out.append(f'<h{level} id="{_anchor(heading)}">{_inline(heading)}</h{level}>')
            if lines[1:]:
                out.append(markdown("\n".join(lines[1:])))
        elif first.startswith("|") and len(lines) > 1 and set(lines[1].strip()) <= set("|:- "):
            out.append(_pipe_table(lines))
        elif all(x.startswith(("- ", "* ")) or x.startswith("  ") for x in lines):
            items: list[str] = []
            for x in lines:
                if x.startswith(("- ", "* ")):
                    items.append(x[2:])
                else:
                    items[-1] += " " + x.strip()
            out.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in items) + "</ul>")
        else:
            out.append(f"<p>{_inline(' '.join(x.strip() for x in lines))}</p>")
    return "\n".join(out)


def _pipe_table(lines: Sequence[str]) -> str:
    head = "".join(f'<th title="click to sort">{_inline(c)}</th>' for c in _cells(lines[0]))
    rows = []
    for line in lines[2:]:
        if not line.startswith("|"):
            break
        rows.append("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in _cells(line))
                    + "</tr>")
    rest = [x for x in lines[2 + len(rows):]]
    tail = markdown("\n".join(rest)) if rest else ""
    return (f'<div class="wrap"><table class="sortable"><thead><tr>{head}</tr></thead>'
            f"<tbody>{''.join(rows)}</tbody></table></div>{tail}")


def _anchor(heading: str) -> str:
    return "".join(ch for ch in heading.lower().replace(" ", "-")
                   if ch.isalnum() or ch in "-_")
