"""`repbench suite`: bad input exits 2 naming the file, line or case with nothing written; the
packaged smoke suite end to end; `repbench report SUITE_DIR`."""

from __future__ import annotations

import importlib
import json
import sys
import types
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner

from repbench.bench.sweeps import suite as SU
from repbench.cli.main import main

GOOD_CASE = '[[case]]\nname = "duck"\nobject = "duck_vhacd.urdf"\n'
HEAD = 'seeds = 1\nprofile = "smoke"\nplugins = ["point_cloud"]\n[defaults]\nviews = 6\nsize = [24, 16]\n'

BAD = {
    "unknown object": (
        GOOD_CASE.replace("duck_vhacd", "nosuch"),
        "case 'duck': capture option object='nosuch.urdf'",
    ),
    "unknown scene": ('[[case]]\nname = "hall"\nscene = "castle"\n', "case 'hall'"),
    "no plugin": (GOOD_CASE + "plugins = []\n", "case 'duck': no plugin"),
    "unknown plugin": (GOOD_CASE + 'plugins = ["nope"]\n', "case 'duck': unknown plugin 'nope'"),
    "duplicated case": (GOOD_CASE + GOOD_CASE, "case 'duck' is declared twice"),
    "seeds < 1": (GOOD_CASE + "seeds = 0\n", "case 'duck': seeds = 0"),
    "syntax error": (GOOD_CASE + "views = \n", "TOML syntax error: Invalid value (at line 10, column 9)"),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_suite_files_exit_2_naming_file_and_place_and_write_nothing(name: str, tmp_path: Path) -> None:
    body, message = BAD[name]
    path = tmp_path / "bad.toml"
    path.write_text(HEAD + body)
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["suite", str(path), str(out)])
    assert result.exit_code == 2, result.output
    assert f"error: {path}: " in result.output and message in result.output
    assert "Traceback" not in result.output
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["nosuch", "OUT"], "'nosuch': no such suite file, and no packaged suite of that name"),
        (["smoke", "OUT", "--seeds", "0"], "--seeds = 0: must be an integer"),
        (
            ["smoke", "OUT", "--cases", "duck,nope"],
            "--cases: unknown case 'nope' in smoke; cases: duck, room",
        ),
        (["smoke", "OUT", "--workers", "0"], "--workers must be >= 1"),
        (["smoke"], "give a suite (a packaged name or a .toml file) and OUT, or --list"),
    ],
)
def test_bad_options_exit_2_and_write_nothing(args: list[str], message: str, tmp_path: Path) -> None:
    args = [str(tmp_path / "out") if a == "OUT" else a for a in args]
    result = CliRunner().invoke(main, ["suite", *args])
    assert result.exit_code == 2 and message in result.output, result.output
    assert not (tmp_path / "out").exists()


def test_list_shows_the_packaged_suites_and_their_cases() -> None:
    result = CliRunner().invoke(main, ["suite", "--list"])
    assert result.exit_code == 0, result.output
    assert "smoke: two tiny cases" in result.output and "standard: " in result.output
    assert (
        "  r2d2-paper: r2d2.urdf, hemisphere, 106 views 100x100, fov 17.7; 8 plugins x 3 seeds"
        in result.output
    )
    doc = json.loads(CliRunner().invoke(main, ["suite", "--list", "--json"]).output)
    assert [s["name"] for s in doc] == ["smoke", "standard"]


@pytest.fixture
def suite_report(monkeypatch: pytest.MonkeyPatch) -> str:
    """The suite report module: the real one where it is installed, else a stand-in that
    writes what it is given (so this test checks the runner either way). Returns which."""
    try:
        importlib.import_module(SU.REPORT_MODULE)
        return "real"
    except ModuleNotFoundError:
        pass

    def write_suite_report(
        folder: Path, suite: Mapping[str, Any], rows: Sequence[Mapping[str, Any]]
    ) -> list[Path]:
        path = folder / "suite-rows.json"
        path.write_text(json.dumps({"suite": dict(suite), "rows": [dict(r) for r in rows]}, default=str))
        return [path]

    module = types.ModuleType(SU.REPORT_MODULE)
    module.write_suite_report = write_suite_report  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, SU.REPORT_MODULE, module)
    return "stand-in"


@pytest.mark.slow
def test_the_smoke_suite_runs_end_to_end_and_report_writes_its_pages_again(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, suite_report: str
) -> None:
    monkeypatch.setenv("REPBENCH_CACHE", str(tmp_path / "cache"))
    out = tmp_path / "smoke"
    result = CliRunner().invoke(main, ["suite", "smoke", str(out), "--workers", "2", "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.output[result.output.index("{") :])
    assert len(doc["ran"]) == 8 and doc["skipped"] == [] and doc["paths"]
    rows = [json.loads(p.read_text()) for p in sorted((out / "runs").glob("*.json"))]
    assert {(r["case"], r["name"], r["seed"]) for r in rows} == {
        (c, p, 0) for c in ("duck", "room") for p in ("point_cloud", "voxel_carving", "tsdf", "tiny_nerf")
    }
    status = {(r["case"], r["name"]): r["status"] for r in rows}
    assert status.pop(("room", "voxel_carving")) == "not_applicable"  # carving needs cameras outside
    assert set(status.values()) == {"ok"}
    nerf = next(r for r in rows if r["name"] == "tiny_nerf")
    assert nerf["params"]["iterations"] == 8  # the suite's budget
    for case in ("duck", "room"):
        page = (out / "cases" / case / "seed-0" / "report.html").read_text()
        assert 'href="../../../suite.html"' in page
    # a second run has nothing left to do; report writes the pages again
    again = CliRunner().invoke(main, ["suite", "smoke", str(out), "--json"])
    assert again.exit_code == 0 and json.loads(again.output[again.output.index("{") :])["ran"] == []
    for p in doc["paths"]:
        Path(p).unlink()
    report = CliRunner().invoke(main, ["report", str(out), "--json"])
    assert report.exit_code == 0, report.output
    assert all(Path(p).is_file() for p in doc["paths"])
