"""The one sweep loop: every sweep kind (grid, noise, scaling) is a list of levels run through it.

A level is one capture folder and the runs on it: the grid sweep has one level (its capture),
the noise sweep one per noise level, the scaling sweep one per (views, size) setting. The kind
says what its levels are (`Level`) and what its folder's sweep.json holds; `run_levels` does
the rest, the same for all: the folder's lock, the runs already finished (skipped, failed ones
again with `retry_failed`), the executor, each row written as it arrives (`record_results`),
the tables refreshed after each row and once at the end, and a Ctrl-C that keeps what
finished (`SweepInterrupted`).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Generator, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from repbench.bench.results import ResultRow
from repbench.bench.sweep_folder import SweepFolder, run_status
from repbench.bench.sweeps.tasks import Executor, Task

# the version of a sweep folder's sweep.json, the same for every kind
FORMAT_VERSION = 1

Event = Callable[[str, dict[str, Any]], None]


class SweepInterrupted(Exception):
    """The sweep stopped early (Ctrl-C); the finished runs are saved.

    Attributes:
        left: the run ids not finished.
        folder: the sweep folder (run again to finish).
    """

    def __init__(self, left: list[str], folder: Path) -> None:
        super().__init__(f"interrupted: {len(left)} run(s) left in {folder}")
        self.left = left
        self.folder = folder


@dataclass
class SweepResult:
    """What one sweep call did.

    Attributes:
        folder: the sweep folder.
        rows: every finished row in the folder (this call's and earlier ones).
        ran: run ids run by this call.
        skipped: run ids already finished.
    """

    folder: Path
    rows: list[ResultRow]
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class Run:
    """One run of a sweep: its id (the row's file name), its factors and the plugin job."""

    run_id: str
    factors: dict[str, Any]
    job: Any  # a harness PluginJob


@dataclass(frozen=True)
class Level:
    """One capture of a sweep and the runs on it.

    Attributes:
        runs: every run of this level, finished or not (the loop skips the finished).
        captures: gives the level's capture folder; called only when one of its runs is due
            (a scaling setting renders its capture then).
        facts: gives, from that folder, the constant `baselines` the runs' status is judged
            against and the `extra` fields every row of the level carries.
        event: (kind, data) sent to `on_event` before the level's runs, or None.
    """

    runs: Sequence[Run]
    captures: Callable[[], Path]
    facts: Callable[[Path], tuple[Mapping[str, float], Mapping[str, Any]]]
    event: tuple[str, dict[str, Any]] | None = None


def run_levels(
    folder: SweepFolder,
    info: Callable[[], dict[str, Any]],
    levels: Sequence[Level],
    options: Any,
    run: Executor,
    *,
    refresh: Callable[[Mapping[str, Any]], object],
    workers: int | None = None,
    retry_failed: bool = False,
    on_event: Event | None = None,
    memory_limit_bytes: int | None = None,
) -> SweepResult:
    """Run every level's unfinished runs in `folder`, level by level, under the folder's lock.

    Args:
        folder: the sweep folder (its path checked by the caller).
        info: gives this sweep's sweep.json, called under the lock (a kind may merge it with
            the folder's); `SweepFolder.open` refuses a folder of another sweep.
        levels: the levels in order.
        options: the harness's `MeasureOptions`.
        run: the executor (`executors.executor_for`).
        refresh: writes the folder's tables from the opened sweep.json; after each row and
            once at the end.
        workers: runs at a time; None: the cores.
        retry_failed: run again the runs whose row says failed.
        on_event: "start" ({"folder", "todo", "skipped"}), a level's own `event`, and "row"
            ({"row", "done", "total"}).
        memory_limit_bytes: each run's memory limit (`run_plugin`); None: no limit.

    Raises:
        InputError: another sweep running in the folder, or a folder of another sweep.
        SweepInterrupted: on KeyboardInterrupt, after saving what finished.
    """
    with folder.locked():
        opened = folder.open(info())
        todo, skipped = _pending(levels, folder, retry_failed)
        tasks = [_task(r, folder) for runs in todo for r in runs]
        if on_event:
            on_event("start", {"folder": folder.root, "todo": [t.run_id for t in tasks], "skipped": skipped})
        n_workers = workers if workers else (os.cpu_count() or 1)
        ran: list[str] = []
        for level, runs in zip(levels, todo, strict=True):
            if not runs:
                continue  # no executor for nothing to do (a Ray executor would start a cluster)
            if on_event and level.event is not None:
                on_event(*level.event)
            captures_dir = Path(level.captures()).resolve()
            baselines, extra = level.facts(captures_dir)
            batch = [_task(r, folder) for r in runs]
            results = run(batch, captures_dir, options, n_workers, memory_limit_bytes)
            record_results(results, tasks, folder, baselines, ran=ran, total=len(tasks), on_event=on_event,
                           refresh=lambda: refresh(opened), extra=extra)  # fmt: skip
        refresh(opened)
        return SweepResult(folder.root, folder.read_rows(), ran, skipped)


def _pending(
    levels: Sequence[Level], folder: SweepFolder, retry_failed: bool
) -> tuple[list[list[Run]], list[str]]:
    """Each level's runs not finished in `folder`, and the ids of those that are (a failed run
    counts as finished unless `retry_failed`)."""
    done = folder.finished_ids(include_failed=not retry_failed)
    todo = [[r for r in level.runs if r.run_id not in done] for level in levels]
    return todo, [r.run_id for level in levels for r in level.runs if r.run_id in done]


def _task(run: Run, folder: SweepFolder) -> Task:
    return Task(run.run_id, dict(run.factors), run.job, folder.run_dir(run.run_id))


def runs_of(
    points: Iterable[Mapping[str, Any]],
    run_id: Callable[[Mapping[str, Any]], str],
    job_of: Callable[[Mapping[str, Any]], Any],
) -> list[Run]:
    """The runs of `points` (factor dicts): `run_id(point)` names each, `job_of(point)` gives
    its `PluginJob`."""
    return [Run(run_id(p), dict(p), job_of(p)) for p in points]


def record_results(
    results: Generator[tuple[Task, dict[str, Any]], None, None],
    tasks: Sequence[Task],
    folder: SweepFolder,
    baselines: Mapping[str, float],
    *,
    ran: list[str],
    total: int,
    refresh: Callable[[], object],
    on_event: Event | None,
    extra: Mapping[str, Any] | None = None,
) -> None:
    """Write each finished run's row as it arrives, then `refresh()` the folder's tables.

    Each row is the harness row plus `extra`, its run id, factors and `sweep_status` (judged
    against the capture's constant `baselines`). `ran` grows with the run ids written;
    `on_event("row", {"row", "done": len(ran), "total"})` follows each.

    Raises:
        SweepInterrupted: on KeyboardInterrupt, after a last refresh, naming the `tasks` left
            (the executor's stream is closed, which stops its runs).
    """
    try:
        with contextlib.closing(results):
            for task, row in results:
                row = {**row, **(extra or {}), "run_id": task.run_id, "factors": task.factors}
                row["sweep_status"] = run_status(row, baselines)
                folder.write_row(row)
                ran.append(task.run_id)
                refresh()
                if on_event:
                    on_event("row", {"row": row, "done": len(ran), "total": total})
    except KeyboardInterrupt:
        refresh()
        finished = set(ran)
        raise SweepInterrupted([t.run_id for t in tasks if t.run_id not in finished], folder.root) from None
