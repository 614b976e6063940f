"""The report: tables, the paper's ratios recomputed, figures, and a self-contained HTML page."""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image

from repbench.bench.report import paper
from repbench.bench.report import run_report as report
from repbench.bench.results import RunFolder, decode_row, encode_row, upgrade_row
from repbench.core.analytic import analytic_captures

MB = 1_000_000


def _row(name: str, size_mb: float, build_s: float, **extra: object) -> dict[str, object]:
    row: dict[str, object] = {
        "name": name,
        "status": "ok",
        "error": None,
        "size_bytes": int(size_mb * MB),
        "build_s": build_s,
        "cpu_s": build_s,
        "peak_rss_bytes": 200 * MB,
    }
    row.update(extra)
    return row


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    """A run folder written by hand: the paper's own numbers, so the ratios are the paper's."""
    folder = RunFolder(tmp_path / "run")
    folder.create()
    views = [3, 7]
    folder.write_run_info(
        {
            "profile": "quick",
            "plugins": [
                {"name": n} for n in ("poisson_mesh", "point_cloud", "voxel_carving", "tiny_nerf", "octree")
            ],
            "baselines": {"background": 9.1, "mean": 10.2},
            "captures": {
                "path": "caps",
                "views": 10,
                "image_size": [16, 16],
                "test": views,
                "metadata": {"object": "analytic:sphere"},
            },
            "render_views": views,
        }
    )
    folder.write_environment({"cpu": "test CPU", "usable_cpus": 2, "gpus": [], "git": {"commit": "abc"}})
    rows = [
        _row("poisson_mesh", 4.5, 28800.0, chamfer_l1=0.002, fscore=0.9),
        _row("point_cloud", 12.0, 2.0, chamfer_l1=0.001, fscore=0.95),
        _row("voxel_carving", 21.2, 166.0, psnr=20.0, chamfer_l1=0.004),
        _row("tiny_nerf", 1.5, 1008.0, psnr=math.inf, ssim=1.0),
        {"name": "octree", "status": "failed", "error": "timeout: killed after 5 s (during build)"},
    ]
    rng = np.random.default_rng(0)
    for name in ("ground_truth", "voxel_carving", "tiny_nerf"):
        for v in views:
            p = folder.render_path(name, v)
            p.parent.mkdir(parents=True, exist_ok=True)
            Image.fromarray(rng.integers(0, 255, (16, 16, 3), dtype=np.uint8)).save(p)
    for r in rows:
        folder.write_result(r)
    return folder.root


def test_infinite_values_are_null_in_json_and_inf_in_tables(run_dir: Path) -> None:
    doc = json.loads((run_dir / "results" / "tiny_nerf.json").read_text())
    assert doc["psnr"] is None and doc["infinite"] == ["psnr"]
    assert decode_row(doc)["psnr"] == math.inf
    assert decode_row(encode_row({"a": 1.0}))["a"] == 1.0
    assert ",inf," in (run_dir / "results.csv").read_text().splitlines()[4]
    assert "| inf |" in report.render_markdown(RunFolder(run_dir), {})


def test_the_papers_ratios_are_recomputed_from_our_numbers(run_dir: Path) -> None:
    claims = {c["claim"]: c for c in report.paper_claims(RunFolder(run_dir).read_rows())}
    assert claims["less memory"]["paper"] == pytest.approx(3.0)
    assert claims["less memory"]["ours"] == pytest.approx(3.0)
    assert claims["more time"]["paper"] == pytest.approx(1008 / 166)
    assert claims["more time"]["paper_alt"] == pytest.approx(1808.33 / 166)
    assert claims["more time"]["ours"] == pytest.approx(1008 / 166)
    _, body = report.paper_comparison(RunFolder(run_dir).read_rows())
    assert body[0] == ["mesh", "poisson_mesh", "4.5", "4.500", "1x", "28800", "28800.00", "1x"]


def test_a_missing_plugin_leaves_its_ratio_unmeasured() -> None:
    claims = report.paper_claims([_row("tiny_nerf", 1.5, 1.0)])
    assert [c["ours"] for c in claims] == [None, None]


def test_pareto_front() -> None:
    # (size, quality): the second is bigger and worse, so only it is dominated
    assert report.pareto_front([(1, 20), (2, 10), (3, 30)]) == [0, 2]
    assert report.pareto_front([(1, 5.0), (2, 1.0)], higher_better=False) == [0, 1]


