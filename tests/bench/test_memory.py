"""Each build's own peak memory, and the memory limit that turns a runaway plugin into a row."""

from __future__ import annotations

import sys
from pathlib import Path

import _harness_plugins as hp
import numpy as np
import psutil
import pytest

from repbench.bench.harness.child import RSS_METHOD_HWM, BuildMemory
from repbench.bench.harness.job import MeasureOptions, PluginJob
from repbench.bench.harness.parent import default_memory_limit_bytes, run_plugin
from repbench.core.analytic import analytic_captures
from repbench.datasets.formats import save_captures

MB = 1_000_000
linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="VmHWM is Linux's")
# the measurements a limit test needs: no million-point query, no saved renders
LIGHT = MeasureOptions(timeout_s=120, query_points=1000, surface_points=500, gt_points=500, saved_renders=0)


@pytest.fixture(scope="module")
def captures_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("captures") / "sphere"
    save_captures(analytic_captures("sphere", size=0.5, views=12, width=32, height=32), folder)
    return folder


def _run(cls: type, tmp_path: Path, captures_dir: Path, limit: int | None = None, **params: object) -> dict:
    job = PluginJob.from_class(cls, cls.Params(**params))
    return run_plugin(job, captures_dir, tmp_path, LIGHT, memory_limit_bytes=limit)


def _gone(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


@linux_only
def test_build_memory_resets_the_high_water_mark() -> None:
    # a peak before start() must not count: that is the parent's size a spawned child inherits
    before = np.ones(200 * MB, np.uint8)
    del before
    memory = BuildMemory()
    baseline = memory.start()
    assert memory.method == RSS_METHOD_HWM
    assert memory.peak() - baseline < 50 * MB
    block = np.ones(200 * MB, np.uint8)
    assert memory.peak() - baseline >= 200 * MB
    del block


@linux_only
def test_a_300_mb_build_reports_300_mb_over_its_baseline(captures_dir: Path, tmp_path: Path) -> None:
    row = _run(hp.MemoryMap, tmp_path, captures_dir, megabytes=300)
    assert row["status"] == "ok", row["error"]
    assert row["rss_method"] == RSS_METHOD_HWM
    # within 1 MB of all of it: the kernel batches RSS counters per thread (64 page faults), so
    # VmRSS and VmHWM are a few hundred kB approximate
    assert row["peak_rss_bytes"] - row["baseline_rss_bytes"] >= 299 * MB


@linux_only
def test_a_small_build_reports_its_own_peak_not_the_parents(captures_dir: Path, tmp_path: Path) -> None:
    # the parent holds 400 MB while the child starts; a child's ru_maxrss would include it
    ballast = np.ones(400 * MB, np.uint8)
    try:
        row = _run(hp.MemoryMap, tmp_path, captures_dir, megabytes=0)
    finally:
        del ballast
    assert row["status"] == "ok", row["error"]
    assert 0 < row["peak_rss_bytes"] - row["baseline_rss_bytes"] < 100 * MB


def test_a_runaway_build_fails_at_the_memory_limit_and_dies(captures_dir: Path, tmp_path: Path) -> None:
    row = _run(hp.RunawayMap, tmp_path, captures_dir, limit=768 * 2**20)
    assert row["status"] == "failed" and row["stage"] == "build"
    assert row["error"].startswith("memory limit of 0.75 GiB exceeded: killed at "), row["error"]
    assert row["memory_limit_bytes"] == 768 * 2**20
    assert _gone(row["child_pid"])


def test_a_build_under_the_memory_limit_is_measured(captures_dir: Path, tmp_path: Path) -> None:
    row = _run(hp.MemoryMap, tmp_path, captures_dir, limit=700 * MB, megabytes=100)
    assert row["status"] == "ok", row["error"]
    assert row["child_peak_rss_bytes"] < 700 * MB


def test_default_memory_limit_is_three_quarters_of_the_machine() -> None:
    assert default_memory_limit_bytes() == int(psutil.virtual_memory().total * 0.75)
    assert default_memory_limit_bytes(0.5) == int(psutil.virtual_memory().total * 0.5)
