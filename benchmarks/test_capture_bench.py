"""Capture speed: `generate_captures` frames per second at 640x480 against 100x100.

Run: .venv/bin/python -m pytest benchmarks/test_capture_bench.py --benchmark-columns=median,rounds

Group `capture` compares the two sizes in the same run (one process: both are under
`PARALLEL_MIN_PIXELS`). Group `capture-workers` is the issue's capture, 106 views at 640x480
saved as `repbench capture` saves it, rendered by one process against `os.sched_getaffinity`
workers in the same run; extra_info has the median CPU seconds of the whole process tree
(this process, the fork server and the render workers, polled by psutil) and the CPU model.
Compare the wall times on a quiet machine: with the kernel's autogroup scheduling
(/proc/sys/kernel/sched_autogroup_enabled) a session's processes share one session's part of
a busy machine, so there the workers cannot be faster than one process. In `capture`, each round
renders `VIEWS` hemisphere views of R2D2 (the default object and path) with a small ground
truth (`GT` options: the ground truth does not depend on the image size and would hide the
rendering's cost). extra_info: `fps` (views over the median wall time of the whole
`generate_captures`, ground truth and visibility included) and `render_fps` (views over the
time from the first to the last view's progress call, median over rounds: the renderer alone),
with `megapixels_per_s`.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from repbench.bench.environment import cpu_model
from repbench.datasets.formats import save_captures
from repbench.datasets.pybullet_capture import CaptureOptions, generate_captures

VIEWS = 12
GT = {"gt_samples": 20_000, "gt_grid": 32}


@pytest.mark.parametrize(("width", "height"), [(100, 100), (640, 480)], ids=["100x100", "640x480"])
def test_capture_frames_per_second(benchmark: Any, width: int, height: int) -> None:
    benchmark.group = "capture"
    opts = CaptureOptions(views=VIEWS, width=width, height=height, **GT)  # type: ignore[arg-type]
    render_s: list[float] = []

    def capture() -> None:
        stamps: list[float] = []
        generate_captures(opts, progress=lambda done, total: stamps.append(time.perf_counter()))
        # from the first view's end to the last's: VIEWS - 1 renders
        render_s.append((stamps[-1] - stamps[0]) / (len(stamps) - 1))

    benchmark.pedantic(capture, rounds=3, iterations=1, warmup_rounds=1)
    per_view = statistics.median(render_s)
    benchmark.extra_info.update(
        views=VIEWS,
        image=[width, height],
        fps=VIEWS / benchmark.stats.stats.median,
        render_fps=1 / per_view,
        megapixels_per_s=width * height / per_view / 1e6,
    )


def _tree_cpu_seconds(fn: Callable[[], None]) -> float:
    """CPU seconds (user + system) of this process and every descendant while `fn` runs.

    The fork server's workers are not this process's children, so `RUSAGE_CHILDREN` misses
    them: a thread polls the tree every 50 ms and keeps each process's last reading (a
    worker's last < 50 ms may be missed).
    """
    import psutil

    me = psutil.Process()
    seen: dict[int, float] = {}
    done = threading.Event()

    def poll() -> None:
        while not done.wait(0.05):
            for proc in me.children(recursive=True):
                try:
                    t = proc.cpu_times()
                    seen[proc.pid] = t.user + t.system
                except psutil.Error:
                    pass

    before = me.cpu_times()
    thread = threading.Thread(target=poll, daemon=True)
    thread.start()
    try:
        fn()
    finally:
        done.set()
        thread.join()
    after = me.cpu_times()
    return (after.user + after.system) - (before.user + before.system) + sum(seen.values())


@pytest.mark.parametrize("workers", [1, None], ids=["1-process", "workers"])
def test_capture_106_views_640x480(benchmark: Any, workers: int | None) -> None:
    benchmark.group = "capture-workers"
    opts = CaptureOptions(views=106, width=640, height=480)
    cpu_s: list[float] = []

    def capture() -> None:
        with tempfile.TemporaryDirectory() as tmp:

            def run() -> None:
                save_captures(generate_captures(opts, workers=workers), Path(tmp) / "cap")

            cpu_s.append(_tree_cpu_seconds(run))

    benchmark.pedantic(capture, rounds=3, iterations=1, warmup_rounds=0)
    benchmark.extra_info.update(
        views=106,
        image=[640, 480],
        workers=workers or len(os.sched_getaffinity(0)),
        cpu_s=statistics.median(cpu_s),
        cpu_model=cpu_model(),
        load_average=os.getloadavg(),
    )
