"""The results tables of README.md and docs/*.md are what scripts/results.py makes of the
committed JSON in docs/results/: a table typed or edited by hand, or a JSON changed without
regenerating its tables, fails here."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]
# result files whose markers are in the docs but whose run is not committed yet: a default
# `repbench run`, the paper-profile run and the noise sweep; the check reports them missing
ALLOWED_MISSING = ("paper-run",)


def load_script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("docs_results", ROOT / "scripts" / "results.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def results() -> ModuleType:
    return load_script()


def allow(*names: str) -> list[str]:
    return [arg for name in names for arg in ("--allow-missing", name)]


def copy_docs(dest: Path) -> Path:
    """README.md and docs/ (Markdown and result JSON) in a tmp root."""
    shutil.copy(ROOT / "README.md", dest / "README.md")
    (dest / "docs").mkdir()
    for md in (ROOT / "docs").glob("*.md"):
        shutil.copy(md, dest / "docs" / md.name)
    shutil.copytree(ROOT / "docs" / "results", dest / "docs" / "results")
    return dest


def test_the_committed_tables_are_what_the_script_makes(
    results: ModuleType, capsys: pytest.CaptureFixture[str]
) -> None:
    assert results.main(["--check", *allow(*ALLOWED_MISSING)]) == 0, capsys.readouterr().out


def test_every_result_file_has_a_table(results: ModuleType) -> None:
    """A committed JSON that no marker names would hold numbers no page shows."""
    text = "".join(p.read_text() for p in results.markdown_files(ROOT))
    named = {m["name"] for m in results.MARKER.finditer(text)}
    files = {p.stem for p in (ROOT / "docs" / "results").glob("*.json")}
    assert files and files <= named, sorted(files - named)


def test_a_tampered_table_fails_the_check_and_a_rewrite_restores_it(
    results: ModuleType, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = copy_docs(tmp_path)
    page = root / "docs" / "sweeps.md"
    good = page.read_text()
    assert "| octree | 0.82 / 0.99 |" in good
    page.write_text(good.replace("| octree | 0.82 / 0.99 |", "| octree | 0.80 / 0.99 |"))
    capsys.readouterr()
    args = ["--root", str(root), *allow(*ALLOWED_MISSING)]
    assert results.main(["--check", *args]) == 1
    diff = capsys.readouterr().out
    assert "-| octree | 0.80 / 0.99 |" in diff and "+| octree | 0.82 / 0.99 |" in diff
    assert results.main(args) == 0
    assert page.read_text() == good
    assert results.main(["--check", *args]) == 0


def test_a_changed_json_fails_the_check(results: ModuleType, tmp_path: Path) -> None:
    root = copy_docs(tmp_path)
    path = root / "docs" / "results" / "neural-training.json"
    doc = json.loads(path.read_text())
    doc["results"][0]["final_test_psnr"] += 1.0
    path.write_text(json.dumps(doc))
    assert results.main(["--check", "--root", str(root), *allow(*ALLOWED_MISSING)]) == 1


def test_a_missing_json_fails_the_check_unless_allowed(
    results: ModuleType, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = copy_docs(tmp_path)
    (root / "docs" / "results" / "scaling.json").unlink()
    before = (root / "docs" / "sweeps.md").read_text()
    assert results.main(["--check", "--root", str(root), *allow(*ALLOWED_MISSING)]) == 1
    assert "docs/results/scaling.json is missing" in capsys.readouterr().err
    assert results.main(["--check", "--root", str(root), *allow(*ALLOWED_MISSING, "scaling")]) == 0
    # a rewrite leaves the marker's text as it was
    assert results.main(["--root", str(root)]) == 0
    assert (root / "docs" / "sweeps.md").read_text() == before


def test_a_run_folder_becomes_a_result_file_and_its_tables(results: ModuleType, tmp_path: Path) -> None:
    """--from-run takes results.json and environment.json as `repbench run` writes them; the
    tables show each row's status and the line under them says where the numbers come from."""
    run = tmp_path / "run"
    run.mkdir()
    ok = {
        "name": "voxel_carving",
        "status": "ok",
        "size_bytes": 1_979_000,
        "build_s": 0.56,
        "peak_rss_bytes": 230e6,
        "baseline_rss_bytes": 200e6,
        "query_rate": 11.79e6,
        "psnr": 23.97,
        "psnr_std": 0.81,
        "ssim": 0.924,
        "chamfer_l1": 0.01119,
        "fscore": 0.803,
        "iou": 0.863,
        "distance_signed": True,
        "distance_mae": 0.00962,
        "distance_p95": 0.03755,
        "distance_mae_near": 0.01049,
        "distance_unsafe_free": 0.116,
        "distance_rate": 4.02e6,
    }
    rows = [
        ok,
        {"name": "tiny_nerf", "status": "failed", "error": "timed out after 900 s", "stage": "build"},
        {"name": "octree", "status": "not_applicable", "reason": "no depth"},
    ]
    (run / "results.json").write_text(json.dumps({"baselines": {"background": 12.65}, "results": rows}))
    env = {
        "created": "2026-12-21T10:00:00+00:00",
        "cpu": "AMD EPYC 9654",
        "usable_cpus": 16,
        "gpus": [{"name": "NVIDIA H100", "memory": "80 GiB", "driver": "1"}],
        "packages": {"torch": "2.13.0+cpu", "open3d-cpu": "0.20.0"},
    }
    (run / "environment.json").write_text(json.dumps(env))
    root = tmp_path / "repo"
    (root / "docs").mkdir(parents=True)
    (root / "README.md").write_text("<!-- results:r run -->\nplaceholder\n<!-- /results:r run -->\n")
    (root / "docs" / "page.md").write_text(
        "<!-- results:r distance -->\n<!-- /results:r distance -->\n"
        "<!-- results:r paper -->\n<!-- /results:r paper -->\n"
    )
    assert (
        results.main(
            ["--from-run", str(run), "--name", "r", "--command", "repbench run", "--root", str(root)]
        )
        == 0
    )
    assert results.main(["--root", str(root)]) == 0
    readme = (root / "README.md").read_text()
    assert (
        "| voxel_carving | 1.98 MB | 0.56 | 30 | 11.79 | 23.97 ± 0.81 | 0.924 | 11.19 | 0.803 | 0.863 | 9.62 |"
        in readme
    )
    assert "| tiny_nerf | failed: timed out after 900 s |" in readme
    assert "| octree | not applicable: no depth |" in readme
    assert "placeholder" not in readme
    line = readme.splitlines()[-2]
    for fact in ("(docs/results/r.json)", "`repbench run`", "AMD EPYC 9654", "16 cores", "NVIDIA H100"):
        assert fact in line
    assert "torch 2.13.0+cpu" in line and "Open3D 0.20.0" in line and "2026-12-21" in line
    page = (root / "docs" / "page.md").read_text()
    assert "| voxel_carving | signed | 9.62 | 37.55 | 10.49 | 0.116 | 4.02 |" in page
    assert "(results/r.json)" in page  # the link is relative to the page
    assert "| voxel map | voxel_carving | 21.2 | 1.979 | 0.0933x | 166 | 0.56 | 0.00337x |" in page
    # the run report's own table and claims (bench.report.run_report.paper_comparison, claims_lines)
    missing = "not measured (a plugin is missing or failed)"
    assert f"| Tiny-NeRF | tiny_nerf | 1.5 | {missing} | - | 1808.33 | {missing} | - |" in page
    assert f"ours {missing}" in page
    assert results.main(["--check", "--root", str(root)]) == 0


