"""Per-run time limits: CPU seconds per thread, a wall-clock backstop, declared costs.

The CPU-limit tests run the child's build beside busy loops pinned to the same core as it, so
its wall time is several times its CPU time whatever the machine's size: a limit that counted
wall seconds would kill the build that is within its CPU limit.
"""

from __future__ import annotations

import contextlib
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import _harness_plugins as hp
import psutil
import pytest

from repbench.bench.harness.job import (
    DEFAULT_TIMEOUT_S,
    EXPECTED_COST_FACTOR,
    WALL_BACKSTOP_FACTOR,
    MeasureOptions,
    PluginJob,
    TimeLimit,
    result_options,
    time_limit,
)
from repbench.bench.harness.parent import POLL_S, run_plugin
from repbench.core.analytic import analytic_captures
from repbench.core.errors import InputError
from repbench.core.params import RepParams, param
from repbench.core.resources import Resources
from repbench.datasets.formats import save_captures

# little to measure after the build: the limits, not the metrics, are under test
LIGHT = {"query_points": 1000, "surface_points": 200, "gt_points": 200, "saved_renders": 0}
HOGS = 2  # busy loops beside the child on its core: it gets at most a third of that core

needs_affinity = pytest.mark.skipif(
    not hasattr(os, "sched_setaffinity"), reason="pinning to one core needs sched_setaffinity (Linux)"
)


@pytest.fixture(scope="module")
def captures_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The analytic sphere, 12 views of 40x32 (3 held out), as a capture folder."""
    folder = tmp_path_factory.mktemp("captures") / "sphere"
    save_captures(analytic_captures("sphere", size=0.5, views=12, width=40, height=32), folder)
    return folder


class BusyCore:
    """From the build on, the harness child shares one core with `hogs` busy loops.

    Pass `progress` to `run_plugin`: when the child enters "build", this process, the child
    and the loops (which inherit it) are pinned to one core, so the start and the imports run
    at the machine's speed and the build at a third of a core or less. `close` kills the loops
    and restores this process's cores.
    """

    def __init__(self, hogs: int = HOGS) -> None:
        self.hogs = hogs
        self.before = os.sched_getaffinity(0)
        self.core = {min(self.before)}
        self.procs: list[subprocess.Popen[bytes]] = []

    def progress(self, name: str, text: str, elapsed: float) -> None:
        if text != "build" or self.procs:
            return
        os.sched_setaffinity(0, self.core)
        for child in psutil.Process().children(recursive=True):
            with contextlib.suppress(psutil.Error):
                child.cpu_affinity(sorted(self.core))
        for _ in range(self.hogs):
            self.procs.append(subprocess.Popen([sys.executable, "-c", "while True: pass"]))

    def close(self) -> None:
        for p in self.procs:
            p.kill()
        for p in self.procs:
            p.wait(10)
        os.sched_setaffinity(0, self.before)


@contextlib.contextmanager
def busy_core() -> Iterator[BusyCore]:
    busy = BusyCore()
    try:
        yield busy
    finally:
        busy.close()


def _burn(cpu_s: float) -> PluginJob:
    return PluginJob.from_class(hp.BurnMap, hp.BurnMap.Params(cpu_s=cpu_s))


def _used(error: str) -> tuple[float, float]:
    """(CPU seconds, wall seconds) a timeout's error says were used."""
    m = re.fullmatch(r"timeout: ([\d.]+) CPU s used of its [\d.]+ s limit \(CPU seconds / 1 thread\), "
                     r"wall ([\d.]+) s \(during [a-z ]+\)", error)  # fmt: skip
    assert m is not None, error
    return float(m.group(1)), float(m.group(2))


