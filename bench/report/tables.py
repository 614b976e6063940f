"""The Markdown table writer of the run and sweep reports, and the cells it takes."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Link:
    """A table cell that links to a file of the run folder (Markdown link, HTML anchor)."""

    text: str
    href: str


Cell = str | Link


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
