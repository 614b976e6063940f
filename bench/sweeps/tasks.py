"""What a sweep hands an executor and gets back: a `Task` per run, failed rows, the executor type.

Kept apart from `executors` so that the Ray executor (`ray_executor`) and the executor choice
(`executors.executor_for`) both import it without importing each other.
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from repbench.core.errors import InputError


@dataclass(frozen=True)
class Task:
    """One run to do: its id, factors, the harness job and its run folder."""

    run_id: str
    factors: dict[str, Any]
    job: Any
    run_dir: Path


# called as run(tasks, captures_dir, options, workers, memory_limit_bytes)
Executor = Callable[..., Generator[tuple[Task, dict[str, Any]], None, None]]


RAY_MISSING = "--executor ray needs Ray, an optional extra: pip install 'repbench[ray]'"


def import_ray() -> Any:
    """Import ray or raise InputError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise InputError(RAY_MISSING) from None
    return ray


def failed_row(task: Task, error: str) -> dict[str, Any]:
    """The row of a run that ended without a harness row."""
    return {
        "name": task.job.name,
        "params": task.job.params,
        "status": "failed",
        "stage": None,
        "error": error,
    }
