"""The report: tables, the paper's ratios recomputed, figures, and a self-contained HTML page."""

from __future__ import annotations

import json
import math
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from repbench.core import report
from repbench.core.results import RunFolder, decode_row, encode_row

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
            "plugins": [],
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
    # no link to any other file or the network: the page stands alone
    assert not re.search(r'(src|href)="(?!data:)', page)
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