def test_report_has_tables_figures_and_is_self_contained(run_dir: Path) -> None:
    paths = report.write_report(run_dir)
    assert {"figure_size", "figure_build_time", "figure_pareto", "figure_views"} <= set(paths)
    md = paths["markdown"].read_text()
    assert "| octree | FAILED |" in md and "timeout: killed after 5 s" in md
    assert "less memory: paper 3.00x; ours 3.00x" in md
    assert "![views](figures/views.png)" in md
    page = paths["html"].read_text()
    assert page.count('src="data:image/png;base64,') == 4
    # no link to the network or outside the run folder: the page stands alone (maps are relative)
    assert not re.search(r'src="(?!data:)', page)
    assert not re.search(r'href="(?!maps/)', page)
    for p in paths.values():
        if p.suffix == ".png":
            with Image.open(p) as im:
                assert im.size[0] > 100 and im.size[1] > 100


@pytest.mark.skipif(
    shutil.which("chromium") is None, reason="chromium is not installed (apt-get install chromium)"
)
def test_html_renders_in_a_headless_browser(run_dir: Path, tmp_path: Path) -> None:
    paths = report.write_report(run_dir)
    shot = tmp_path / "shot.png"
    cmd = [
        "chromium",
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        f"--user-data-dir={tmp_path / 'prof'}",
        "--window-size=1200,2400",
        f"--screenshot={shot}",
        paths["html"].as_uri(),
    ]
    subprocess.run(cmd, capture_output=True, timeout=60, check=False)
    assert shot.is_file(), "chromium wrote no screenshot"
    with Image.open(shot) as im:
        arr = np.asarray(im.convert("RGB"))
    # a blank page is one colour; the report has text, tables and figures
    assert arr.shape[:2] == (2400, 1200)
    assert len(np.unique(arr.reshape(-1, 3), axis=0)) > 50


# ----------------------------------------------------------------------------- issue 9 and 10
def _paper_info(**change: object) -> dict[str, object]:
    """run_info of a run on the paper's protocol; `change` overrides top-level keys."""
    info: dict[str, object] = {
        "profile": "paper",
        "plugins": [{"name": p.plugin} for p in paper.PAPER_ROWS],
        "captures": {
            "views": 106,
            "image_size": [100, 100],
            "metadata": {"object": "r2d2.urdf", "options": {"fov_deg": 17.7, "views": 106}},
        },
    }
    info.update(change)
    return info


def test_the_paper_protocol_has_no_caveat() -> None:
    assert report.paper_caveats(_paper_info()) == []


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"profile": "smoke"}, "the smoke profile, not the paper's settings"),
        (
            {
                "captures": {
                    "views": 106,
                    "image_size": [100, 100],
                    "metadata": {"object": "duck_vhacd.urdf", "options": {"a": 1}},
                }
            },
            "object duck_vhacd.urdf, not r2d2.urdf",
        ),
        (
            {
                "captures": {
                    "views": 48,
                    "image_size": [100, 100],
                    "metadata": {"object": "r2d2.urdf", "options": {"a": 1}},
                }
            },
            "48 views, not 106",
        ),
        (
            {
                "captures": {
                    "views": 106,
                    "image_size": [96, 96],
                    "metadata": {"object": "r2d2.urdf", "options": {"a": 1}},
                }
            },
            "96x96 px images, not 100x100",
        ),
        (
            {
                "captures": {
                    "views": 106,
                    "image_size": [100, 100],
                    "metadata": {"object": "r2d2.urdf", "options": {"path": "orbit"}},
                }
            },
            "camera path orbit, not the paper's hemisphere",
        ),
        (
            {"captures": {"views": 106, "image_size": [100, 100], "metadata": {"object": "r2d2.urdf"}}},
            "camera poses of unknown origin",
        ),
        (
            {
                "captures": {
                    "views": 106,
                    "image_size": [100, 100],
                    "metadata": {"object": "r2d2.urdf", "options": {"fov_deg": 40.0}},
                }
            },
            "field of view 40 degrees, not 17.7",
        ),
    ],
)
def test_each_departure_from_the_protocol_is_a_caveat(change: dict[str, object], reason: str) -> None:
    caveats = report.paper_caveats(_paper_info(**change))
    assert len(caveats) == 1 and caveats[0].startswith(reason), caveats


