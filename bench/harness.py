"""Build and measure each plugin in its own process, with a time limit.

The parent hands a child process (multiprocessing "spawn": no forked torch/Open3D threads)
the plugin as (module, qualname, params), the capture folder and the run folder. The child
imports the class, builds it from the train views, saves it, and measures it: bytes on disk,
build wall/CPU time and the build's own peak RSS (`BuildMemory`), query rate,
held-out view quality and geometry against the ground truth. It sends the row back through a
pipe and exits; while it builds, `repbench.core.progress.report` calls reach the parent's
progress line through the same pipe. The parent stays light: it polls the child's memory and
CPU time with psutil, kills it at the time limit or the memory limit, and turns a crash
(non-zero exit, a signal), a run over its time (timeout), a runaway allocation (memory limit)
or an exception (traceback) into a failed row with the reason. On Linux the child dies with
its parent (`PR_SET_PDEATHSIG`), so a killed `repbench run` leaves no orphan behind.

The time limit (`TimeLimit`) counts what the child consumed, not how long it waited for a
core: its CPU seconds (the child and its own children) per thread it may use, so a build on a
loaded machine, which gets a fraction of a core, is not killed for the machine's load. A
wall-clock backstop `WALL_BACKSTOP_FACTOR` times the CPU limit ends a run that sleeps or hangs
(and so uses no CPU).
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import inspect
import math
import os
import resource
import signal
import sys
import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.bench.results import NOT_APPLICABLE_KEY, STATUS_NOT_APPLICABLE
from repbench.core import metrics
from repbench.core.errors import InputError
from repbench.core.representation import PROFILES, Representation
from repbench.core.resources import Resources, build_cpus

# how often the parent looks at the child: memory peaks shorter than this can be missed by the
# parent's poll (and so overshoot the memory limit briefly), but the child's own VmHWM
# catches them for the reported peak
POLL_S = 0.1
# at most this many progress reports per second cross the pipe (a training loop may call
# `progress.report` on every step)
PROGRESS_MAX_PER_S = 4.0
# the fraction of physical memory a plugin child may use when no limit is given
DEFAULT_MEMORY_FRACTION = 0.75
GIB = 2**30  # memory limits are in binary units, as `--memory-limit 8G` means 8 GiB
# seconds (wall and CPU) a child may take to start Python and import the harness before its
# clocks start
STARTUP_GRACE_S = 60.0
# each plugin's time limit by profile when none is given (--timeout), in CPU seconds per
# thread the plugin may use: generous, a build that computes without end still ends
DEFAULT_TIMEOUT_S = {"smoke": 300.0, "quick": 900.0, "paper": 86400.0}
# without --timeout, a plugin's limit is at least this many times its declared cost
# (`Representation.expected_cpu_s`, per thread): an honest cost fits in a third of its limit
EXPECTED_COST_FACTOR = 3.0
# the wall-clock backstop, as a multiple of the CPU limit. 4: a single-thread build at load
# average 8 on 2 cores gets a quarter of a core, so below that load only the CPU limit ends a
# build that computes; a build within its declared cost (a third of the limit) survives a
# 12x slowdown; one that sleeps or hangs ends after 4x its limit (an hour for quick's 900 s)
WALL_BACKSTOP_FACTOR = 4.0


@dataclass(frozen=True)
class PluginJob:
    """What a child process needs to rebuild a plugin: an importable class and its params.

    Attributes:
        name: registry name.
        module: the class's `__module__`.
        qualname: the class's `__qualname__` inside the module.
        params: the fields of its `Params`, JSON-ready scalars.
        source_file: the module's file, used when `module` is not importable in the child
            (a test module that pytest put on `sys.path`).
        threads: the threads the build may use (`build_cpus`): the time limit counts the
            child's CPU seconds divided by this.
        expected_cpu_s: the plugin's declared cost per profile (`Representation.expected_cpu_s`,
            total CPU seconds of one run), which raises the default time limit.
    """

    name: str
    module: str
    qualname: str
    params: dict[str, Any]
    source_file: str | None = None
    threads: int = 1
    expected_cpu_s: Mapping[str, float] = field(default_factory=dict)

    @classmethod
    def from_class(cls, rep_cls: type[Representation], params: Any) -> PluginJob:
        """A job for `rep_cls` with `params` (a `RepParams` instance).

        Raises:
            InputError: the class's `resources` is not a `Resources`, or its `expected_cpu_s`
                is not {profile: CPU seconds > 0}.
        """
        try:
            source = inspect.getsourcefile(rep_cls)
        except TypeError:
            source = None
        values = params.to_dict()
        res = rep_cls.resources
        if not isinstance(res, Resources):
            raise InputError(f"{rep_cls.name}.resources must be a repbench.core.Resources, got {res!r}")
        return cls(
            rep_cls.name,
            rep_cls.__module__,
            rep_cls.__qualname__,
            values,
            source,
            threads=build_cpus(res, values),
            expected_cpu_s=expected_costs(rep_cls),
        )


def expected_costs(rep_cls: type[Representation]) -> dict[str, float]:
    """`rep_cls.expected_cpu_s`, checked: {profile: total CPU seconds of one run, finite > 0}.

    Raises:
        InputError: not a mapping, a key that is not a profile, or a value that is not a
            finite number > 0 (the message names the plugin, the key and the value).
    """
    costs = getattr(rep_cls, "expected_cpu_s", {})
    where = f"{rep_cls.name}.expected_cpu_s"
    if not isinstance(costs, Mapping):
        raise InputError(f"{where} must be a mapping {{profile: CPU seconds}}, got {costs!r}")
    out: dict[str, float] = {}
    for key, value in costs.items():
        if key not in PROFILES:
            raise InputError(f"{where}: unknown profile {key!r}; known: {', '.join(PROFILES)}")
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        if not (ok and math.isfinite(value) and value > 0):
            raise InputError(f"{where}[{key!r}] must be a finite number of CPU seconds > 0, got {value!r}")
        out[key] = float(value)
    return out


@dataclass(frozen=True)
class MeasureOptions:
    """How each plugin is measured.

    Attributes:
        timeout_s: the time limit of each plugin in all (import, build and measurements), in
            CPU seconds per thread it may use (`PluginJob.threads`), counted from the child's
            first message, so a slow interpreter start on a loaded machine does not eat into
            it (the start itself gets `STARTUP_GRACE_S` more); None: no limit (nor backstop).
            See `time_limit` for the wall-clock backstop and the declared costs.
        limit_profile: the profile whose declared cost (`PluginJob.expected_cpu_s`) may raise
            each plugin's limit above `timeout_s`; None (a `--timeout` given): `timeout_s`
            holds for every plugin as it is.
        backstop_factor: the wall-clock backstop as a multiple of the CPU limit.
        query_points: points uniform in the capture bounds for the query rate.
        surface_points: points asked of `surface_points(n)` for Chamfer and F-score.
        gt_points: ground-truth surface points used (a fixed random subset when there are more).
        saved_renders: how many held-out views to save as PNG for the report's grid.
        fscore_fraction: F-score threshold as a fraction of the ground truth's bbox diagonal.
        seed: seed of the query points and subsets.
        distance_points: points for the distance metrics of a `Distance` map (half uniform in
            the bounds, half within 10 cm of the seen surface: `bench.distance`); None: as
            many as `query_points`.
    """

    timeout_s: float | None = 900.0
    limit_profile: str | None = None
    backstop_factor: float = WALL_BACKSTOP_FACTOR
    query_points: int = 1_000_000
    surface_points: int = 100_000
    gt_points: int = 100_000
    saved_renders: int = 3
    fscore_fraction: float = 0.01
    seed: int = 0
    distance_points: int | None = None

    @classmethod
    def for_profile(cls, profile: str, timeout_s: float | None = None, **fields: Any) -> MeasureOptions:
        """The options of a run in `profile`: a limit of `timeout_s` CPU seconds (per thread)
        for every plugin; None: `DEFAULT_TIMEOUT_S[profile]`, raised per plugin to
        `EXPECTED_COST_FACTOR` times its declared cost in `profile`."""
        if timeout_s is not None:
            return cls(timeout_s=timeout_s, **fields)
        return cls(timeout_s=DEFAULT_TIMEOUT_S[profile], limit_profile=profile, **fields)


# the options that bound a run rather than decide its result: a sweep's config key leaves
# them out, so a rerun with another --timeout resumes the same sweep
LIMIT_OPTIONS = ("timeout_s", "limit_profile", "backstop_factor")


def result_options(options: MeasureOptions) -> dict[str, Any]:
    """`options` as a dict without the time limits (`LIMIT_OPTIONS`): what decides a result."""
    return {k: v for k, v in asdict(options).items() if k not in LIMIT_OPTIONS}


@dataclass(frozen=True)
class TimeLimit:
    """One run's time limits.

    Attributes:
        cpu_s: the CPU limit: the child's CPU seconds (it and its own children) divided by
            `threads`, counted from its first message.
        threads: the threads the run may use (`PluginJob.threads`).
        wall_s: the wall-clock backstop, seconds from the child's first message: a run that
            sleeps or hangs uses no CPU and would never reach `cpu_s`.
    """

    cpu_s: float
    threads: int
    wall_s: float


def time_limit(job: PluginJob, options: MeasureOptions) -> TimeLimit | None:
    """The limits `job` runs under: None when `options.timeout_s` is None.

    The CPU limit is `options.timeout_s`, raised (when `options.limit_profile` is set, i.e. no
    --timeout was given) to `EXPECTED_COST_FACTOR` x the job's declared cost in that profile
    per thread; the backstop is `options.backstop_factor` x the CPU limit.
    """
    if options.timeout_s is None:
        return None
    threads = max(1, int(job.threads))
    cpu = float(options.timeout_s)
    expected = job.expected_cpu_s.get(options.limit_profile) if options.limit_profile else None
    if expected is not None:
        cpu = max(cpu, EXPECTED_COST_FACTOR * expected / threads)
    return TimeLimit(cpu_s=cpu, threads=threads, wall_s=cpu * options.backstop_factor)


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


# ----------------------------------------------------------------------------- parent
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


# ----------------------------------------------------------------------------- child
def child_main(
    conn: Any,
    job: PluginJob,
    captures_dir: str,
    run_dir: str,
    options: MeasureOptions,
    parent_pid: int | None = None,
) -> None:
    """Entry point of the child process: build, save, measure, send the row, exit.

    Plugins' prints go to stderr, so `repbench run --json` keeps stdout clean. With
    `parent_pid` (the parent's `os.getpid()`), the child dies when that parent does.
    """
    if parent_pid is not None:
        die_with_parent(parent_pid)
    with contextlib.suppress(OSError, ValueError):
        sys.stdout.flush()
        os.dup2(2, 1)
    _thread_lock_for_tqdm()
    _forward_progress(conn)
    stage = "import"
    partial: dict[str, Any] = {}

    def enter(name: str) -> None:
        nonlocal stage
        stage = name
        conn.send(("stage", name))

    try:
        enter("import")
        rep_cls = resolve_class(job)
        params = rep_cls.Params(**job.params)
        measure(rep_cls, params, Path(captures_dir), Path(run_dir), options, partial, enter)
        conn.send(("result", partial))
    except BaseException as exc:  # a plugin may raise anything, SystemExit included
        conn.send(
            (
                "failure",
                {
                    "stage": stage,
                    "error": f"{stage}: {type(exc).__name__}: {exc}",
                    "traceback": traceback.format_exc(),
                    "partial": partial,
                },
            )
        )
    finally:
        with contextlib.suppress(Exception):
            sys.stderr.flush()
            conn.close()
    # skip interpreter teardown: a plugin's native library crashing at exit must not turn a
    # finished measurement into a failure
    os._exit(0)


def die_with_parent(parent_pid: int) -> None:
    """Have the kernel SIGKILL this process when its parent dies (Linux; elsewhere a no-op).

    `prctl(PR_SET_PDEATHSIG)` fires when the parent goes; a parent that died before the call
    is caught by `getppid()` no longer being `parent_pid` (the child was re-parented).
    """
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    pr_set_pdeathsig = 1
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(pr_set_pdeathsig, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent_pid:
        os._exit(1)


def _forward_progress(conn: Any, max_per_s: float = PROGRESS_MAX_PER_S) -> None:
    """Send the plugin's `progress.report` calls to the parent, at most `max_per_s` a second.

    Reports in between are dropped, except the last one of a loop (done == total), so the
    line ends on the final step.
    """
    from repbench.core import progress

    last = -math.inf

    def sink(done: int, total: int, info: dict[str, Any]) -> None:
        nonlocal last
        now = time.monotonic()
        if now - last < 1.0 / max_per_s and done != total:
            return
        last = now
        scalars = {k: v for k, v in info.items() if isinstance(v, int | float | str | bool)}
        with contextlib.suppress(Exception):  # a report must never break the build
            conn.send(("progress", (done, total, scalars)))

    progress.set_sink(sink)


def _thread_lock_for_tqdm() -> None:
    # tqdm's default lock is a multiprocessing semaphore; this process ends with os._exit, so
    # it would never be released and the parent's resource tracker warns of a leak. A thread
    # lock is all one process needs.
    try:
        import threading

        from tqdm import tqdm
    except ImportError:
        return
    tqdm.set_lock(threading.RLock())


def resolve_class(job: PluginJob) -> type[Representation]:
    """Import `job.module` (or load `job.source_file`) and return the class `job.qualname`."""
    try:
        module = importlib.import_module(job.module)
    except ImportError:
        if not job.source_file:
            raise
        spec = importlib.util.spec_from_file_location(job.module, job.source_file)
        if spec is None or spec.loader is None:
            raise
        module = importlib.util.module_from_spec(spec)
        sys.modules[job.module] = module
        spec.loader.exec_module(module)
    obj: Any = module
    for part in job.qualname.split("."):
        obj = getattr(obj, part)
    if not (isinstance(obj, type) and issubclass(obj, Representation)):
        raise TypeError(f"{job.module}.{job.qualname} is not a Representation")
    return obj


def _rusage_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _maxrss_bytes() -> int:
    # Linux reports kilobytes, macOS bytes
    scale = 1 if sys.platform == "darwin" else 1024
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * scale


RSS_METHOD_HWM = "linux VmHWM after build, reset through /proc/self/clear_refs just before it"
RSS_METHOD_MAXRSS = (
    "ru_maxrss of the child process: its whole life's peak, which includes the parent's size at spawn"
)


def _proc_status_bytes(field_name: str) -> int | None:
    """A "kB" field of /proc/self/status (VmRSS, VmHWM) in bytes; None where there is none."""
    try:
        text = Path("/proc/self/status").read_text()
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith(field_name + ":"):
            return int(line.split()[1]) * 1024
    return None


class BuildMemory:
    """The build's own memory high-water mark, not the process's life so far.

    On Linux, `start()` writes "5" to /proc/self/clear_refs, which resets the kernel's peak
    RSS (VmHWM) to the current RSS, and reads VmRSS as the baseline; `peak()` reads VmHWM.
    Elsewhere (or where clear_refs cannot be written) it falls back to `ru_maxrss`, which
    includes whatever the process held before, and says so in `method`.
    """

    def __init__(self) -> None:
        self.method = RSS_METHOD_MAXRSS
        self.baseline = 0

    def start(self) -> int:
        """Reset the high-water mark; returns the baseline RSS in bytes."""
        rss = _proc_status_bytes("VmRSS")
        try:
            Path("/proc/self/clear_refs").write_text("5")
            reset = rss is not None
        except OSError:
            reset = False
        if reset and rss is not None:
            self.method = RSS_METHOD_HWM
            self.baseline = _proc_status_bytes("VmRSS") or rss
        else:
            import psutil

            self.baseline = int(psutil.Process().memory_info().rss)
        return self.baseline

    def peak(self) -> int:
        """The peak RSS in bytes since `start()` (see `method` for what exactly)."""
        if self.method == RSS_METHOD_HWM:
            hwm = _proc_status_bytes("VmHWM")
            if hwm is not None:
                return hwm
        return _maxrss_bytes()


def measure(
    rep_cls: type[Representation],
    params: Any,
    captures_dir: Path,
    run_dir: Path,
    options: MeasureOptions,
    out: dict[str, Any],
    enter: Callable[[str], None],
) -> None:
    """Build `rep_cls(params)` and fill `out` with its measurements, stage by stage.

    `out` is filled in place so that a failure late on keeps what was measured before it.
    Besides the build's "build_s" and "cpu_s", the evaluation after the save (query,
    occupancy, renders, surface points, distance) is timed: "eval_s" (wall), "eval_cpu_s"
    (this process's CPU seconds, all threads) and "eval_stage_s" ({stage: wall seconds}).
    """
    from repbench.core.representation import Distance, HasSurface, Renderable
    from repbench.datasets.formats import load_captures

    enter("load captures")
    captures = load_captures(captures_dir)
    train = captures.train_set()

    enter("applicability")
    reason = applicability(rep_cls, train)
    if reason is not None:
        out[NOT_APPLICABLE_KEY] = reason  # no build, so no number: the row says why instead
        return

    enter("build")
    rep = rep_cls(params)
    memory = BuildMemory()
    out["baseline_rss_bytes"] = memory.start()
    wall0, cpu0 = time.perf_counter(), _rusage_cpu()
    rep.build(train)
    out["build_s"] = time.perf_counter() - wall0
    out["cpu_s"] = _rusage_cpu() - cpu0
    # the build's high-water mark: the loaded captures (the baseline) plus what build needed
    out["peak_rss_bytes"] = memory.peak()
    out["rss_method"] = memory.method
    out["build_info"] = rep.build_info()

    enter("save")
    saved = save_alone(rep, run_dir / "maps", f"{rep_cls.name}{rep_cls.suffix}")
    out["map_file"] = str(saved.relative_to(run_dir))
    out["file_bytes"] = saved.stat().st_size
    out["size_bytes"] = int(rep.size())

    clock = _EvalClock(enter, out)
    clock.enter("query")
    rng = np.random.default_rng(options.seed)
    lo, hi = captures.bounds
    pts = rng.uniform(lo, hi, size=(options.query_points, 3))
    t = time.perf_counter()
    occ = np.asarray(rep.query(pts))
    dt = time.perf_counter() - t
    _check_occupancy(occ, len(pts))
    out["query_points"] = len(pts)
    out["query_rate"] = len(pts) / dt if dt > 0 else math.inf
    out["occupied_fraction"] = float((occ >= 0.5).mean()) if len(occ) else None

    gt = captures.ground_truth
    if gt is not None:
        clock.enter("occupancy")
        centres = gt.occupancy_centres()
        pred = np.asarray(rep.query(centres))
        _check_occupancy(pred, len(centres))
        out["iou"] = metrics.occupancy_iou(pred.reshape(gt.occupancy.shape) >= 0.5, gt.occupancy)

    if isinstance(rep, Renderable) and captures.test.size:
        clock.enter("render")
        out.update(image_metrics(rep, captures, run_dir, rep_cls.name, options))
    if isinstance(rep, Renderable) and captures.extrapolation.size:
        clock.enter("render extrapolation")
        out.update(extrapolation_metrics(rep, captures, run_dir, rep_cls.name, options))
    if isinstance(rep, HasSurface) and gt is not None:
        clock.enter("surface")
        out.update(geometry_metrics(rep, gt, options))
    if isinstance(rep, Distance) and gt is not None:
        from repbench.bench.distance import score_distance

        clock.enter("distance")
        n = options.query_points if options.distance_points is None else options.distance_points
        # seed + 2: the query points and the geometry subsets use seed and seed + 1
        out.update(score_distance(rep, captures, n, options.seed + 2))
    clock.finish()


class _EvalClock:
    """Times the evaluation stages of `measure`: wall seconds per stage into
    `out["eval_stage_s"]` as each ends, and on `finish` "eval_s" and "eval_cpu_s" in all."""

    def __init__(self, enter: Callable[[str], None], out: dict[str, Any]) -> None:
        self._enter = enter
        self._stages: dict[str, float] = {}
        out["eval_stage_s"] = self._stages
        self._out = out
        self._stage: str | None = None
        self._wall0, self._cpu0 = time.perf_counter(), _rusage_cpu()
        self._t = self._wall0

    def enter(self, name: str) -> None:
        """End the current stage (if any) and enter `name`."""
        self._close()
        self._stage = name
        self._enter(name)

    def finish(self) -> None:
        self._close()
        self._out["eval_s"] = time.perf_counter() - self._wall0
        self._out["eval_cpu_s"] = _rusage_cpu() - self._cpu0

    def _close(self) -> None:
        now = time.perf_counter()
        if self._stage is not None:
            self._stages[self._stage] = now - self._t
        self._t = now


def save_alone(rep: Representation, maps: Path, name: str) -> Path:
    """Save `rep` in a private folder, check it (`core.outputs.check_saved`), move it to `maps/name`.

    The plugin is given `maps/.<name>.saving-*/map/<name>`: a sidecar written beside that
    path, or one folder above it, lands in the private folder, where `check_saved` sees it and
    fails the row at stage "save" naming it, rather than in the run folder that the other
    plugins' maps share. The private folder is removed either way.

    Raises:
        PluginOutputError: `save` returned another path or wrote anything beside the map.
    """
    import shutil
    import tempfile

    from repbench.core.outputs import check_saved

    maps.mkdir(parents=True, exist_ok=True)
    private = Path(tempfile.mkdtemp(prefix=f".{name}.saving-", dir=maps))
    try:
        given = private / "map" / name
        given.parent.mkdir()
        saved = check_saved(rep.save(given), given, private)
        final = maps / name
        if final.is_dir() and not final.is_symlink():
            shutil.rmtree(final)  # a map directory of an earlier run in the same folder
        os.replace(saved, final)
        return final
    finally:
        shutil.rmtree(private, ignore_errors=True)


def applicability(rep_cls: type[Representation], train: Any) -> str | None:
    """`rep_cls.not_applicable(train)`, checked: None, or the reason as one stripped line.

    Raises:
        TypeError: the plugin answered neither None nor a non-empty string (a plugin fault:
            the row fails at the "applicability" stage rather than pass as applicable).
    """
    reason = rep_cls.not_applicable(train)
    if reason is None:
        return None
    if not isinstance(reason, str) or not reason.strip():
        raise TypeError(f"{rep_cls.name}.not_applicable must return None or a reason, got {reason!r}")
    return " ".join(reason.split())


def _check_occupancy(occ: NDArray[Any], n: int) -> None:
    if occ.shape != (n,):
        raise ValueError(f"query returned shape {occ.shape}, expected ({n},)")
    if n and not (np.isfinite(occ).all() and occ.min() >= 0 and occ.max() <= 1):
        raise ValueError("query returned values outside [0, 1]")


def image_metrics(
    rep: Any,
    captures: Any,
    run_dir: Path,
    name: str,
    options: MeasureOptions,
    views: NDArray[np.int64] | None = None,
) -> dict[str, Any]:
    """PSNR (whole and object pixels), SSIM and LPIPS on the held-out views of a `Renderable`.

    Keys (dB for PSNR): "psnr" is the mean over test views of each view's PSNR (the headline,
    as nerfstudio and NerfBaselines report it), "psnr_std" its spread over views (sample
    standard deviation, ddof 1; None when a view is perfect, inf), "psnr_views" the per-view values,
    "psnr_pooled" the PSNR of the MSE pooled over all views. "psnr_object" and
    "psnr_object_pooled" are the same on object pixels only (views without object pixels left
    out of the mean). "collapsed" compares the pooled PSNR with the pooled constant baselines
    (like with like). SSIM and LPIPS are means over views. The first `options.saved_renders`
    renders are saved as `run_dir/renders/<name>/view_<index>.png`. `views` are the view
    indices scored (default: the test views).

    Raises:
        PluginOutputError: a render is not float32 (H, W, 3) in [0, 1] with (H, W) depth
            (`core.outputs.check_render`; the row fails at stage "render" with its message).
    """
    from PIL import Image

    from repbench.core.outputs import check_render

    preds, targets, masks, seconds = [], [], [], []
    for k, i in enumerate((captures.test if views is None else views).tolist()):
        t = time.perf_counter()
        rgb, depth = rep.render(captures.cameras[i])
        seconds.append(time.perf_counter() - t)
        # the conformance suite's check: 0-255 colours or float64 fail the row with what came
        # instead of being cast or clipped into a wrong score
        rgb, _depth = check_render(rgb, depth, captures.cameras[i])
        preds.append(rgb)
        targets.append(captures.target_rgb(i))
        masks.append(captures.mask[i])
        if k < options.saved_renders:
            path = run_dir / "renders" / name / f"view_{i:03d}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            from repbench.core.atomic import atomic_path

            with atomic_path(path) as tmp:
                Image.fromarray(np.round(preds[-1] * 255).astype(np.uint8)).save(tmp, format="PNG")
    p, g, m = np.stack(preds), np.stack(targets), np.stack(masks)
    out: dict[str, Any] = {
        "test_views": len(preds),
        "render_s": float(np.mean(seconds)),
        **psnr_summary(p, g, m),
        "ssim": metrics.ssim(p, g) if min(p.shape[1:3]) >= metrics.SSIM_WINDOW else None,
    }
    status = metrics.lpips_status()
    if status.available:
        lp = metrics.LpipsMetric()
        out["lpips"] = float(np.mean([lp(a, b) for a, b in zip(p, g, strict=True)]))
        out["lpips_note"] = None
    else:
        out["lpips"] = None
        out["lpips_note"] = f"unavailable: {status.reason}"
    baselines = metrics.constant_baselines(g, captures.background)
    # the baselines are pooled PSNRs of constant images, so the pooled PSNR is what compares
    out["collapsed"] = metrics.is_collapsed(out["psnr_pooled"], baselines)
    return out


def extrapolation_metrics(
    rep: Any, captures: Any, run_dir: Path, name: str, options: MeasureOptions
) -> dict[str, Any]:
    """`image_metrics` on the capture's extrapolation views (off the camera path), beside the
    test views': the same keys with "_extrap" appended ("psnr_extrap", "psnr_std_extrap",
    "psnr_views_extrap", "ssim_extrap", "lpips_extrap", ...) and "extrap_views" for the count.
    "collapsed" stays the test views' verdict (the constant baselines are theirs)."""
    got = image_metrics(rep, captures, run_dir, name, options, views=captures.extrapolation)
    got.pop("collapsed", None)
    views = got.pop("test_views")
    return {"extrap_views": views, **{f"{k}_extrap": v for k, v in got.items()}}


