"""Progress reports from inside a long build, for whoever is listening.

A plugin whose build takes minutes (a NeRF's training loop) calls `report` now and then; by
default nothing listens and the call costs a function lookup. The harness installs a sink in
its child process that forwards each report to the parent's progress line, so a user sees
"step 1200/3000 loss 0.0041 psnr 24.1" instead of one unchanging line.

    from repbench.core.progress import report

    for step in range(steps):
        ...
        if step % 50 == 0:
            report(step, steps, loss=loss, psnr=train_psnr)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

Sink = Callable[[int, int, dict[str, Any]], None]

_sink: Sink | None = None


def set_sink(sink: Sink | None) -> Sink | None:
    """Install `sink(done, total, info)` as the listener; returns the previous one (or None)."""
    global _sink
    previous, _sink = _sink, sink
    return previous


def report(done: int, total: int, **info: Any) -> None:
    """Tell the listener, if any, that `done` of `total` units of work are finished.

    `info` holds a few scalars worth showing (e.g. loss=0.004, psnr=24.1); keep it small, since
    it may cross a process boundary on every call.
    """
    if _sink is not None:
        _sink(int(done), int(total), info)
