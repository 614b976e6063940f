"""The suite report's files: the long table (CSV and JSON), the summary, the figure and the
pages; written atomically and only whole; bad rows refused with nothing written."""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path
from typing import Any

import pytest

from repbench.bench.report import suite_report as sr
from repbench.core.errors import InputError

PLUGINS = ["cloud", "grid", "nerf"]
FILES = ["suite-rows.csv", "suite-rows.json", "suite-summary.json", sr.FIGURE_NAME, "suite.md", "suite.html"]


def _suite() -> dict[str, Any]:
    cases = [
        {"name": name, "description": f"{name}, orbit, 8 views", "plugins": PLUGINS, "seeds": 3,
         "report": f"cases/{name}/seed-0/report.html"}
        for name in ("mug", "room")
    ]  # fmt: skip
    env = {"cpu": "Test CPU 9000", "usable_cpus": 2, "gpus": [], "git": {"commit": "c0ffee", "dirty": True}}
    return {
        "name": "tiny",
        "file": "tiny.toml",
        "seeds": 3,
        "budget": "200 steps",
        "cases": cases,
        "environment": env,
    }


def _rows() -> list[dict[str, Any]]:
    """mug: cloud (F .90 .91 .92) beats grid (.60 .62 .64); nerf has PSNR only, one seed +inf.
    room: grid is not applicable; cloud's seed 1 F-score is NaN and seed 2's None."""
    rows: list[dict[str, Any]] = []
    for seed in range(3):
        base = {"seed": seed, "status": "ok", "build_s": 1.0 + seed}
        rows += [
            {**base, "case": "mug", "name": "cloud", "fscore": 0.90 + 0.01 * seed, "size_bytes": 1000,
             "params": {"voxel": 0.01}, "psnr_views": [20.0, 21.5], "traceback": "not kept"},
            {**base, "case": "mug", "name": "grid", "fscore": 0.60 + 0.02 * seed, "size_bytes": 500},
            {**base, "case": "mug", "name": "nerf", "psnr": math.inf if seed == 0 else 30.0 + seed,
             "size_bytes": 40_000},
            {**base, "case": "room", "name": "cloud", "fscore": [0.7, math.nan, None][seed], "size_bytes": 2000},
            {"case": "room", "name": "grid", "seed": seed, "status": "not_applicable", "reason": "open scene"},
            {**base, "case": "room", "name": "nerf", "psnr": 25.0 + seed, "size_bytes": 40_000},
        ]  # fmt: skip
    return rows


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    folder = tmp_path_factory.mktemp("suite")
    return folder, sr.write_suite_report(folder, _suite(), _rows())


def test_the_files_written(written: tuple[Path, list[Path]]) -> None:
    folder, paths = written
    assert [p.name for p in paths] == FILES
    assert all(p.parent == folder and p.stat().st_size > 0 for p in paths)
    assert sorted(p.name for p in folder.iterdir()) == sorted(FILES)  # no temporary left behind
    assert (folder / sr.FIGURE_NAME).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_csv_is_a_flat_long_table(written: tuple[Path, list[Path]]) -> None:
    folder, _ = written
    with (folder / "suite-rows.csv").open(newline="") as f:
        reader = csv.DictReader(f)
        records = list(reader)
        columns = reader.fieldnames or []
    assert columns[:7] == ["case", "seed", "name", "status", "reason", "error", "stage"]
    assert {"fscore", "psnr", "size_bytes", "build_s", "params", "psnr_views"} <= set(columns)
    assert "traceback" not in columns and "infinite" not in columns
    assert len(records) == len(_rows())
    first = records[0]
    assert (first["case"], first["seed"], first["name"], first["status"]) == ("mug", "0", "cloud", "ok")
    assert float(first["fscore"]) == 0.90 and json.loads(first["params"]) == {"voxel": 0.01}
    assert json.loads(first["psnr_views"]) == [20.0, 21.5]
    nerf0 = next(r for r in records if r["name"] == "nerf" and r["seed"] == "0" and r["case"] == "mug")
    assert float(nerf0["psnr"]) == math.inf
    room_cloud = [r["fscore"] for r in records if r["name"] == "cloud" and r["case"] == "room"]
    assert room_cloud == ["0.7", "", ""]  # NaN and None are empty cells
    na = next(r for r in records if r["status"] == "not_applicable")
    assert (na["reason"], na["fscore"]) == ("open scene", "")


