"""The report as one self-contained HTML page (figures as PNG data URIs, no JS)."""

from __future__ import annotations

import base64
import html

import numpy as np
import pandas as pd

from .. import __version__
from .results import Report, Section

__all__ = ["report_html"]

_CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.4}
h1{font-size:1.6em;margin-bottom:.2em}
h2{border-bottom:2px solid #ddd;padding-bottom:.2em;margin-top:2em}
h3{font-size:1em;margin:1.2em 0 .4em}
table{border-collapse:collapse;font-size:.85em;margin:.4em 0 1em}
th,td{border:1px solid #ccc;padding:.2em .6em;text-align:left;vertical-align:top}
th{background:#f3f3f3}td.num{text-align:right;font-variant-numeric:tabular-nums}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #eee}
figcaption{font-size:.85em;color:#555}
.absent{color:#8a4b00;background:#fff4e5;border-left:4px solid #f0a030;padding:.3em .6em}
.status-present{color:#1a7f37}.status-absent{color:#8a4b00}.status-partial{color:#7a6a00}
nav ul{columns:2}code{background:#f3f3f3;padding:0 .2em}
"""


def _table_html(df: pd.DataFrame) -> str:
    out = ["<table><thead><tr>"]
    out += [f"<th>{html.escape(str(c))}</th>" for c in df.columns]
    out.append("</tr></thead><tbody>")
    for row in df.itertuples(index=False):
        out.append("<tr>")
        for v in row:
            cls = ' class="num"' if isinstance(v, (int, float, np.integer, np.floating)) else ""
            out.append(f"<td{cls}>{html.escape(str(v))}</td>")
        out.append("</tr>")
    out.append("</tbody></table>")
    return "".join(out)


def _inline_code(text: str) -> str:
    """Escape ``text``; spans between backticks become <code>."""
    parts = str(text).split("`")
    return "".join(
        f"<code>{html.escape(p)}</code>" if i % 2 else html.escape(p) for i, p in enumerate(parts)
    )


def _status(s: Section) -> str:
    return "present" if s.present and not s.absent else ("partial" if s.present else "absent")


def report_html(report: Report) -> str:
    """The report as one self-contained HTML page (figures as PNG data URIs, no JS).

    Parameters
    ----------
    report : Report

    Returns
    -------
    str
        HTML5 text; every section is a ``<section id="...">`` with an id of
        :data:`SECTION_IDS`; images only as ``data:image/png;base64,`` sources.
    """
    d = report.process_dir
    out = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>airwayimg report: {html.escape(d.name or str(d))}</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>airwayimg report: {html.escape(d.name or str(d))}</h1>",
        (
            f"<p>Built by airwayimg {html.escape(__version__)} from the files of the folder "
            f"<code>{html.escape(str(d))}</code>. Coordinates in um: x = column x dx, "
            "y = row x dy, z = slice x dz (the centre of the first voxel is the origin).</p>"
        ),
        "<nav><ul>",
    ]
    for s in report.sections:
        st = _status(s)
        out.append(
            f'<li><a href="#{s.id}">{html.escape(s.title)}</a> '
            f'<span class="status-{st}">({st})</span></li>'
        )
    out.append("</ul></nav>")
    for s in report.sections:
        out.append(f'<section id="{s.id}"><h2>{html.escape(s.title)}</h2>')
        for msg in s.absent:
            out.append(f'<p class="absent">{_inline_code(msg)}</p>')
        for note in s.notes:
            out.append(f"<p>{_inline_code(note)}</p>")
        for title, df in s.tables:
            out.append(f"<h3>{html.escape(title)}</h3>")
            out.append(_table_html(df))
        for f in s.figures:
            b64 = base64.b64encode(f.png).decode("ascii")
            out.append(
                f'<figure><img alt="{html.escape(f.name)}" '
                f'src="data:image/png;base64,{b64}">'
                f"<figcaption>{html.escape(f.caption)} "
                f"(<code>{html.escape(f.name)}</code>)</figcaption></figure>"
            )
        out.append("</section>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"
