"""Running a suite: one run per (case, plugin, seed) through the sweep loop, case folders, resume.

The runs here come from a fake executor (no children), so these tests check the suite's own
work: what it runs, where each run builds, the rows and the suite record the report is given,
the case folders and their reports, resume, retry, interrupt and a shared folder. Real builds
are in test_suite_seeds.py and the CLI's smoke test.
"""

from __future__ import annotations

import json
import sys
import types
from collections.abc import Generator, Mapping, Sequence
from pathlib import Path
from typing import Any

import pytest

from repbench.bench.sweeps import suite as SU
from repbench.bench.sweeps.executors import Task
from repbench.bench.sweeps.loop import SweepInterrupted
from repbench.bench.sweeps.suite_spec import SuiteSpec, load_suite
from repbench.core.errors import InputError
from repbench.core.registry import Registry, load_registry

SUITE = """
name = "tiny"
seeds = 2
profile = "smoke"
plugins = ["point_cloud", "voxel_carving"]
[measure]
query_points = 500
saved_renders = 1
[defaults]
views = 6
size = [24, 16]
gt_grid = 8
gt_samples = 500
[[case]]
name = "duck"
object = "duck_vhacd.urdf"
[[case]]
name = "room"
scene = "room"
path = "mobile"
seeds = 1
"""


@pytest.fixture(scope="module")
def registry() -> Registry:
    return load_registry()


@pytest.fixture(autouse=True)
def cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    """One capture cache for the module: each (case, seed) renders once."""
    monkeypatch.setenv("REPBENCH_CACHE", str(tmp_path_factory.getbasetemp() / "suite-cache"))


@pytest.fixture
def report(monkeypatch: pytest.MonkeyPatch) -> list[tuple[Path, dict[str, Any], list[dict[str, Any]]]]:
    """The suite report module replaced by a recorder of its calls (the statistics are tested
    where they are written)."""
    calls: list[tuple[Path, dict[str, Any], list[dict[str, Any]]]] = []

    def write_suite_report(
        folder: Path, suite: Mapping[str, Any], rows: Sequence[Mapping[str, Any]]
    ) -> list[Path]:
        calls.append((folder, dict(suite), [dict(r) for r in rows]))
        page = folder / "suite.html"
        page.write_text("suite")
        return [page]

    module = types.ModuleType(SU.REPORT_MODULE)
    module.write_suite_report = write_suite_report  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, SU.REPORT_MODULE, module)
    return calls


@pytest.fixture
def case_reports(monkeypatch: pytest.MonkeyPatch) -> list[Path]:
    """The case folders' run reports replaced by a stand-in page (the run report is tested
    with the runs; one test here writes the real one)."""
    written: list[Path] = []

    def write(run_dir: Path) -> None:
        written.append(run_dir)
        (run_dir / "report.html").write_text("run report")

    monkeypatch.setattr(SU, "_write_run_report", write)
    return written


def spec_of(tmp_path: Path, registry: Registry, text: str = SUITE) -> SuiteSpec:
    path = tmp_path / "tiny.toml"
    path.write_text(text)
    return load_suite(str(path), registry)


def fake_executor(log: list[Task], fail: Sequence[str] = (), stop_after: int | None = None) -> Any:
    """Rows without children: voxel carving is not applicable in the room, the runs in `fail`
    fail, and a KeyboardInterrupt comes after `stop_after` rows."""

    def run(
        tasks: list[Task], captures_dir: Path, options: Any, workers: int, memory_limit: int | None
    ) -> Generator[tuple[Task, dict[str, Any]], None, None]:
        for t in tasks:
            if stop_after is not None and len(log) >= stop_after:
                raise KeyboardInterrupt
            log.append(t)
            plugin, seed = t.factors["plugin"], t.factors["seed"]
            if t.run_id in fail:
                yield t, {"name": plugin, "status": "failed", "error": "boom", "stage": "build"}
            elif plugin == "voxel_carving" and t.factors["case"] == "room":
                yield t, {"name": plugin, "status": "not_applicable", "reason": "cameras inside"}
            else:
                yield (
                    t,
                    {"name": plugin, "status": "ok", "psnr": 20.0 + seed, "fscore": 0.5, "size_bytes": 100},
                )

    return run


def run(spec: SuiteSpec, registry: Registry, out: Path, executor: Any, **kw: Any) -> Any:
    return SU.run_suite(spec, registry, out, SU.measure_options(spec), executor=executor, workers=1, **kw)


ALL = [
    SU.point_id(c, p, s)
    for c, seeds in (("duck", 2), ("room", 1))
    for s in range(seeds)
    for p in ("point_cloud", "voxel_carving")
]


@pytest.mark.slow
def test_every_case_plugin_and_seed_runs_once_in_its_case_folder(
    tmp_path: Path, registry: Registry, report: list[Any]
) -> None:
    log: list[Task] = []
    out = tmp_path / "out"
    result = run(spec_of(tmp_path, registry), registry, out, fake_executor(log))
    assert sorted(result.ran) == sorted(ALL) == sorted(t.run_id for t in log)
    assert SU.point_id("duck", "tsdf", 1) == "case=duck__plugin=tsdf__seed=1"
    for t in log:  # every run builds in its (case, seed)'s run folder
        assert t.run_dir == out / "cases" / t.factors["case"] / f"seed-{t.factors['seed']}"
    info = json.loads((out / "sweep.json").read_text())
    assert info["kind"] == "suite" and info["factors"] == {
        "case": ["duck", "room"],
        "plugin": ["point_cloud", "voxel_carving"],
        "seed": [0, 1],
    }
    case = out / "cases" / "duck" / "seed-1"
    run_info = json.loads((case / "run.json").read_text())
    assert run_info["suite"] == {"case": "duck", "seed": 1, "report": "../../../suite.html"}
    assert run_info["captures"]["metadata"]["seed"] == 1
    assert {p.stem for p in (case / "results").glob("*.json")} == {"point_cloud", "voxel_carving"}
    assert 'id="suite" href="../../../suite.html"' in (case / "report.html").read_text()