def test_json_rows_are_strict_and_rectangular(written: tuple[Path, list[Path]]) -> None:
    folder, _ = written

    def refuse(name: str) -> None:
        raise AssertionError(f"not strict JSON: {name}")

    records = json.loads((folder / "suite-rows.json").read_text(), parse_constant=refuse)
    assert len(records) == len(_rows())
    assert len({tuple(r) for r in records}) == 1  # every record has the same columns, in order
    nerf0 = next(r for r in records if r["name"] == "nerf" and r["seed"] == 0 and r["case"] == "mug")
    assert nerf0["psnr"] is None and json.loads(nerf0["infinite"]) == ["psnr"]
    assert records[0]["infinite"] is None and records[0]["params"] == '{"voxel": 0.01}'


def test_summary_holds_the_aggregates(written: tuple[Path, list[Path]]) -> None:
    folder, _ = written
    doc = json.loads((folder / "suite-summary.json").read_text())
    assert doc["suite"] == {"name": "tiny", "file": "tiny.toml", "seeds": 3, "budget": "200 steps"}
    mug, room = doc["cases"]
    assert mug["report"] == "cases/mug/seed-0/report.html"
    assert mug["plugins"]["cloud"]["ranks"]["fscore"] == {"rank": 1.0, "tie_class": 1, "tied_with": []}
    assert mug["plugins"]["grid"]["ranks"]["fscore"]["rank"] == 2.0
    assert (
        mug["plugins"]["nerf"]["values"]["psnr"]["n"] == 2
        and mug["plugins"]["nerf"]["values"]["psnr"]["dropped"] == 1
    )
    assert mug["plugins"]["cloud"]["values"]["psnr"] == {"unranked": "not_measured"}
    grid = room["plugins"]["grid"]
    assert grid["state"] == "not_applicable" and grid["reasons"] == ["open scene"]
    assert grid["ranks"]["size_bytes"] == {"unranked": "not_applicable"}
    cloud = room["plugins"]["cloud"]["values"]["fscore"]
    assert (cloud["n"], cloud["half_width"], cloud["dropped"]) == (1, None, 2)
    assert doc["mean_rank"]["grid"]["fscore"] == {"mean": 2.0, "cases": 1}
    assert doc["win_tie_loss"]["fscore"]["cloud"]["grid"] == {"wins": 1, "ties": 0, "losses": 0}
    assert doc["environment"]["cpu"] == "Test CPU 9000"
    assert set(doc["method"]) == {"values", "interval", "ranks", "mean_rank", "win_tie_loss", "figure"}
    assert doc["figure"]["psnr"]["nerf"]["cases"] == 2 and "grid" in doc["figure"]["fscore"]
    assert any(s.startswith("On F-score (higher is better), cloud") for s in doc["verdict"])


def _markdown_tables(text: str) -> list[list[list[str]]]:
    tables, current = [], []
    for line in text.splitlines():
        if line.startswith("|---"):
            continue
        if line.startswith("|"):
            current.append([c.strip() for c in line.strip("|").split(" | ")])
        elif current:
            tables.append(current)
            current = []
    return tables + ([current] if current else [])


def test_markdown_page(written: tuple[Path, list[Path]]) -> None:
    folder, _ = written
    md = (folder / "suite.md").read_text()
    assert md.startswith("# repbench suite: tiny")
    assert "- machine: Test CPU 9000, 2 CPUs, GPU: none" in md and "c0ffee (dirty)" in md
    assert "[cases/room/seed-0/report.html](cases/room/seed-0/report.html)" in md
    assert "Student t" in md and "overlaps the interval of every plugin" in md
    tables = _markdown_tables(md)
    # mug values, mug ranks, room values, room ranks, mean rank, win/tie/loss
    assert len(tables) == 6
    assert all(cell for table in tables for row in table for cell in row)  # never a blank cell
    room_values, room_ranks = tables[2], tables[3]
    grid_values = next(r for r in room_values if r[0] == "grid")
    assert grid_values[1] == "0/3" and grid_values[2:] == ["not applicable"] * 6
    assert next(r for r in room_ranks if r[0] == "grid")[2:] == ["not applicable"] * 6
    cloud = next(r for r in room_values if r[0] == "cloud")
    assert "0.700 (n=1, no interval); 2 non-finite left out" in cloud
    mug_values = tables[0]
    assert next(r for r in mug_values if r[0] == "cloud")[3] == "0.910 ± 0.025 (n=3)"
    assert "- grid: not applicable: open scene" in md
    wtl = tables[5]
    assert wtl[0] == ["plugin \\ against", *PLUGINS]
    assert re.fullmatch(r"\d+/\d+/\d+", wtl[1][2]) and wtl[1][1] == "—"
    assert "![size against quality](suite-size-quality.png)" in md


