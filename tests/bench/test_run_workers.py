"""`repbench run --workers N`: plugins built at once, costliest first, rows kept in run order."""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import _harness_plugins as hp
import pytest
from click.testing import CliRunner

from repbench.bench import run as bench_run
from repbench.bench.harness import parent
from repbench.bench.harness.job import MeasureOptions, PluginJob
from repbench.bench.results import ResultRow
from repbench.cli.main import main
from repbench.core.analytic import analytic_captures
from repbench.core.errors import EXIT_BAD_INPUT
from repbench.datasets.formats import save_captures


@pytest.fixture(scope="module")
def captures_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("captures") / "sphere"
    save_captures(analytic_captures("sphere", size=0.5, views=8, width=24, height=16), folder)
    return folder


def _run(classes: dict[str, Any], captures_dir: Path, out: Path, workers: int) -> list[ResultRow]:
    params = {n: c.Params() for n, c in classes.items()}
    options = MeasureOptions.for_profile("quick", None)
    return bench_run.run_benchmark(classes, params, captures_dir, out, options, workers=workers)


def test_two_workers_build_two_plugins_at_once(
    captures_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # each fake build waits for the other: with one at a time the barrier breaks (10 s)
    barrier = threading.Barrier(2, timeout=10)

    def fake(job: PluginJob, *args: Any, **kwargs: Any) -> ResultRow:
        barrier.wait()
        return ResultRow(name=job.name, status="ok", params=job.params)

    monkeypatch.setattr(parent, "run_plugin", fake)
    out = tmp_path / "run"
    rows = _run({"ball_map": hp.BallMap, "costly_map": hp.CostlyMap}, captures_dir, out, workers=2)
    assert [(r["name"], r["status"]) for r in rows] == [("ball_map", "ok"), ("costly_map", "ok")]
    assert json.loads((out / "run.json").read_text())["workers"] == 2
    written = json.loads((out / "results.json").read_text())["results"]
    assert [r["name"] for r in written] == ["ball_map", "costly_map"]  # run order, not finish order


def test_a_harness_fault_fails_its_row_and_keeps_the_others(
    captures_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def fake(job: PluginJob, *args: Any, **kwargs: Any) -> ResultRow:
        if job.name == "costly_map":
            raise OSError("pipe closed")
        return ResultRow(name=job.name, status="ok", params=job.params)

    monkeypatch.setattr(parent, "run_plugin", fake)
    rows = _run({"ball_map": hp.BallMap, "costly_map": hp.CostlyMap}, captures_dir, tmp_path / "run", 2)
    assert rows[0]["status"] == "ok"
    assert rows[1]["status"] == "failed" and rows[1]["error"] == "run: OSError: pipe closed"


def test_the_costliest_declared_plugin_starts_first() -> None:
    jobs = [PluginJob.from_class(c, c.Params()) for c in (hp.BallMap, hp.CostlyMap, hp.SleepMap)]
    assert [j.name for j in bench_run.costliest_first(jobs, "quick")] == [
        "costly_map",
        "ball_map",
        "sleep_map",
    ]
    assert [j.name for j in bench_run.costliest_first(jobs, "paper")] == [
        "ball_map",
        "costly_map",
        "sleep_map",
    ]


def test_default_workers_is_the_cores_over_the_threads_of_the_busiest_plugin(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import repbench.bench.environment as environment

    monkeypatch.setattr(environment, "usable_cpus", lambda: 4)
    classes: dict[str, Any] = {"ball_map": hp.BallMap, "costly_map": hp.CostlyMap}
    one = {"ball_map": hp.BallMap.Params(), "costly_map": hp.CostlyMap.Params(threads=1)}
    two = {"ball_map": hp.BallMap.Params(), "costly_map": hp.CostlyMap.Params(threads=2)}
    assert bench_run.default_workers(classes, one) == 2  # at most one per plugin
    assert bench_run.default_workers(classes, two) == 2  # 4 cores / 2 threads
    assert (
        bench_run.default_workers(
            {"costly_map": hp.CostlyMap}, {"costly_map": hp.CostlyMap.Params(threads=8)}
        )
        == 1
    )


def test_workers_below_one_is_refused(tmp_path: Path) -> None:
    res = CliRunner().invoke(main, ["run", "--workers", "0", "--out", str(tmp_path / "r")])
    assert res.exit_code == EXIT_BAD_INPUT
    assert "--workers" in res.output
    assert not (tmp_path / "r").exists()


def test_ctrl_c_during_a_concurrent_run_keeps_and_reports_the_finished_rows(
    captures_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    ball_done = threading.Event()

    def fake(job: PluginJob, *args: Any, **kwargs: Any) -> ResultRow:
        if job.name == "costly_map":  # started first; interrupted once ball_map's row is in
            ball_done.wait(10)
            for _ in range(100):
                if (tmp_path / "run" / "results" / "ball_map.json").is_file():
                    break
                threading.Event().wait(0.1)
            raise KeyboardInterrupt
        ball_done.set()
        return ResultRow(name=job.name, status="ok", params=job.params)

    monkeypatch.setattr(parent, "run_plugin", fake)
    with pytest.raises(KeyboardInterrupt):
        _run({"ball_map": hp.BallMap, "costly_map": hp.CostlyMap}, captures_dir, tmp_path / "run", 2)
    assert json.loads((tmp_path / "run" / "run.json").read_text())["interrupted"] is True
    assert (tmp_path / "run" / "report.md").is_file()  # the finished row is reported
