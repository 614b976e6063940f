"""The report of a run of one third-party plugin: no paper table full of "not selected"."""

from __future__ import annotations

import html
from pathlib import Path

import pytest

from repbench.bench.report import run_report as report
from repbench.bench.results import RunFolder

LEFT_OUT = "The paper's table is left out: this run selected none of its plugins ("


def _run(tmp_path: Path, names: list[str]) -> RunFolder:
    """A run folder written by hand: one ok row of 2 MB built in 3 s per plugin in `names`."""
    folder = RunFolder(tmp_path / "run")
    folder.create()
    folder.write_run_info(
        {
            "profile": "quick",
            "plugins": [{"name": n} for n in names],
            "baselines": {"background": 9.1},
            "captures": {"path": "caps", "views": 4, "image_size": [8, 8], "test": []},
            "render_views": [],
        }
    )
    folder.write_environment({"cpu": "test CPU", "usable_cpus": 2, "gpus": [], "git": {"commit": "abc"}})
    for n in names:
        row = {"name": n, "status": "ok", "error": None, "size_bytes": 2_000_000, "build_s": 3.0}
        folder.write_result(row | {"chamfer_l1": 0.003})
    return folder


def test_a_third_party_only_run_leaves_the_paper_section_out_with_one_line(tmp_path: Path) -> None:
    folder = _run(tmp_path, ["convex_hull"])
    md = report.render_markdown(folder, {})
    page = html.unescape(report.render_html(folder, {}))
    for text in (md, page):
        assert LEFT_OUT in text
        assert "beside ours" not in text  # no heading, table or ratios of the paper
        assert "not selected" not in text and "not measured" not in text
        assert "recomputed from our numbers" not in text
    assert "convex_hull" in md  # the results table is still there
    assert md.count(LEFT_OUT) == 1 and '<p id="paper-left-out">' in page


@pytest.mark.parametrize("names", [["convex_hull", "point_cloud"], ["tiny_nerf"]])
def test_one_paper_plugin_selected_keeps_the_paper_section(tmp_path: Path, names: list[str]) -> None:
    md = report.render_markdown(_run(tmp_path, names), {})
    assert "## The paper's table beside ours" in md
    assert LEFT_OUT not in md


def test_a_run_that_records_no_selection_keeps_the_paper_section() -> None:
    assert report.paper_left_out(None) is None
    assert report.paper_left_out(set()) is not None
    assert report.paper_left_out({"convex_hull", "tiny_nerf"}) is None