def test_html_page(written: tuple[Path, list[Path]]) -> None:
    folder, _ = written
    page = (folder / "suite.html").read_text()
    assert page.startswith("<!DOCTYPE html>") and page.rstrip().endswith("</html>")
    assert '<a href="cases/mug/seed-0/report.html">' in page
    assert page.count("<table>") == 6 and "<td></td>" not in page
    assert 'src="data:image/png;base64,' in page
    assert "<td>not applicable</td>" in page


def test_nothing_is_written_when_the_figure_fails(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "suite.md").write_text("old page")

    def broken(*args: Any) -> bytes:
        raise RuntimeError("no backend")

    monkeypatch.setattr(sr, "figure_size_quality", broken)
    with pytest.raises(RuntimeError, match="no backend"):
        sr.write_suite_report(tmp_path, _suite(), _rows())
    assert [p.name for p in tmp_path.iterdir()] == ["suite.md"]
    assert (tmp_path / "suite.md").read_text() == "old page"


def test_a_failure_mid_write_leaves_no_half_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    sr.write_suite_report(tmp_path, _suite(), _rows())
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    real = Path.write_bytes

    def half(self: Path, data: bytes) -> int:
        # the page is being written: half of it reaches the disk, then the disk is full
        if "suite" in self.name and self.suffix == ".html":
            real(self, data[: len(data) // 2])
            raise OSError(28, "No space left on device")
        return real(self, data)

    monkeypatch.setattr(Path, "write_bytes", half)
    rows = _rows()
    rows[0]["fscore"] = 0.5  # a different table, so the files that were rewritten differ
    with pytest.raises(OSError, match="No space left"):
        sr.write_suite_report(tmp_path, _suite(), rows)
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert sorted(after) == sorted(before)  # no temporary file left
    assert after["suite.html"] == before["suite.html"]  # the old page, whole
    assert after["suite-rows.csv"] != before["suite-rows.csv"]  # the files before it were replaced


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda rows: rows[3].pop("seed"), r"row 3 \(room/cloud\): 'seed' must be an integer, got None"),
        (lambda rows: rows[1].update(seed=True), r"row 1 \(mug/grid\): 'seed' must be an integer"),
        (lambda rows: rows[2].update(case=""), r"row 2: 'case' must be a non-empty text"),
        (lambda rows: rows.append(dict(rows[0])), r"a second row for case mug, plugin cloud, seed 0"),
    ],
)
def test_bad_rows_are_refused_with_nothing_written(tmp_path: Path, change: Any, message: str) -> None:
    rows = _rows()
    change(rows)
    with pytest.raises(InputError, match=message):
        sr.write_suite_report(tmp_path / "out", _suite(), rows)
    assert not (tmp_path / "out").exists()


def test_no_figure_without_sizes_and_the_old_one_removed(tmp_path: Path) -> None:
    (tmp_path / sr.FIGURE_NAME).write_bytes(b"old")
    rows = [{"case": "mug", "name": "cloud", "seed": 0, "status": "ok", "build_s": 1.0}]
    paths = sr.write_suite_report(tmp_path, {"name": "bare", "cases": []}, rows)
    assert sr.FIGURE_NAME not in [p.name for p in paths] and not (tmp_path / sr.FIGURE_NAME).exists()
    md = (tmp_path / "suite.md").read_text()
    assert "Size against quality" not in md and "no recipe given" in md
    assert "1 (n=1, no interval)" not in md and "1.00 (n=1, no interval)" in md


def test_bad_cases_are_refused(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"suite 'x': 'cases' must be a list, got dict"):
        sr.write_suite_report(tmp_path / "out", {"name": "x", "cases": {}}, _rows())
    with pytest.raises(InputError, match=r"suite 'x': case 1 has no text 'name'"):
        sr.write_suite_report(tmp_path / "out", {"name": "x", "cases": [{"name": "mug"}, {}]}, _rows())
    assert not (tmp_path / "out").exists()