def psnr_summary(
    pred: NDArray[np.floating], target: NDArray[np.floating], mask: NDArray[np.bool_]
) -> dict[str, Any]:
    """Per-view and pooled PSNR of N views, whole image and object pixels.

    Args:
        pred, target: (N, H, W, 3) float images in [0, 1].
        mask: (N, H, W) bool object pixels.

    Returns:
        "psnr" (mean of per-view PSNR, dB), "psnr_std", "psnr_views" (N values),
        "psnr_pooled", "psnr_object" (mean over views with object pixels), "psnr_object_pooled".
    """
    views = metrics.psnr_per_view(pred, target)
    whole = metrics.mean_std(views)
    # a view without the object says nothing about it: mean_std leaves its NaN out
    objects = metrics.mean_std(metrics.psnr_per_view(pred, target, mask))
    return {
        "psnr": whole["mean"] if views else math.nan,
        "psnr_std": whole["std"] if math.isfinite(whole["std"]) else None,
        "psnr_views": views,
        "psnr_pooled": metrics.psnr(pred, target),
        "psnr_object": objects["mean"],
        "psnr_object_pooled": metrics.psnr(pred, target, mask),
    }


def geometry_metrics(rep: Any, gt: Any, options: MeasureOptions) -> dict[str, Any]:
    """Chamfer-L1 (metres), F-score, precision and recall of a `HasSurface`'s points.

    The headline keys ("chamfer_l1", "fscore", "precision", "recall") compare with the
    ground-truth surface seen by at least one camera (`gt.visible_points`) when the capture
    carries it, else with the whole surface; "geometry_reference" says which ("visible" or
    "whole"). The "*_whole" keys always compare with the whole surface (`gt.surface_points`).
    The F-score threshold ("fscore_threshold", metres) is `options.fscore_fraction` of the
    whole ground truth's bounding-box diagonal in both.
    """
    pred = np.asarray(rep.surface_points(options.surface_points), np.float64)
    if pred.ndim != 2 or pred.shape[1] != 3:
        raise ValueError(f"surface_points returned shape {pred.shape}, expected (n, 3)")
    threshold = options.fscore_fraction * gt.diagonal
    whole = _surface_scores(pred, _subset(gt.surface_points, options), threshold)
    visible = getattr(gt, "visible_points", None)
    if visible is not None and len(visible):
        headline, reference = _surface_scores(pred, _subset(visible, options), threshold), "visible"
    else:
        headline, reference = whole, "whole"
    return {
        **headline,
        **{f"{k}_whole": v for k, v in whole.items()},
        "geometry_reference": reference,
        "fscore_threshold": threshold,
    }


def _subset(points: Any, options: MeasureOptions) -> NDArray[np.float64]:
    """At most `options.gt_points` of `points` (a fixed random subset), float64 (K, 3)."""
    ref = np.asarray(points, np.float64)
    if len(ref) > options.gt_points:
        rng = np.random.default_rng(options.seed + 1)
        ref = ref[rng.choice(len(ref), options.gt_points, replace=False)]
    return ref


def _surface_scores(
    pred: NDArray[np.float64], ref: NDArray[np.float64], threshold: float
) -> dict[str, float]:
    f = metrics.fscore(pred, ref, threshold)
    return {
        "chamfer_l1": metrics.chamfer_l1(pred, ref),
        "fscore": f["fscore"],
        "precision": f["precision"],
        "recall": f["recall"],
    }