@needs_affinity
def test_a_build_within_its_cpu_limit_survives_a_busy_core(captures_dir: Path, tmp_path: Path) -> None:
    # 1.2 CPU s of build plus 0.6-1 of imports, capture loading and measurements, within 3;
    # at a third of a core or less the build alone takes 3.6 s of wall or more, beyond the CPU
    # limit. The backstop is widened so that other load on the machine cannot end it either.
    options = MeasureOptions(timeout_s=3.0, backstop_factor=10, **LIGHT)
    with busy_core() as busy:
        row = run_plugin(_burn(1.2), captures_dir, tmp_path, options, busy.progress)
    assert row["status"] == "ok", row["error"]
    assert len(busy.procs) == HOGS
    assert row["cpu_s"] >= 1.2
    # the point of the test: its wall time alone would have been over the limit
    assert row["build_s"] > row["limit_cpu_s"] == 3.0
    assert row["limit_wall_s"] == 30.0 and row["limit_threads"] == 1


@needs_affinity
def test_a_build_over_its_cpu_limit_is_killed_near_the_limit(captures_dir: Path, tmp_path: Path) -> None:
    # 8 CPU s of build against a 2 s limit: killed in build, once the CPU counted reaches 2 s
    # (and not later: a limit read as minutes would let the build finish)
    options = MeasureOptions(timeout_s=2.0, backstop_factor=10, **LIGHT)
    with busy_core() as busy:
        row = run_plugin(_burn(8.0), captures_dir, tmp_path, options, busy.progress)
    assert row["status"] == "failed" and row["stage"] == "build", row["error"]
    assert len(busy.procs) == HOGS
    cpu, wall = _used(row["error"])
    # the parent samples every POLL_S; on a third of a core a few polls add little CPU
    assert 2.0 <= cpu <= 2.0 + 5 * POLL_S
    assert wall < row["limit_wall_s"]
    assert row["child_cpu_s"] < 8.0  # it never finished burning
    assert not psutil.pid_exists(row["child_pid"]) or psutil.Process(row["child_pid"]).status() == "zombie"


def test_a_build_that_sleeps_is_ended_by_the_wall_backstop(captures_dir: Path, tmp_path: Path) -> None:
    # a 20 s sleep in build: no CPU, so only the backstop (2x the 2.5 s limit here; the default
    # factor is checked with the default limits) ends it, long before the sleep would (a
    # backstop read as minutes lets the build finish). The stage it was in when the backstop
    # came depends on the machine's load (importing and loading take seconds then).
    options = MeasureOptions(timeout_s=2.5, backstop_factor=2, **LIGHT)
    job = PluginJob.from_class(hp.SleepMap, hp.SleepMap.Params(sleep_s=20.0))
    row = run_plugin(job, captures_dir, tmp_path, options)
    assert row["status"] == "failed", "the backstop did not end the sleep"
    m = re.fullmatch(
        r"wall-clock backstop: killed after ([\d.]+) s wall, ([\d.]+) CPU s \(during [a-z ]+\): it "
        r"sleeps or hangs \(its limits: 2.5 s CPU \(CPU seconds / 1 thread\), 5 s wall\)",
        row["error"],
    )
    assert m is not None, row["error"]
    assert 5.0 <= float(m.group(1)) < 5.0 + 2.0 and float(m.group(2)) < 2.5
    assert row["limit_wall_s"] == 5.0
    assert not psutil.pid_exists(row["child_pid"]) or psutil.Process(row["child_pid"]).status() == "zombie"