def test_a_non_paper_run_labels_the_paper_table_and_conclusion(run_dir: Path) -> None:
    md = report.render_markdown(RunFolder(run_dir), {})
    assert "## The paper's table beside ours (not comparable)" in md
    assert "**Not comparable with the paper: this run differs from its protocol (the quick profile" in md
    assert "object analytic:sphere, not r2d2.urdf" in md and "10 views, not 106" in md
    assert "recomputed from our numbers (not comparable with the paper: see above):" in md
    page = report.render_html(RunFolder(run_dir), {})
    assert 'id="caveat"' in page and "(not comparable)</h2>" in page


def test_a_non_square_capture_is_written_width_by_height(run_dir: Path) -> None:
    # a `--size 24x16` capture: 16 rows of 24 pixels, so image_size is (16, 24)
    caps = analytic_captures("sphere", size=0.5, views=4, width=24, height=16)
    assert caps.image_size == (16, 24)
    folder = RunFolder(run_dir)
    info = folder.read_run_info()
    info["captures"] = {**info["captures"], "views": 4, "image_size": list(caps.image_size)}
    folder.write_run_info(info)
    md = report.render_markdown(folder, {})
    assert "4 views of 24x16," in md and "16x24" not in md
    assert "24x16 px images, not 100x100" in md
    assert paper.image_size_text([]) == "unknown"


def test_a_paper_protocol_run_has_no_caveat_in_the_report(run_dir: Path) -> None:
    folder = RunFolder(run_dir)
    folder.write_run_info({**folder.read_run_info(), **_paper_info()})
    md = report.render_markdown(folder, {})
    assert "## The paper's table beside ours\n" in md and "not comparable" not in md.lower()
    assert 'id="caveat"' not in report.render_html(folder, {})


def test_a_plugin_left_out_is_not_selected_and_a_failed_one_not_measured() -> None:
    rows = [_row("tiny_nerf", 1.5, 1008.0), {"name": "voxel_carving", "status": "failed", "error": "x"}]
    selected = report.selected_plugins({"plugins": [{"name": "tiny_nerf"}, {"name": "voxel_carving"}]}, rows)
    assert selected == {"tiny_nerf", "voxel_carving"}
    claims = {c["claim"]: c for c in report.paper_claims(rows, selected)}
    assert claims["less memory"]["missing"] == "not selected (poisson_mesh)"
    assert claims["more time"]["missing"] == report.NOT_MEASURED  # voxel_carving was selected, failed
    _, body = report.paper_comparison(rows, selected)
    by_plugin = {b[1]: b for b in body}
    assert by_plugin["poisson_mesh"][3] == "not selected" and by_plugin["point_cloud"][6] == "not selected"
    assert by_plugin["voxel_carving"][3] == report.NOT_MEASURED
    assert by_plugin["tiny_nerf"][3] == "1.500"
    lines = report.claims_lines(list(claims.values()))
    assert lines[0].endswith("ours not selected (poisson_mesh)")
    # an older run.json without the list: every plugin counts as selected
    assert report.selected_plugins({}, rows) is None
    assert report.paper_claims(rows, None)[0]["missing"] == report.NOT_MEASURED


def test_not_selected_in_the_written_report(run_dir: Path) -> None:
    folder = RunFolder(run_dir)
    info = folder.read_run_info()
    info["plugins"] = [{"name": "tiny_nerf"}]
    folder.write_run_info(info)
    for name in ("poisson_mesh", "point_cloud", "voxel_carving", "octree"):
        folder.result_path(name).unlink()
    md = report.render_markdown(folder, {})
    assert "| mesh | poisson_mesh | 4.5 | not selected | - |" in md
    assert "less memory: paper 3.00x; ours not selected (poisson_mesh)" in md
    assert "not measured" not in md


def _rich_row() -> dict[str, object]:
    return _row(
        "voxel_carving",
        2.0,
        1.0,
        psnr=24.5,
        psnr_std=1.25,
        psnr_pooled=23.75,
        psnr_views=[22.0, 25.5, 26.0],
        psnr_object=18.5,
        psnr_object_pooled=18.0,
        chamfer_l1=0.004,
        fscore=0.91,
        precision=0.95,
        recall=0.875,
        geometry_reference="visible",
        chamfer_l1_whole=0.025,
        fscore_whole=0.5,
        baseline_rss_bytes=150 * MB,
        peak_rss_bytes=450 * MB,
        eval_s=0.5,
        rss_method="VmHWM after clear_refs",
        map_file="maps/voxel_carving.ply",
    )