def test_the_report_gets_the_suite_record_and_a_row_per_case_plugin_and_seed(
    tmp_path: Path, registry: Registry, report: list[Any], case_reports: list[Path]
) -> None:
    out = tmp_path / "out"
    run(spec_of(tmp_path, registry), registry, out, fake_executor([]))
    report.clear()
    assert SU.write_suite_pages(out) == [out / "suite.html"]
    ((folder, suite, rows),) = report
    assert folder == out
    assert {k: suite[k] for k in ("name", "file", "seeds")} == {
        "name": "tiny",
        "file": str(tmp_path / "tiny.toml"),
        "seeds": 2,
    }
    assert isinstance(suite["budget"], str) and suite["environment"]["cpu"]  # the case folders' machine
    assert suite["cases"][1] == {
        "name": "room",
        "description": "scene room, mobile, 6 views 24x16, fov 17.7",
        "plugins": ["point_cloud", "voxel_carving"],
        "seeds": 1,
        "report": "cases/room/seed-0/report.html",
    }
    assert [(r["case"], r["name"], r["seed"]) for r in rows] == [
        ("duck", "point_cloud", 0),
        ("duck", "point_cloud", 1),
        ("duck", "voxel_carving", 0),
        ("duck", "voxel_carving", 1),
        ("room", "point_cloud", 0),
        ("room", "voxel_carving", 0),
    ]
    not_applicable = rows[-1]
    assert not_applicable["status"] == "not_applicable" and not_applicable["reason"] == "cameras inside"
    assert rows[1]["psnr"] == 21.0


def test_a_rerun_skips_what_finished_and_retries_failed_runs_only_when_asked(
    tmp_path: Path, registry: Registry, report: list[Any], case_reports: list[Path]
) -> None:
    spec, out = spec_of(tmp_path, registry), tmp_path / "out"
    failing = SU.point_id("duck", "point_cloud", 1)
    first: list[Task] = []
    run(spec, registry, out, fake_executor(first, fail=[failing]))
    again: list[Task] = []
    assert run(spec, registry, out, fake_executor(again)).ran == [] and again == []
    retried: list[Task] = []
    result = run(spec, registry, out, fake_executor(retried), retry_failed=True)
    assert result.ran == [failing] and sorted(result.skipped) == sorted(set(ALL) - {failing})
    row = json.loads((out / "cases" / "duck" / "seed-1" / "results" / "point_cloud.json").read_text())
    assert row["status"] == "ok"  # the case folder holds the retried row, not the failed one


def test_an_interrupt_keeps_the_finished_runs_and_the_same_call_finishes(
    tmp_path: Path, registry: Registry, report: list[Any], case_reports: list[Path]
) -> None:
    spec, out = spec_of(tmp_path, registry), tmp_path / "out"
    with pytest.raises(SweepInterrupted) as info:
        run(spec, registry, out, fake_executor([], stop_after=3))
    assert len(info.value.left) == len(ALL) - 3
    rest: list[Task] = []
    result = run(spec, registry, out, fake_executor(rest))
    assert sorted(result.ran) == sorted(info.value.left) and len(result.skipped) == 3


def test_a_filtered_run_and_the_whole_suite_share_a_folder(
    tmp_path: Path, registry: Registry, report: list[Any], case_reports: list[Path]
) -> None:
    spec, out = spec_of(tmp_path, registry), tmp_path / "out"
    first = run(spec.select(["room"]), registry, out, fake_executor([]))
    assert sorted(first.ran) == sorted(r for r in ALL if "room" in r)
    second = run(spec.select(None, 1), registry, out, fake_executor([]))
    assert sorted(second.ran) == sorted(r for r in ALL if "duck" in r and "seed=0" in r)
    record = json.loads((out / "sweep.json").read_text())["suite"]
    assert [c["name"] for c in record["cases"]] == ["duck", "room"]


def test_an_edited_suite_is_refused_in_the_old_folder(
    tmp_path: Path, registry: Registry, report: list[Any], case_reports: list[Path]
) -> None:
    out = tmp_path / "out"
    run(spec_of(tmp_path, registry).select(["room"]), registry, out, fake_executor([]))
    edited = spec_of(tmp_path, registry, SUITE.replace("views = 6", "views = 7"))
    with pytest.raises(InputError, match="holds a sweep with other settings"):
        run(edited, registry, out, fake_executor([]))


def test_a_missing_case_row_or_report_is_made_again_from_the_suite_rows(
    tmp_path: Path, registry: Registry, report: list[Any], case_reports: list[Path]
) -> None:
    out = tmp_path / "out"
    run(spec_of(tmp_path, registry).select(["room"]), registry, out, fake_executor([]))
    case = out / "cases" / "room" / "seed-0"
    (case / "results" / "point_cloud.json").unlink()  # a crash between the two writes
    (case / "report.html").unlink()
    SU.write_suite_pages(out)
    assert (case / "results" / "point_cloud.json").is_file() and (case / "report.html").is_file()
    assert SU.is_suite_folder(out) and not SU.is_suite_folder(case)
    with pytest.raises(InputError, match="not a suite folder"):
        SU.write_suite_pages(case)