def test_the_default_limit_follows_the_declared_cost() -> None:
    quick = MeasureOptions.for_profile("quick")
    job = PluginJob.from_class(hp.CostlyMap, hp.CostlyMap.Params())
    assert job.expected_cpu_s == {"smoke": 150.0, "quick": 600.0} and job.threads == 1
    # 3 x 600 CPU s on one thread is over the profile's 900
    assert time_limit(job, quick) == TimeLimit(cpu_s=1800.0, threads=1, wall_s=7200.0)
    # smoke: 3 x 150 = 450 is over 300
    assert time_limit(job, MeasureOptions.for_profile("smoke")).cpu_s == 450.0  # type: ignore[union-attr]
    # on 4 threads the same total cost is 150 s per thread: the profile's 900 holds
    four = PluginJob.from_class(hp.CostlyMap, hp.CostlyMap.Params(threads=4))
    assert four.threads == 4
    assert time_limit(four, quick) == TimeLimit(cpu_s=900.0, threads=4, wall_s=3600.0)
    # a --timeout is the limit as given, whatever the plugin declares
    assert time_limit(job, MeasureOptions.for_profile("quick", 50.0)) == TimeLimit(50.0, 1, 200.0)
    # a plugin that declares nothing gets the profile's default
    ball = PluginJob.from_class(hp.BallMap, hp.BallMap.Params())
    for profile, seconds in DEFAULT_TIMEOUT_S.items():
        got = time_limit(ball, MeasureOptions.for_profile(profile))
        assert got == TimeLimit(seconds, 1, WALL_BACKSTOP_FACTOR * seconds)
    assert time_limit(ball, MeasureOptions(timeout_s=None)) is None
    assert EXPECTED_COST_FACTOR == 3.0
    # the limits bound a run but do not decide its result: a sweep's config leaves them out
    assert result_options(quick) == result_options(MeasureOptions.for_profile("smoke", 7.0))


def test_the_threads_divisor_is_the_ray_executors_cpus() -> None:
    @dataclass(frozen=True)
    class P(RepParams):
        threads: int = param(0, "Threads.", ge=0)

    class Wide(hp.BallMap):
        Params = P
        resources = Resources(cpus=3)

    assert PluginJob.from_class(Wide, P()).threads == 3  # threads=0: the class's cpus
    assert PluginJob.from_class(Wide, P(threads=2)).threads == 2
    assert PluginJob.from_class(hp.BallMap, hp.BallMap.Params()).threads == 1


@pytest.mark.parametrize(
    ("costs", "message"),
    [
        (
            {"quick": 0},
            r"costly_map.expected_cpu_s\['quick'\] must be a finite number of CPU seconds > 0, got 0",
        ),
        ({"quick": "10"}, r"expected_cpu_s\['quick'\] must be a finite number .* got '10'"),
        ({"quick": float("inf")}, r"got inf"),
        ({"quick": True}, r"got True"),
        ({"fast": 10.0}, r"costly_map.expected_cpu_s: unknown profile 'fast'; known: smoke, quick, paper"),
        ([("quick", 10.0)], r"must be a mapping \{profile: CPU seconds\}"),
    ],
)
def test_a_bad_declared_cost_is_named(costs: Any, message: str) -> None:
    class Bad(hp.CostlyMap):
        expected_cpu_s: ClassVar[Any] = costs

    with pytest.raises(InputError, match=message):
        PluginJob.from_class(Bad, Bad.Params())


def test_the_row_records_its_limits_and_evaluation_seconds(captures_dir: Path, tmp_path: Path) -> None:
    options = MeasureOptions.for_profile("smoke", **LIGHT)
    row = run_plugin(
        PluginJob.from_class(hp.CostlyMap, hp.CostlyMap.Params()), captures_dir, tmp_path, options
    )
    assert row["status"] == "ok", row["error"]
    assert (row["limit_cpu_s"], row["limit_threads"], row["limit_wall_s"]) == (450.0, 1, 1800.0)
    stages = row["eval_stage_s"]
    assert list(stages) == ["query", "occupancy", "render", "surface"]
    assert all(s >= 0 for s in stages.values())
    assert row["eval_s"] >= sum(stages.values()) * 0.99 and row["eval_cpu_s"] >= 0


@pytest.mark.parametrize(("command", "what"), [("run", "plugin"), ("sweep", "run")])
def test_help_states_both_limits(command: str, what: str) -> None:
    from click.testing import CliRunner

    from repbench.cli.main import main

    res = CliRunner().invoke(main, [command, "--help"], terminal_width=1000)
    assert res.exit_code == 0
    text = " ".join(res.output.split())
    assert f"CPU seconds each {what} may use, per thread it may use" in text
    assert "default: 300 smoke, 900 quick, 86400 paper, or 3x the plugin's declared expected_cpu_s" in text
    assert f"A wall-clock backstop of 4x this limit ends a {what} that sleeps or hangs" in text
