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

from collections.abc import Generator
from pathlib import Path
from typing import Any

from repbench.bench.harness.pool import kill_spawned_children, run_in_threads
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
    from repbench.bench.harness.parent import run_plugin

    def call(t: Task) -> dict[str, Any]:
        return dict(
            run_plugin(t.job, captures_dir, t.run_dir, options, memory_limit_bytes=memory_limit_bytes)
        )

    runs = run_in_threads(tasks, call, workers)
    try:
        for task, row in runs:
            if isinstance(row, Exception):
                row = failed_row(task, f"sweep: {type(row).__name__}: {row}")
            yield task, row
    finally:
        runs.close()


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