def test_tables_show_mean_std_pooled_whole_geometry_memory_and_map_links() -> None:
    # an older row lacks the new fields; the reader upgrades it (`upgrade_row`)
    rows = [_rich_row(), upgrade_row(_row("old_row", 1.0, 1.0, psnr=20.0))]
    tables = {title: t for title, t, _ in report.result_tables(rows)}
    header, body = tables["Held-out views"]
    cells = dict(zip(header, body[0], strict=True))
    assert cells["PSNR dB (mean ± std)"] == "24.50 ± 1.25" and cells["PSNR pooled dB"] == "23.75"
    assert cells["PSNR obj pooled dB"] == "18.00"
    old = dict(zip(header, body[1], strict=True))
    # an older run's psnr was pooled: shown as pooled, not as a mean it never measured
    assert old["PSNR dB (mean ± std)"] == "-" and old["PSNR pooled dB"] == "20.00"
    header, body = tables["Geometry"]
    cells = dict(zip(header, body[0], strict=True))
    assert (cells["surface"], cells["Chamfer mm"], cells["Chamfer whole mm"]) == ("visible", "4.00", "25.00")
    assert (cells["F-score"], cells["F-score whole"], cells["recall"]) == ("0.910", "0.500", "0.875")
    assert dict(zip(header, body[1], strict=True))["surface"] == "-"
    header, body = tables["Cost"]
    cells = dict(zip(header, body[0], strict=True))
    assert (cells["peak RSS MB"], cells["over baseline MB"]) == ("450", "300")
    assert cells["map"] == report.Link("voxel_carving.ply", "maps/voxel_carving.ply")
    assert dict(zip(header, body[1], strict=True))["over baseline MB"] == "-"
    assert report.map_link({"map_file": "/elsewhere/x.ply"}) == "/elsewhere/x.ply"
    assert report.map_link({"map_file": "../x.ply"}) == "../x.ply"


def _psnr(row: dict[str, object]) -> tuple[object, object, object]:
    return row["psnr"], row["psnr_std"], row["psnr_pooled"]


def test_an_older_row_gets_its_mean_and_spread_from_psnr_views() -> None:
    old = upgrade_row(_row("old", 1.0, 1.0, psnr=21.0, psnr_views=[20.0, 22.0, 24.0]))
    assert _psnr(old) == (22.0, 2.0, 21.0)
    assert report._psnr_headline(old) == "22.00 ± 2.00"
    assert _psnr(upgrade_row(_row("one", 1.0, 1.0, psnr=20.0, psnr_views=[20.0]))) == (20.0, None, 20.0)
    perfect = upgrade_row(_row("perfect", 1.0, 1.0, psnr=math.inf, psnr_views=[math.inf, 30.0]))
    assert _psnr(perfect) == (None, None, math.inf)
    new = _row("new", 1.0, 1.0, psnr=22.0, psnr_std=0.5, psnr_pooled=21.5, psnr_views=[1.0, 2.0])
    assert upgrade_row(new) == new  # the harness's own fields win
    no_images = _row("points_only", 1.0, 1.0)
    assert upgrade_row(no_images) == no_images


def test_the_row_reader_upgrades_an_older_row_once(tmp_path: Path) -> None:
    folder = RunFolder(tmp_path / "run")
    folder.create()
    folder.write_result(_row("old", 1.0, 1.0, psnr=21.0, psnr_views=[20.0, 22.0, 24.0]))
    (row,) = folder.read_rows()
    assert _psnr(row) == (22.0, 2.0, 21.0)
    folder.write_result(row)  # written back in today's fields, it reads the same
    assert _psnr(folder.read_rows()[0]) == (22.0, 2.0, 21.0)


def test_per_view_psnr_table() -> None:
    header, body = report.per_view_psnr([_rich_row(), _row("no_views", 1.0, 1.0)], [4, 8, 9]) or ([], [])
    assert header == ["plugin", "min", "max", "view 4", "view 8", "view 9"]
    assert body == [["voxel_carving", "22.00", "26.00", "22.00", "25.50", "26.00"]]
    assert report.per_view_psnr([_row("a", 1.0, 1.0)], []) is None
    many = _row("many", 1.0, 1.0, psnr_views=[float(i) for i in range(20)])
    header, body = report.per_view_psnr([many], list(range(20))) or ([], [])
    assert header == ["plugin", "min", "max"] and body == [["many", "0.00", "19.00"]]


