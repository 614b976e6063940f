"""Executors of a sweep: where and how many of its runs build at once.

An executor is called as `run(tasks, captures_dir, options, workers, memory_limit_bytes)` and
yields `(task, row)` as runs finish; closing the generator early (an interrupt) stops the runs
not yet finished.

    local: a thread pool of `workers` threads, each calling `run_plugin`. Each run already
        spawns its own child process, so the threads only wait on pipes: this is a process pool
        in effect, without pickling the harness's parent side.
    ray: one Ray task per run (`ray_executor`), with the plugin's `resources` as its
        `num_cpus` / `num_gpus` / `memory`, and `ray.wait` to write each result as it finishes.
        The capture set goes to the tasks by value through Ray's object store and each run's
        files come back by value, so the nodes need no shared filesystem; the plugin must be
        importable on every node (the same repbench installed there, which the driver checks).
        Ray is the optional extra `pip install 'repbench[ray]'`.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Generator
from pathlib import Path
from typing import Any

from repbench.bench.sweeps.tasks import RAY_MISSING, Executor, Task, failed_row, import_ray
from repbench.core.errors import InputError

__all__ = [
    "RAY_MISSING",
    "Executor",
    "Task",
    "executor_for",
    "failed_row",
    "import_ray",
    "kill_spawned_children",
    "local_executor",
]


def local_executor(
    tasks: list[Task], captures_dir: Path, options: Any, workers: int, memory_limit_bytes: int | None
) -> Generator[tuple[Task, dict[str, Any]], None, None]:
    """Run tasks on `workers` threads, each calling `run_plugin` (which spawns the real child).

    Every run gets `memory_limit_bytes` (None: no limit).

    Yields (task, row) as runs finish. Closing the generator early (an interrupt) cancels the
    queued runs and kills the children this process spawned, so no build outlives the sweep.
    """
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    from repbench.bench.harness.parent import run_plugin

    started = time.time()
    pool = ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="repbench-sweep")
    futures = {
        pool.submit(
            run_plugin, t.job, captures_dir, t.run_dir, options, memory_limit_bytes=memory_limit_bytes
        ): t
        for t in tasks
    }
    clean = False
    try:
        pending = set(futures)
        while pending:
            # a timeout keeps the main thread responsive to Ctrl-C
            done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            for fut in done:
                task = futures[fut]
                try:
                    row = fut.result()
                except Exception as exc:  # run_plugin never raises for plugin faults; this is ours
                    row = failed_row(task, f"sweep: {type(exc).__name__}: {exc}")
                yield task, row
        clean = True
    finally:
        if not clean:
            for fut in futures:
                fut.cancel()
            kill_spawned_children(started)
        pool.shutdown(wait=True, cancel_futures=True)


def kill_spawned_children(since: float) -> list[int]:
    """Kill this process's multiprocessing-spawn children started after `since` (and theirs).

    Only children whose command line is multiprocessing's `spawn_main` are touched (the
    harness's build processes), never the resource tracker or anything else.

    Returns:
        The pids killed.
    """
    import psutil

    killed: list[int] = []
    for child in psutil.Process().children():
        with contextlib.suppress(psutil.Error):
            if child.create_time() + 1.0 < since or "spawn_main" not in " ".join(child.cmdline()):
                continue
            tree = [child, *child.children(recursive=True)]
            for p in tree:
                with contextlib.suppress(psutil.Error):
                    p.kill()
                    killed.append(p.pid)
    return killed


def executor_for(executor: str | Executor, address: str | None = None) -> Executor:
    """The executor a sweep runs on: "local", "ray" (`address`: see `make_ray_executor`) or a callable.

    Raises:
        InputError: an unknown name, or "ray" without Ray installed (before any folder is made).
    """
    if not isinstance(executor, str):
        return executor
    if executor == "ray":
        import_ray()
        from repbench.bench.sweeps.ray_executor import make_ray_executor

        return make_ray_executor(address)
    if executor == "local":
        return local_executor
    raise InputError(f"unknown executor {executor!r}; choose local or ray")
