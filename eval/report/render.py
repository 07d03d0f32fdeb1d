"""The report's two renderings of its sections: one HTML page (the PNG figures linked relative to it, so
the folder can move as a whole) and one Markdown file; `write_report` writes both."""

from __future__ import annotations

import datetime as _dt
import html
import json
import os
import urllib.parse
from pathlib import Path

from eval import tables
from eval.report.document import ReportContext, RowTable, Section, Table, save_text


def _md_table_to_html(md: str) -> str:
    """A Markdown table (``| a | b |`` lines) as an HTML table; ``<br>`` inside a cell is kept as a line
    break, everything else escaped. Text that is no table is shown preformatted."""
    lines = [ln for ln in md.strip().splitlines() if ln.strip().startswith("|")]
    if len(lines) < 2:
        return f"<pre>{html.escape(md)}</pre>"

    def cells(ln: str) -> list[str]:
        return [c.strip() for c in ln.strip().strip("|").split("|")]

    head = cells(lines[0])
    out = [
        "<table><thead><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr></thead><tbody>"
    ]
    for ln in lines[2:]:
        tds = "".join(f"<td>{'<br>'.join(html.escape(p) for p in c.split('<br>'))}</td>" for c in cells(ln))
        out.append(f"<tr>{tds}</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def _table_html(t: Table | RowTable) -> str:
    if isinstance(t, RowTable):
        return _md_table_to_html(tables.rows_markdown(t.rows)) if t.rows else "<p><em>(empty)</em></p>"
    return t.html if t.html is not None else _md_table_to_html(t.markdown)


def _table_markdown(t: Table | RowTable) -> str:
    return tables.rows_markdown(t.rows) if isinstance(t, RowTable) else t.markdown


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1400px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.45}
h1{font-size:1.6em}h2{font-size:1.25em;border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em}th,td{border:1px solid #ccc;padding:.3em .6em;
text-align:center}tbody tr:nth-child(odd){background:#f4f4f4}td:first-child,th:first-child{text-align:left}
img{max-width:100%;border:1px solid #eee;margin:.5em 0}pre{background:#f6f6f6;padding:1em;overflow:auto;
font-size:.8em}.note{color:#555}.files{font-size:.85em;color:#666}
"""


def render_html(ctx: ReportContext, sections: list[Section]) -> str:
    """The report page: a header naming the run, each section (figures, text, tables, its files), then the
    run's run.json and the fully trained network's metrics."""
    run, out, pretrained = ctx.run, ctx.out, ctx.pretrained
    title = f"frustal report: {run.path.name}"
    parts = [
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
    ]
    gen = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    parts.append(
        f"<p class='note'>Run folder <code>{html.escape(str(run.path))}</code>, setting "
        f"<b>{html.escape(run.setting)}</b>, profile <b>{html.escape(str(run.info.get('profile', '?')))}"
        f"</b>; generated {gen}.</p>"
    )
    if pretrained is not None:
        parts.append(
            f"<p class='note'>Second setting from <code>{html.escape(str(pretrained.path))}</code>.</p>"
        )
    for n in run.notes:
        parts.append(f"<p class='note'>Note: {html.escape(n)}</p>")
    for sec in sections:
        parts.append(f"<h2>{html.escape(sec.title)}</h2>")
        for img in sec.images:
            src = urllib.parse.quote(Path(os.path.relpath(img, out)).as_posix())
            parts.append(f"<img alt='{html.escape(img.name)}' src='{html.escape(src)}'>")
        for t in sec.text:
            parts.append(f"<p class='note'>{html.escape(t)}</p>")
        for table in sec.tables:
            parts.append(f"<h3>{html.escape(table.caption)}</h3>" + _table_html(table))
        if sec.files or sec.images:
            names = ", ".join(html.escape(str(p.relative_to(out))) for p in sec.images + sec.files)
            parts.append(f"<p class='files'>Files: {names}</p>")
    parts.append(
        "<h2>Run configuration (run.json)</h2><pre>"
        + html.escape(json.dumps(run.info, indent=2, sort_keys=True), quote=False)
        + "</pre>"
    )
    if run.full_metrics is not None:
        parts.append(
            "<h3>Fully trained network (full/metrics.json)</h3><pre>"
            + html.escape(json.dumps(run.full_metrics, indent=2), quote=False)
            + "</pre>"
        )
    parts.append("</body></html>")
    return "\n".join(parts)


def render_markdown(ctx: ReportContext, sections: list[Section]) -> str:
    """The same sections as Markdown (figures as image links relative to the report folder)."""
    run, out = ctx.run, ctx.out
    lines = [f"# frustal report: {run.path.name}", "", f"Setting: {run.setting}", ""]
    for n in run.notes:
        lines += [f"> Note: {n}", ""]
    for sec in sections:
        lines += [f"## {sec.title}", ""]
        for img in sec.images:
            lines += [f"![{img.stem}]({img.relative_to(out)})", ""]
        lines += [t + "\n" for t in sec.text]
        for table in sec.tables:
            lines += [f"**{table.caption}**", "", _table_markdown(table)]
    return "\n".join(lines)


def write_report(ctx: ReportContext, sections: list[Section]) -> Path:
    """Write ``report.md`` and ``report.html`` into the report folder; return the page's path."""
    save_text(ctx.out / "report.md", render_markdown(ctx, sections))
    return save_text(ctx.out / "report.html", render_html(ctx, sections))
