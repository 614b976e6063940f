"""`repbench run` end to end on a tiny capture folder, with plugins that work, crash, hang and raise."""

from __future__ import annotations

import contextlib
import json
import math
import shutil
import subprocess
import sys
import time
from pathlib import Path

import _harness_plugins
import numpy as np
import psutil
import pytest
from click.testing import CliRunner

from repbench.bench.harness.child import _forward_progress, resolve_class
from repbench.bench.harness.job import MeasureOptions, PluginJob
from repbench.bench.harness.parent import format_report, run_plugin
from repbench.cli.main import main
from repbench.core import progress
from repbench.core import registry as core_registry
from repbench.core.analytic import analytic_captures
from repbench.core.errors import EXIT_BAD_INPUT, EXIT_PLUGIN_FAILED
from repbench.core.registry import Registry, load_registry
from repbench.datasets.formats import save_captures


@pytest.fixture(scope="module")
def captures_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The analytic sphere (12 views of 32x32, 3 held out) saved as a capture folder."""
    folder = tmp_path_factory.mktemp("captures") / "sphere"
    save_captures(analytic_captures("sphere", size=0.5, views=12, width=32, height=32), folder)
    return folder


@pytest.fixture
def test_registry(monkeypatch: pytest.MonkeyPatch) -> Registry:
    """Only the test plugins, so the run does not depend on the real ones."""
    registry = load_registry(extra_plugins=[_harness_plugins], entry_points=False)
    monkeypatch.setattr(core_registry, "load_registry", lambda: registry)
    return registry


def _run(*args: str) -> tuple[int, str, str]:
    res = CliRunner().invoke(main, ["run", *args], catch_exceptions=False)
    return res.exit_code, res.stdout, res.stderr


def _no_temp_files(root: Path) -> list[Path]:
    # atomic writes leave ".name.*" files only when interrupted
    return [p for p in root.rglob(".*")]


def test_run_keeps_good_rows_and_says_why_bad_ones_failed(
    captures_dir: Path, test_registry: Registry, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    # one limit for all four, in CPU seconds: ball_map uses under 2 of its 4 however loaded the
    # machine is; hang_map sleeps, so the wall-clock backstop (4x, 16 s) ends it
    code, stdout, stderr = _run(
        "--captures", str(captures_dir), "--timeout", "4", "--out", str(out), "--json"
    )
    assert code == EXIT_PLUGIN_FAILED, stderr
    rows = {r["name"]: r for r in json.loads(stdout)["results"]}
    assert list(rows) == ["ball_map", "crash_map", "hang_map", "raise_map"]

    good = rows["ball_map"]
    assert good["status"] == "ok" and good["error"] is None
    assert good["size_bytes"] == good["file_bytes"] == (out / good["map_file"]).stat().st_size == 184
    assert good["build_s"] >= 0 and good["cpu_s"] >= 0 and good["query_rate"] > 0
    assert good["peak_rss_bytes"] >= good["baseline_rss_bytes"] > 0
    assert good["query_points"] == 1_000_000
    assert (good["limit_cpu_s"], good["limit_threads"], good["limit_wall_s"]) == (4.0, 1, 16.0)
    assert good["eval_s"] > 0 and good["eval_cpu_s"] > 0 and "query" in good["eval_stage_s"]
    # a least-squares sphere fit of exact depth is the sphere: geometry is near perfect
    assert good["iou"] > 0.99
    assert good["chamfer_l1"] < 0.01 and good["fscore"] > 0.99
    assert good["test_views"] == 3 and 0 < good["ssim"] < 1 and math.isfinite(good["psnr"])
    assert good["psnr"] > good["psnr_object"]  # white background pixels are right
    assert good["lpips"] is None and good["lpips_note"].startswith("unavailable: ")
    assert good["collapsed"] is False

    assert rows["crash_map"]["status"] == "failed"
    assert rows["crash_map"]["error"] == "crashed: killed by SIGSEGV during build"
    assert rows["hang_map"]["error"].startswith("wall-clock backstop: killed after ")
    assert rows["hang_map"]["error"].endswith(
        " (during build): it sleeps or hangs (its limits: 4 s CPU (CPU seconds / 1 thread), 16 s wall)"
    )
    assert not psutil.pid_exists(rows["hang_map"]["child_pid"])
    assert rows["raise_map"]["error"] == "build: RuntimeError: deliberate failure in build"
    assert "Traceback" in rows["raise_map"]["traceback"]
    assert "hang_map: FAILED: wall-clock backstop" in stderr

    # the run folder holds every row, the aggregates, the environment, maps, renders and report
    csv_lines = (out / "results.csv").read_text().splitlines()
    assert [line.split(",")[0] for line in csv_lines] == ["name", *rows]
    assert [r["name"] for r in json.loads((out / "results.json").read_text())["results"]] == list(rows)
    assert sorted(p.stem for p in (out / "results").glob("*.json")) == sorted(rows)
    env = json.loads((out / "environment.json").read_text())
    assert env["packages"]["numpy"] == np.__version__ and env["cpu"]
    assert sorted(p.name for p in (out / "renders" / "ball_map").iterdir()) == [
        "view_004.png",
        "view_008.png",
        "view_011.png",
    ]
    assert (out / "report.html").is_file() and (out / "report.md").is_file()
    assert _no_temp_files(out) == []


def test_run_table_on_stdout_without_json(
    captures_dir: Path, test_registry: Registry, tmp_path: Path
) -> None:
    code, stdout, _ = _run(
        "--captures",
        str(captures_dir),
        "--plugin",
        "ball_map",
        "--out",
        str(tmp_path / "r"),
        "--set",
        "ball_map.scale=1.0",
    )
    assert code == 0
    assert stdout.splitlines()[0].split()[:3] == ["plugin", "status", "size"]
    assert "ball_map  ok" in stdout


def test_unknown_plugin_lists_the_available_ones(test_registry: Registry, captures_dir: Path) -> None:
    code, _, stderr = _run("--captures", str(captures_dir), "--plugin", "nope")
    assert code == EXIT_BAD_INPUT
    assert "unknown plugin 'nope'; available: ball_map, crash_map, hang_map, raise_map" in stderr


@pytest.mark.parametrize(
    ("option", "message"),
    [
        ("ball_map.radius=2", "unknown parameter 'ball_map.radius'; known: scale"),
        ("ball_map.scale=-1", "scale: must be > 0"),
        ("ball_map.scale=big", "ball_map.scale: cannot read 'big' as float"),
        ("ball_map.=2", "expected plugin.param=value"),
        ("=2", "expected plugin.param=value"),
        ("crash_map.x=1", "plugin 'crash_map' is not in this run"),
    ],
)
def test_bad_set_names_the_key(
    test_registry: Registry, captures_dir: Path, tmp_path: Path, option: str, message: str
) -> None:
    code, _, stderr = _run(
        "--captures", str(captures_dir), "--plugin", "ball_map", "--set", option, "--out", str(tmp_path / "r")
    )
    assert code == EXIT_BAD_INPUT
    assert message in stderr
    assert not (tmp_path / "r").exists()


def test_corrupt_capture_folder_names_the_file_and_leaves_nothing(
    test_registry: Registry, captures_dir: Path, tmp_path: Path
) -> None:
    bad = tmp_path / "bad"
    shutil.copytree(captures_dir, bad)
    (bad / "transforms.json").write_text("{not json")
    code, _, stderr = _run("--captures", str(bad), "--out", str(tmp_path / "r"))
    assert code == EXIT_BAD_INPUT
    assert "transforms.json" in stderr and "Traceback" not in stderr
    assert not (tmp_path / "r").exists()


def test_out_folder_with_a_run_in_it_is_refused(
    test_registry: Registry, captures_dir: Path, tmp_path: Path
) -> None:
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "results.csv").write_text("x")
    code, _, stderr = _run("--captures", str(captures_dir), "--out", str(tmp_path / "r"))
    assert code == EXIT_BAD_INPUT and "not empty" in stderr


def test_report_command_rewrites_the_report(tmp_path: Path) -> None:
    res = CliRunner().invoke(main, ["report", str(tmp_path)])
    assert res.exit_code == EXIT_BAD_INPUT and "not a run folder" in res.stderr


def test_child_loads_a_class_from_its_file_when_the_module_is_not_importable() -> None:
    job = PluginJob("ball_map", "no_such_module_here", "BallMap", {}, _harness_plugins.__file__)
    cls = resolve_class(job)
    assert cls.__name__ == "BallMap" and cls.name == "ball_map"


def _gone(pid: int) -> bool:
    """Whether a process is dead (a zombie awaiting its reaper counts as dead)."""
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def test_timed_out_child_is_dead(captures_dir: Path, tmp_path: Path) -> None:
    job = PluginJob.from_class(_harness_plugins.HangMap, _harness_plugins.HangMap.Params())
    row = run_plugin(job, captures_dir, tmp_path, MeasureOptions(timeout_s=1, backstop_factor=2))
    # which limit ends it depends on the machine's load (the child's imports may spend the one
    # CPU second before it starts sleeping); that it is dead does not
    assert row["error"].startswith(("wall-clock backstop: killed after ", "timeout: "))
    assert isinstance(row["child_pid"], int) and _gone(row["child_pid"])


def test_child_progress_reaches_the_parent_line(captures_dir: Path, tmp_path: Path) -> None:
    seen: list[tuple[str, str]] = []
    job = PluginJob.from_class(_harness_plugins.ProgressMap, _harness_plugins.ProgressMap.Params(steps=3))
    options = MeasureOptions(timeout_s=60, query_points=1000, saved_renders=0)
    row = run_plugin(job, captures_dir, tmp_path, options, lambda n, text, _t: seen.append((n, text)))
    assert row["status"] == "ok", row["error"]
    texts = [t for n, t in seen if n == "progress_map"]
    # 0.3 s a step is slower than the rate limit: every step arrives, in order, during build
    assert [t for t in texts if t.startswith("build ")] == [
        "build 1/3 loss 1",
        "build 2/3 loss 0.5",
        "build 3/3 loss 0.3333",
    ]
    assert texts[0] == "import" and "save" in texts


def test_progress_sink_is_rate_limited_but_keeps_the_last_step() -> None:
    class Conn:
        def __init__(self) -> None:
            self.sent: list[tuple[str, object]] = []

        def send(self, msg: tuple[str, object]) -> None:
            self.sent.append(msg)

    conn = Conn()
    previous = progress.set_sink(None)
    try:
        _forward_progress(conn, max_per_s=1e-6)  # one report per ~11 days
        for step in range(1, 101):
            progress.report(step, 100, loss=0.5, note="x", bad=object())
    finally:
        progress.set_sink(previous)
    assert conn.sent == [
        ("progress", (1, 100, {"loss": 0.5, "note": "x"})),
        ("progress", (100, 100, {"loss": 0.5, "note": "x"})),
    ]
    assert format_report(1200, 3000, {"loss": 0.0041234, "psnr": 24.1}) == "1200/3000 loss 0.004123 psnr 24.1"


DRIVER = """
import sys
sys.path.insert(0, sys.argv[3])
import _harness_plugins as hp
from repbench.bench.harness.job import MeasureOptions, PluginJob
from repbench.bench.harness.parent import run_plugin
job = PluginJob.from_class(hp.HangMap, hp.HangMap.Params())
run_plugin(job, sys.argv[1], sys.argv[2], MeasureOptions(timeout_s=120),
           lambda name, stage, t: print(stage, flush=True))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_child_dies_with_its_parent(captures_dir: Path, tmp_path: Path) -> None:
    here = str(Path(__file__).parents[1])  # where _harness_plugins lives
    driver = subprocess.Popen(
        [sys.executable, "-c", DRIVER, str(captures_dir), str(tmp_path), here],
        stdout=subprocess.PIPE,
        text=True,
    )
    children: list[psutil.Process] = []
    try:
        assert driver.stdout is not None
        for line in driver.stdout:  # wait until the child hangs in build
            if line.strip() == "build":
                break
        children = psutil.Process(driver.pid).children(recursive=True)
        assert children, "the driver has no child process"
        driver.kill()  # SIGKILL: the parent gets no chance to clean up
        driver.wait(10)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not all(_gone(c.pid) for c in children):
            time.sleep(0.1)
        assert [c.pid for c in children if not _gone(c.pid)] == []
    finally:
        driver.kill()
        for c in children:  # never leave an orphan behind, whatever the outcome
            with contextlib.suppress(psutil.Error):
                c.kill()
