"""Several plugin runs at once: a pool of threads, each waiting on its own child process.

`run_plugin` spawns the real child and then only polls it, so a thread per concurrent run is a
process pool in effect, without pickling the harness's parent side. Used by `repbench run
--workers N` and by a sweep's local executor.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Generator, Sequence
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from typing import TypeVar

T = TypeVar("T")
R = TypeVar("R")


def run_in_threads(
    items: Sequence[T], call: Callable[[T], R], workers: int
) -> Generator[tuple[T, R | Exception], None, None]:
    """Call `call(item)` for every item on `workers` threads, started in the items' order.

    Yields (item, result) as calls finish, or (item, exception) for a call that raised.
    Closing the generator early (an interrupt) cancels the calls not started and kills the
    build children this process spawned since the first call, so no build outlives its caller.
    """
    started = time.time()
    pool = ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="repbench-run")
    futures = {pool.submit(call, item): item for item in items}
    clean = False
    try:
        pending = set(futures)
        while pending:
            # a timeout keeps the main thread responsive to Ctrl-C
            done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            for fut in done:
                try:
                    yield futures[fut], fut.result()
                except Exception as exc:  # run_plugin never raises for plugin faults; this is ours
                    yield futures[fut], exc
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
