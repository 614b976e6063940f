"""The Markdown and HTML table writers of the reports, and the cells they take."""

from __future__ import annotations

import html
from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Link:
    """A table cell that links to a file of the run folder (Markdown link, HTML anchor)."""

    text: str
    href: str


Cell = str | Link

# the style every report page starts from (tables, images); a page adds its own classes
PAGE_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,sans-serif;margin:2em auto;max-width:1200px;color:#222;padding:0 1em}
table{border-collapse:collapse;margin:.5em 0 1.5em;font-size:.9em}
th,td{border:1px solid #ccc;padding:.3em .6em;text-align:right}
th{background:#f0f0f0} td{white-space:nowrap} td:first-child,th:first-child{text-align:left}
img{max-width:100%;border:1px solid #eee}
"""


def markdown_cell(cell: Cell) -> str:
    """One cell as Markdown: pipes escaped, line breaks folded, a `Link` as [text](href)."""
    if isinstance(cell, Link):
        text = f"[{cell.text}]({cell.href.replace(' ', '%20')})"
    else:
        text = str(cell).replace("\n", " ")
    return text.replace("|", "\\|")


def markdown_table(header: Sequence[Cell], body: Sequence[Sequence[Cell]]) -> str:
    """A GitHub-flavoured Markdown table, without a final newline."""

    def line(cells: Sequence[Cell]) -> str:
        return "| " + " | ".join(markdown_cell(c) for c in cells) + " |"

    return "\n".join([line(header), "|" + "---|" * len(header), *(line(r) for r in body)])


def html_cell(cell: Cell) -> str:
    """One cell as escaped HTML, a `Link` as an anchor."""
    if isinstance(cell, Link):
        return f'<a href="{html.escape(cell.href)}">{html.escape(cell.text)}</a>'
    return html.escape(cell)


def html_table(header: Sequence[Cell], body: Sequence[Sequence[Cell]]) -> str:
    """An HTML table (thead and tbody), every cell escaped."""
    head = "".join(f"<th>{html_cell(h)}</th>" for h in header)
    rows = "".join("<tr>" + "".join(f"<td>{html_cell(c)}</td>" for c in r) + "</tr>" for r in body)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>"
