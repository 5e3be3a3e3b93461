"""``index.html``: the report as one self-contained page.

The figures are embedded as base64 ``data:`` URIs, the markdown tables the report wrote
(``spearman.md``, ``summary.md``) become HTML tables, the CSV files are embedded downloads,
and every trial run the report read is listed with a link into the MLflow UI
(``{ui_base}/#/experiments/{experiment_id}/runs/{run_id}``). All text is HTML-escaped; the
page loads nothing from anywhere, so it can be mailed, archived or opened from an artifact
store as it is.
"""

from __future__ import annotations

import base64
import html
import math
import re
from collections.abc import Collection, Sequence
from pathlib import Path

from cast_rllib.report.data import RunData
from cast_rllib.report.summaries import final_return

DEFAULT_UI_BASE = "http://127.0.0.1:5000"
INDEX = "index.html"

_STYLE = """
body { font-family: sans-serif; margin: 2em; color: #222; max-width: 80em; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: left; }
th { background: #eee; }
figure { margin: 1em 0; }
img { max-width: 100%; border: 1px solid #ddd; }
code { background: #f3f3f3; padding: 0 0.2em; }
.note { background: #fff4d6; border-left: 4px solid #e0a800; padding: 0.5em 0.8em; }
"""


def run_url(ui_base: str, experiment_id: str, run_id: str) -> str:
    """The MLflow UI's page of one run."""
    return f"{ui_base.rstrip('/')}/#/experiments/{experiment_id}/runs/{run_id}"


def _inline(text: str) -> str:
    """Escape ``text``, then render markdown's ``**bold**`` and ```code``` spans."""
    out = html.escape(text)
    out = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", out)
    return re.sub(r"`([^`]+)`", r"<code>\1</code>", out)


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """An HTML table; cells are markdown-inline text (escaped, bold and code rendered)."""
    head = "".join(f"<th>{_inline(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in row) + "</tr>"
                   for row in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def markdown_to_html(text: str, level_offset: int = 1) -> str:
    """The markdown the report writes: ``#`` headings, paragraphs and pipe tables (headings
    shifted down by ``level_offset`` so that the page keeps one ``<h1>``)."""
    parts: list[str] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if not line.strip():
            i += 1
        elif line.startswith("#"):
            hashes = len(line) - len(line.lstrip("#"))
            level = min(6, hashes + level_offset)
            parts.append(f"<h{level}>{_inline(line[hashes:].strip())}</h{level}>")
            i += 1
        elif line.lstrip().startswith("|"):
            block = []
            while i < len(lines) and lines[i].lstrip().startswith("|"):
                block.append(_cells(lines[i]))
                i += 1
            rows = [r for r in block[1:] if not all(set(c) <= set("-:") for c in r)]
            parts.append(_table(block[0], rows))
        else:
            para = [line.strip()]
            i += 1
            while i < len(lines) and lines[i].strip() and not lines[i].lstrip().startswith(
                    ("#", "|")):
                para.append(lines[i].strip())
                i += 1
            parts.append(f"<p>{_inline(' '.join(para))}</p>")
    return "\n".join(parts)


def _data_uri(path: Path, mime: str) -> str:
    return f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode('ascii')}"


def _figures(out: Path, files: Sequence[str]) -> str:
    parts = []
    for name in files:
        if name.endswith(".png"):
            alt = html.escape(name, quote=True)
            parts.append(f'<figure><img src="{_data_uri(out / name, "image/png")}" alt="{alt}">'
                         f"<figcaption>{html.escape(name)}</figcaption></figure>")
    return "\n".join(parts)


def _downloads(out: Path, files: Sequence[str]) -> str:
    links = [f'<a download="{html.escape(name, quote=True)}" '
             f'href="{_data_uri(out / name, "text/csv")}">{html.escape(name)}</a>'
             for name in files if name.endswith(".csv")]
    return f"<p>Download: {', '.join(links)}</p>" if links else ""


def _runs_table(runs: Sequence[RunData], used: Collection[str], experiment_id: str,
                ui_base: str) -> str:
    header = ["MLflow run", "method", "N", "variant", "seed", "sign", "status",
              "final eval return", "in figures and tables"]
    order = sorted(runs, key=lambda r: (r.method, r.n_predators, r.variant, r.seed, r.sign,
                                        r.start_time))
    rows = []
    for run in order:
        final = final_return(run)
        cells = [run.method, str(run.n_predators), run.variant, str(run.seed), f"{run.sign:+d}",
                 run.status, f"{final:.1f}" if math.isfinite(final) else "—",
                 "yes" if run.run_id in used else "no"]
        url = html.escape(run_url(ui_base, experiment_id, run.run_id), quote=True)
        link = f'<a class="run" href="{url}">{html.escape(run.run_id)}</a>'
        rows.append(f"<tr><td>{link}</td>" + "".join(f"<td>{html.escape(c)}</td>"
                                                    for c in cells) + "</tr>")
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    return (f'<table id="runs"><thead><tr>{head}</tr></thead><tbody>{"".join(rows)}'
            "</tbody></table>")


def _note(note: str) -> str:
    return f'<p id="note" class="note"><strong>{html.escape(note)}</strong></p>\n' if note else ""


def _holder(ui_base: str, experiment_id: str, run_id: str | None) -> str:
    """The link to the sweep's parent run, which holds the trial runs and this report."""
    if run_id is None:
        return ""
    url = html.escape(run_url(ui_base, experiment_id, run_id), quote=True)
    return (f'; the sweep\'s parent run, which holds the trial runs and this report: '
            f'<a id="parent-run" href="{url}">{html.escape(run_id)}</a>')


def write_index(out: str | Path, experiment: str, experiment_id: str, files: Sequence[str],
                runs: Sequence[RunData], used: Collection[str],
                ui_base: str = DEFAULT_UI_BASE, holder_run_id: str | None = None,
                note: str = "") -> str:
    """Write ``out/index.html`` from the report's ``files`` (already in ``out``) and the
    trial ``runs`` it read (``used``: the run ids behind its figures and tables), linking the
    run that holds the report (``holder_run_id``: the sweep's parent run) and showing
    ``note`` (e.g. that the runs are too short to rank the methods) first; returns the file's
    name."""
    out = Path(out)
    title = html.escape(f"{experiment}: report")
    experiment_url = html.escape(f"{ui_base.rstrip('/')}/#/experiments/{experiment_id}",
                                 quote=True)
    tables = "\n".join(markdown_to_html((out / name).read_text(), level_offset=2)
                       for name in files if name.endswith(".md"))
    experiment_link = f'<a id="experiment" href="{experiment_url}">{html.escape(experiment)}</a>'
    page = f"""<!DOCTYPE html>
<html lang="en">
<head><meta charset="utf-8"><title>{title}</title><style>{_STYLE}</style></head>
<body>
<h1>{title}</h1>
{_note(note)}<p>MLflow experiment {experiment_link}
(id {html.escape(experiment_id)}){_holder(ui_base, experiment_id, holder_run_id)}.</p>
<h2>Figures</h2>
{_figures(out, files)}
<h2>Tables</h2>
{tables}
{_downloads(out, files)}
<h2>Runs</h2>
<p>Every trial run of the experiment that the report read; the links open the MLflow UI at
{html.escape(ui_base)}.</p>
{_runs_table(runs, used, experiment_id, ui_base)}
</body>
</html>
"""
    (out / INDEX).write_text(page, encoding="utf-8")
    return INDEX
