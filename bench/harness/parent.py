"""The parent side of a plugin run: start the child, watch it, enforce the limits, make the row.

The parent hands a child process (multiprocessing "spawn": no forked torch/Open3D threads)
the plugin as a `PluginJob`, the capture folder and the run folder (`harness.child` builds
and measures). The parent stays light: it polls the child's memory and CPU time with psutil,
kills it at the time limit or the memory limit, and turns a crash (non-zero exit, a signal),
a run over its time (timeout), a runaway allocation (memory limit) or an exception
(traceback) into a failed row with the reason. While the child builds, its
`repbench.core.progress.report` calls reach the parent's progress callback through the pipe.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from repbench.bench.harness.child import child_main
from repbench.bench.harness.job import MeasureOptions, PluginJob, TimeLimit, time_limit
from repbench.bench.results import NOT_APPLICABLE_KEY, STATUS_NOT_APPLICABLE

# how often the parent looks at the child: memory peaks shorter than this can be missed by the
# parent's poll (and so overshoot the memory limit briefly), but the child's own VmHWM
# catches them for the reported peak
POLL_S = 0.1
# the fraction of physical memory a plugin child may use when no limit is given
DEFAULT_MEMORY_FRACTION = 0.75
GIB = 2**30  # memory limits are in binary units, as `--memory-limit 8G` means 8 GiB
# seconds (wall and CPU) a child may take to start Python and import the harness before its
# clocks start
STARTUP_GRACE_S = 60.0


@dataclass
class _ChildWatch:
    """What the parent sees of a running child."""

    stage: str = "starting"
    started: float | None = None  # perf_counter of the child's first message
    peak_rss: int = 0
    rss: int = 0  # the latest sample
    cpu_s: float = 0.0  # the child's and its children's CPU seconds, user + system
    cpu_at_start: float = 0.0  # cpu_s at the child's first message (its interpreter start)
    messages: list[tuple[str, Any]] = field(default_factory=list)


Progress = Callable[[str, str, float], None]


def default_memory_limit_bytes(fraction: float = DEFAULT_MEMORY_FRACTION) -> int | None:
    """The memory a plugin child may use by default: `fraction` of the machine's physical RAM.

    `repbench run` and `repbench sweep` pass this to `run_plugin(memory_limit_bytes=...)` when
    no `--memory-limit` is given. None when the total is unknown (then there is no limit).
    """
    from repbench.bench.environment import total_memory_bytes

    total = total_memory_bytes()
    return int(total * fraction) if total else None


def run_plugin(
    job: PluginJob,
    captures_dir: Path,
    run_dir: Path,
    options: MeasureOptions,
    progress: Progress | None = None,
    *,
    memory_limit_bytes: int | None = None,
) -> dict[str, Any]:
    """Run one plugin in a fresh child process and return its row (never raises for plugin faults).

    Args:
        job: the plugin to build.
        captures_dir: a capture folder `load_captures` reads.
        run_dir: the run folder (the child writes maps/ and renders/ there).
        options: measurement settings and the time limit (`time_limit` turns them into this
            job's CPU limit and wall-clock backstop).
        progress: called as `progress(name, text, elapsed_s)` when the stage changes and when
            the plugin reports its own progress; `text` is the stage ("build") or the stage
            with the plugin's report ("build 1200/3000 loss 0.004 psnr 24.1").
        memory_limit_bytes: the most resident memory (bytes, the child and its own children
            together, as the parent samples it every `POLL_S`) the plugin may use; over it the
            child is killed and the row fails with "memory limit of N GiB exceeded". None: no
            limit (`default_memory_limit_bytes()` is what the CLI uses). Resident memory, not
            an rlimit: RLIMIT_AS fails torch and OpenMP (huge virtual reservations), and
            RLIMIT_DATA counts private memory reserved but never touched (allocator arenas,
            thread stacks, CUDA's host mappings), so it would fail honest plugins at a limit
            their RSS never reaches; the limit is then the same quantity as the peak RSS the
            row reports. A plugin can overshoot it by what it allocates in one `POLL_S`.

    Returns:
        The row: status "ok", "not_applicable" (the plugin's `not_applicable` gave the
        "reason"; nothing was built or measured) or "failed" with "error" (the reason) and
        "stage" (where it failed), "child_pid" (the child's process id, gone when this
        returns), and the limits it ran under: "limit_cpu_s" (CPU seconds per thread),
        "limit_threads", "limit_wall_s" (the backstop; all None without a limit).
    """
    limit = time_limit(job, options)
    t0 = time.perf_counter()
    proc, recv = _start_child(job, captures_dir, run_dir, options)
    watch = _ChildWatch()
    ps = _ps_process(proc.pid)
    outcome: tuple[str, Any] | None = None
    try:
        outcome = _watch_child(proc, ps, recv, watch, job.name, t0, limit, progress, memory_limit_bytes)
    finally:
        if outcome is not None and outcome[0] in ("result", "failure"):
            proc.join(timeout=5.0)
        _kill_tree(ps, proc)
        recv.close()
    row: dict[str, Any] = {"name": job.name, "params": job.params}
    row.update(_outcome_row(outcome, watch, proc.exitcode, limit, t0, memory_limit_bytes))
    row.update(
        child_wall_s=time.perf_counter() - t0,
        child_peak_rss_bytes=watch.peak_rss or None,
        child_cpu_s=watch.cpu_s or None,
        exitcode=proc.exitcode,
        child_pid=proc.pid,
        memory_limit_bytes=memory_limit_bytes,
        limit_cpu_s=limit.cpu_s if limit else None,
        limit_threads=limit.threads if limit else None,
        limit_wall_s=limit.wall_s if limit else None,
    )
    return row


def _start_child(
    job: PluginJob, captures_dir: Path, run_dir: Path, options: MeasureOptions
) -> tuple[Any, Any]:
    """Spawn the child that builds and measures `job`; returns (process, the parent's pipe end)."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(
        target=child_main,
        args=(send, job, str(Path(captures_dir).resolve()), str(Path(run_dir).resolve()), options),
        kwargs={"parent_pid": os.getpid()},
        name=f"repbench-{job.name}",
    )
    proc.start()
    send.close()  # the parent only reads; EOF then means the child is gone
    return proc, recv


def _watch_child(
    proc: Any,
    ps: Any,
    recv: Any,
    watch: _ChildWatch,
    name: str,
    t0: float,
    limit: TimeLimit | None,
    progress: Progress | None,
    memory_limit: int | None,
) -> tuple[str, Any] | None:
    """Wait for the child's end; returns ("result" | "failure", payload), ("timeout", None)
    (over its CPU limit), ("backstop", None) (over its wall-clock backstop), ("memory", None)
    or None (the child died without a word)."""
    while True:
        _sample(ps, watch)
        if memory_limit is not None and watch.rss > memory_limit:
            return ("memory", None)
        got = _drain(recv, watch, name, t0, progress)
        if got is not None:
            return got
        if not proc.is_alive():
            return _drain(recv, watch, name, t0, progress)
        over = _over_time(watch, t0, limit)
        if over is not None:
            return (over, None)


def _outcome_row(
    outcome: tuple[str, Any] | None,
    watch: _ChildWatch,
    exitcode: int | None,
    limit: TimeLimit | None,
    t0: float,
    memory_limit: int | None,
) -> dict[str, Any]:
    """The status, stage and error of a row (and the measurements the child sent)."""
    kind, payload = outcome if outcome is not None else ("died", {})
    payload = payload if isinstance(payload, dict) else {}
    if kind == "result":
        if payload.get(NOT_APPLICABLE_KEY) is not None:
            return {**payload, "status": STATUS_NOT_APPLICABLE, "error": None, "stage": None}
        return {**payload, "status": "ok", "error": None, "stage": None}
    if kind == "failure":
        return {
            **payload.get("partial", {}),
            "status": "failed",
            "stage": payload["stage"],
            "error": payload["error"],
            "traceback": payload.get("traceback"),
        }
    if kind in ("timeout", "backstop") and limit is not None:
        error = _time_error(kind, limit, watch, t0)
    elif kind == "memory":
        error = (
            f"memory limit of {(memory_limit or 0) / GIB:.3g} GiB exceeded: killed at "
            f"{watch.rss / GIB:.3g} GiB resident (during {watch.stage})"
        )
    else:
        error = _exit_reason(exitcode, watch.stage)
    return {"status": "failed", "stage": watch.stage, "error": error}


def _ps_process(pid: int | None) -> Any:
    import psutil

    try:
        return psutil.Process(pid)
    except (psutil.Error, TypeError):
        return None


def _sample(ps: Any, watch: _ChildWatch) -> None:
    """Add the child's (and its own children's) RSS and CPU time to the watch.

    CPU time: each live process's own user + system seconds, plus what each has reaped of its
    ended children (children_user + children_system), so every process counts once whether
    it still runs or not. `watch.cpu_s` only grows (a child that ended but is not yet reaped
    drops out of both for a moment).
    """
    import psutil

    if ps is None:
        return
    try:
        with ps.oneshot():
            rss = ps.memory_info().rss
            cpu = _cpu_total(ps.cpu_times())
        for sub in ps.children(recursive=True):
            with contextlib.suppress(psutil.Error), sub.oneshot():
                rss += sub.memory_info().rss
                cpu += _cpu_total(sub.cpu_times())
    except psutil.Error:
        return
    watch.rss = rss
    watch.peak_rss = max(watch.peak_rss, rss)
    watch.cpu_s = max(watch.cpu_s, cpu)


def _cpu_total(t: Any) -> float:
    """User + system seconds of a psutil `cpu_times()`, its reaped children's included."""
    return float(t.user + t.system + getattr(t, "children_user", 0.0) + getattr(t, "children_system", 0.0))


def _drain(
    recv: Any, watch: _ChildWatch, name: str, t0: float, progress: Progress | None
) -> tuple[str, Any] | None:
    """Read what the child sent within `POLL_S`; return the final ("result" | "failure",
    payload) if it came.

    Stage changes and progress reports go to `progress`. It returns after at most one batch
    of messages, so a chatty child cannot keep the parent from sampling its memory and clock.
    """
    try:
        ready = recv.poll(POLL_S)
    except (EOFError, OSError):
        return None
    while ready:
        try:
            kind, payload = recv.recv()
        except (EOFError, OSError):
            return None
        if watch.started is None:
            watch.started = time.perf_counter()
            watch.cpu_at_start = watch.cpu_s  # sampled within the last POLL_S
        if kind == "stage":
            watch.stage = payload
            if progress is not None:
                progress(name, payload, time.perf_counter() - t0)
        elif kind == "progress":
            if progress is not None:
                progress(name, f"{watch.stage} {format_report(*payload)}", time.perf_counter() - t0)
        else:
            return kind, payload
        try:
            ready = recv.poll(0)
        except (EOFError, OSError):
            return None
    return None


def format_report(done: int, total: int, info: dict[str, Any]) -> str:
    """A progress report as the line shows it: "1200/3000 loss 0.004 psnr 24.1"."""
    parts = [f"{done}/{total}" if total > 0 else str(done)]
    for key, value in info.items():
        if isinstance(value, float):
            parts.append(f"{key} {value:.4g}")
        else:
            parts.append(f"{key} {value}")
    return " ".join(parts)


def _over_time(watch: _ChildWatch, t0: float, limit: TimeLimit | None) -> str | None:
    """Which limit the child is over: "timeout" (CPU), "backstop" (wall clock) or None.

    Both count from the child's first message; before it (Python still starting) both get
    `STARTUP_GRACE_S` more, counted from the start `t0`.
    """
    if limit is None:
        return None
    cpu, wall = _counted(watch, t0)
    grace = STARTUP_GRACE_S if watch.started is None else 0.0
    if cpu / limit.threads > limit.cpu_s + grace:
        return "timeout"
    if wall > limit.wall_s + grace:
        return "backstop"
    return None


def _counted(watch: _ChildWatch, t0: float) -> tuple[float, float]:
    """(CPU seconds, wall seconds) counted against the limits: since the child's first
    message, or since `t0` while it has sent none."""
    if watch.started is None:
        return watch.cpu_s, time.perf_counter() - t0
    return watch.cpu_s - watch.cpu_at_start, time.perf_counter() - watch.started


def _time_error(kind: str, limit: TimeLimit, watch: _ChildWatch, t0: float) -> str:
    """The row's error of a run over its CPU limit ("timeout") or its backstop ("backstop")."""
    cpu, wall = _counted(watch, t0)
    per = f"CPU seconds / {limit.threads} thread{'s' if limit.threads != 1 else ''}"
    if kind == "timeout":
        return (
            f"timeout: {_secs(cpu / limit.threads)} CPU s used of its {limit.cpu_s:g} s limit ({per}), "
            f"wall {_secs(wall)} s (during {watch.stage})"
        )
    return (
        f"wall-clock backstop: killed after {_secs(wall)} s wall, {_secs(cpu / limit.threads)} CPU s "
        f"(during {watch.stage}): it sleeps or hangs (its limits: {limit.cpu_s:g} s CPU ({per}), "
        f"{limit.wall_s:g} s wall)"
    )


def _secs(x: float) -> str:
    """Seconds for a message: one decimal below 100 s ("2.1"), whole above ("1312")."""
    return f"{x:.1f}" if x < 100 else f"{x:.0f}"


def _kill_tree(ps: Any, proc: Any) -> None:
    """Kill the child and anything it started (a hung plugin may have its own workers)."""
    import psutil

    subs = []
    if ps is not None:
        with contextlib.suppress(psutil.Error):
            subs = ps.children(recursive=True)
    if proc.is_alive():
        proc.kill()
    proc.join(timeout=10.0)
    for sub in subs:
        with contextlib.suppress(psutil.Error):
            sub.kill()


def _exit_reason(code: int | None, stage: str) -> str:
    """Why a child ended without a result: the signal or exit status, and the stage."""
    if code is not None and code < 0:
        try:
            sig = signal.Signals(-code).name
        except ValueError:
            sig = f"signal {-code}"
        return f"crashed: killed by {sig} during {stage}"
    return f"crashed: exited with code {code} during {stage} without a result"
