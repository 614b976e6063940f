"""Every relative link in README.md and docs/*.md leads somewhere: the file (or folder) exists
in the repository, and a `#anchor` names a heading of the Markdown page it points to."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
# [text](target) and ![alt](target); a target has no spaces (an optional "title" follows one)
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^```.*?^```", re.S | re.M)
EXTERNAL = ("http://", "https://", "mailto:")


def anchors(page: Path) -> set[str]:
    """GitHub's anchors of a page's headings: lower case, punctuation dropped, spaces as '-'."""
    out = set()
    for line in FENCE.sub("", page.read_text(encoding="utf-8")).splitlines():
        m = re.match(r"#{1,6}\s+(.*)", line)
        if m:
            text = re.sub(r"[^\w\- ]", "", m[1].strip().lower())
            out.add(text.replace(" ", "-"))
    return out


def links(page: Path) -> list[str]:
    return LINK.findall(FENCE.sub("", page.read_text(encoding="utf-8")))


def broken(page: Path, root: Path = ROOT) -> list[str]:
    """The relative links of `page` that lead nowhere (or out of `root`), with the reason."""
    out = []
    for target in links(page):
        if target.startswith(EXTERNAL):
            continue
        path_part, _, anchor = target.partition("#")
        dest = (page.parent / path_part).resolve() if path_part else page
        if not dest.exists():
            out.append(f"{target}: no such file")
        elif not dest.is_relative_to(root):
            out.append(f"{target}: outside the repository")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            out.append(f"{target}: no heading #{anchor} in {dest.relative_to(root)}")
    return out


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_every_relative_link_resolves(page: Path) -> None:
    assert links(page), f"{page.name} has no links"  # the pattern still finds links
    assert broken(page) == []


def test_a_broken_link_and_a_wrong_anchor_are_found(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    (tmp_path / "there.md").write_text("# There\n## The paper's grid\n")
    page.write_text(
        "[ok](there.md#the-papers-grid) [img](there.md) [web](https://example.org/x)\n"
        "[gone](nowhere.md) [anchor](there.md#no-such-heading) [self](#here)\n"
        "```\n[in code](ignored.md)\n```\n# Here\n"
    )
    assert broken(page, tmp_path) == [
        "nowhere.md: no such file",
        "there.md#no-such-heading: no heading #no-such-heading in there.md",
    ]
    (tmp_path / "inner").mkdir()
    (tmp_path / "inner" / "p.md").write_text("[up](../there.md)")
    assert broken(tmp_path / "inner" / "p.md", tmp_path / "inner") == ["../there.md: outside the repository"]


def test_every_docs_page_is_reachable_from_the_readme() -> None:
    """A page no link leads to is lost to a reader starting at the front door."""
    seen, todo = {ROOT / "README.md"}, [ROOT / "README.md"]
    while todo:
        page = todo.pop()
        for target in links(page):
            path_part = target.partition("#")[0]
            if not path_part or target.startswith(EXTERNAL):
                continue
            dest = (page.parent / path_part).resolve()
            if dest.suffix == ".md" and dest.is_file() and dest not in seen:
                seen.add(dest)
                todo.append(dest)
    lost = [str(p.relative_to(ROOT)) for p in PAGES if p not in seen]
    assert lost == []