def test_an_unknown_table_kind_is_named(results: ModuleType, tmp_path: Path) -> None:
    copy_docs(tmp_path)
    (tmp_path / "README.md").write_text("<!-- results:scaling bogus -->\n<!-- /results:scaling bogus -->\n")
    with pytest.raises(SystemExit, match=r"README\.md: unknown table kind 'bogus'"):
        results.main(["--root", str(tmp_path)])


def test_markers_inside_code_fences_are_examples(results: ModuleType, tmp_path: Path) -> None:
    copy_docs(tmp_path)
    example = "```\n<!-- results:default-run run -->\nexample\n<!-- /results:default-run run -->\n```\n"
    (tmp_path / "README.md").write_text(example)
    results.main(["--root", str(tmp_path), *allow(*ALLOWED_MISSING)])
    assert (tmp_path / "README.md").read_text() == example


def test_a_noise_sweep_folder_becomes_a_result_file_and_its_table(
    results: ModuleType, tmp_path: Path
) -> None:
    """--from-sweep takes sweep.json's levels in their order and every run's row with its factors."""
    sweep = tmp_path / "sweep"
    (sweep / "runs").mkdir(parents=True)
    info = {"kind": "noise", "levels": {"none": None, "high": {"name": "high"}}, "profile": "quick"}
    (sweep / "sweep.json").write_text(json.dumps(info))
    for level, psnr in (("high", 15.21), ("none", 20.71)):  # written out of order
        row = {"name": "point_cloud", "status": "ok", "psnr": psnr, "fscore": 0.5, "distance_mae": 0.01}
        row["factors"] = {"noise": level, "plugin": "point_cloud"}
        (sweep / "runs" / f"noise={level}__plugin=point_cloud.json").write_text(json.dumps(row))
    root = tmp_path / "repo"
    (root / "docs").mkdir(parents=True)
    (root / "docs" / "page.md").write_text("<!-- results:n noise -->\n<!-- /results:n noise -->\n")
    args = ["--from-sweep", str(sweep), "--name", "n", "--command", "repbench sweep --noise none,high"]
    assert results.main([*args, "--root", str(root)]) == 0
    assert results.main(["--root", str(root)]) == 0
    page = (root / "docs" / "page.md").read_text()
    assert "| point_cloud | 20.71 / 15.21 | 0.500 / 0.500 | 10.00 / 10.00 |" in page
    assert "`repbench sweep --noise none,high`" in page