def test_report_renders_the_new_fields_and_links_in_both_documents(run_dir: Path) -> None:
    folder = RunFolder(run_dir)
    row = _rich_row()
    folder.write_result(row)
    (folder.root / "maps").mkdir(exist_ok=True)
    (folder.root / "maps" / "voxel_carving.ply").write_bytes(b"ply\n")
    paths = report.write_report(run_dir)
    md = paths["markdown"].read_text()
    assert (
        "| voxel_carving | ok | 2.00 MB | 1.00 | 1.00 | 0.50 | 450 | 300 | - | [voxel_carving.ply](maps/voxel_carving.ply) |"
        in md
    )
    assert "| voxel_carving | 24.50 ± 1.25 | 23.75 |" in md
    assert "| voxel_carving | visible | 4.00 | 0.910 | 0.950 | 0.875 | 25.00 | 0.500 |" in md
    assert "### PSNR per held-out view (dB)" in md and "| voxel_carving | 22.00 | 26.00 |" in md
    assert "VmHWM after clear_refs" in md
    page = paths["html"].read_text()
    assert '<a href="maps/voxel_carving.ply">voxel_carving.ply</a>' in page
    assert "<td>24.50 ± 1.25</td>" in page and "PSNR per held-out view" in page
    assert (folder.root / "maps" / "voxel_carving.ply").is_file()  # the link resolves


def test_an_interrupted_run_is_marked_incomplete_at_the_top(run_dir: Path) -> None:
    folder = RunFolder(run_dir)
    assert "Incomplete run" not in report.render_markdown(folder, {})
    info = folder.read_run_info()
    info["interrupted"] = True
    info["plugins"].append({"name": "never_ran"})
    folder.write_run_info(info)
    md = report.render_markdown(folder, {})
    first = md.split("- **captures**")[0]
    assert (
        "**Incomplete run: it was interrupted before it finished (5 of 6 selected plugins have a result; no result for never_ran)."
        in first
    )
    page = report.render_html(folder, {})
    assert page.index('id="incomplete"') < page.index("<dl>")


def test_pareto_labels_stay_inside_their_panel(tmp_path: Path) -> None:
    # the biggest, best map sits at the top right: its label must go left and down
    rows = [
        _row("small_bad", 0.01, 1.0, psnr=10.0, chamfer_l1=0.05),
        _row("big_very_long_plugin_name", 50.0, 1.0, psnr=30.0, chamfer_l1=0.001),
    ]
    (dx, dy), ha, va = report._label_offset(50.0, 30.0, [0.01, 50.0], [10.0, 30.0])
    assert (ha, va) == ("right", "top") and dx < 0 and dy < 0
    (dx, dy), ha, va = report._label_offset(0.01, 10.0, [0.01, 50.0], [10.0, 30.0])
    assert (ha, va) == ("left", "bottom") and dx > 0 and dy > 0
    assert report.figure_pareto(rows, tmp_path / "p.png") is not None


def test_pareto_text_boxes_inside_axes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    rows = [
        _row("small_bad", 0.01, 1.0, psnr=10.0, chamfer_l1=0.05),
        _row("mid", 1.0, 1.0, psnr=20.0, chamfer_l1=0.01),
        _row("big_very_long_plugin_name", 50.0, 1.0, psnr=30.0, chamfer_l1=0.001),
    ]
    seen: list[Any] = []
    real = report.save_figure

    def check(fig: Any, path: Path) -> Path:
        """Every label's box lies inside its own axes (so never in the next panel or off the top)."""
        seen.append(fig)
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        for ax in fig.axes:
            box = ax.get_window_extent(renderer)
            for t in ax.texts:
                tb = t.get_window_extent(renderer)
                assert box.x0 <= tb.x0 and tb.x1 <= box.x1 and box.y0 <= tb.y0 and tb.y1 <= box.y1, (
                    t.get_text()
                )
        return real(fig, path)

    monkeypatch.setattr(report, "save_figure", check)
    assert report.figure_pareto(rows, tmp_path / "p.png") is not None and len(seen) == 1
