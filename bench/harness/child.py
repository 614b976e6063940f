"""The child side of a plugin run: import the class, build it, save it, measure it, send the row.

`child_main` is the entry point of the child process `harness.parent` spawns. It imports the
plugin's class (`resolve_class`), builds it from the train views, saves it (`save_alone`) and
measures it (`measure`): bytes on disk, build wall/CPU time and the build's own peak RSS
(`BuildMemory`), query rate, held-out view quality and geometry against the ground truth
(`harness.measurements`). It sends the row back through a pipe and exits; while it builds,
`repbench.core.progress.report` calls reach the parent through the same pipe. On Linux the
child dies with its parent (`PR_SET_PDEATHSIG`), so a killed `repbench run` leaves no orphan
behind.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import math
import os
import signal
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from repbench.bench.harness.job import MeasureOptions, PluginJob
from repbench.bench.harness.measurements import (
    check_occupancy,
    extrapolation_metrics,
    geometry_metrics,
    image_metrics,
)
from repbench.bench.harness.online import measure_online, not_online
from repbench.bench.harness.process import cpu_seconds, maxrss_bytes, status_bytes
from repbench.bench.results import NOT_APPLICABLE_KEY
from repbench.core import metrics
from repbench.core.representation import Representation

# at most this many progress reports per second cross the pipe (a training loop may call
# `progress.report` on every step)
PROGRESS_MAX_PER_S = 4.0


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


RSS_METHOD_HWM = "linux VmHWM after build, reset through /proc/self/clear_refs just before it"
RSS_METHOD_MAXRSS = (
    "ru_maxrss of the child process: its whole life's peak, which includes the parent's size at spawn"
)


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
        rss = status_bytes("VmRSS")
        try:
            Path("/proc/self/clear_refs").write_text("5")
            reset = rss is not None
        except OSError:
            reset = False
        if reset and rss is not None:
            self.method = RSS_METHOD_HWM
            self.baseline = status_bytes("VmRSS") or rss
        else:
            import psutil

            self.baseline = int(psutil.Process().memory_info().rss)
        return self.baseline

    def peak(self) -> int:
        """The peak RSS in bytes since `start()` (see `method` for what exactly)."""
        if self.method == RSS_METHOD_HWM:
            hwm = status_bytes("VmHWM")
            if hwm is not None:
                return hwm
        return maxrss_bytes()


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
    from repbench.datasets.formats import load_captures

    enter("load captures")
    captures = load_captures(captures_dir, options.capture_format, options.capture_split)
    train = captures.train_set()

    enter("applicability")
    reason = applicability(rep_cls, train)
    if reason is not None:
        out[NOT_APPLICABLE_KEY] = reason  # no build, so no number: the row says why instead
        return

    if options.online is not None:
        reason = not_online(rep_cls)
        if reason is not None:
            out[NOT_APPLICABLE_KEY] = reason
            return
    rep = build(rep_cls, params, captures, train, run_dir, options, out, enter)

    enter("save")
    saved = save_alone(rep, run_dir / "maps", f"{rep_cls.name}{rep_cls.suffix}")
    out["map_file"] = str(saved.relative_to(run_dir))
    out["file_bytes"] = saved.stat().st_size
    out["size_bytes"] = int(rep.size())

    evaluate(rep, captures, run_dir, rep_cls.name, options, out, _EvalClock(enter, out))


def build(
    rep_cls: type[Representation],
    params: Any,
    captures: Any,
    train: Any,
    run_dir: Path,
    options: MeasureOptions,
    out: dict[str, Any],
    enter: Callable[[str], None],
) -> Representation:
    """`rep_cls(params)` built from `train` (the train views of `captures`; streamed frame
    by frame with `options.online`, `measure_online`), with "build_s", "cpu_s" (this process, all
    threads), the build's own peak RSS ("peak_rss_bytes", "baseline_rss_bytes", "rss_method")
    and the plugin's "build_info" put in `out`."""
    memory = BuildMemory()
    if options.online is not None:
        out["baseline_rss_bytes"] = memory.start()

        def streamed() -> None:
            # the streams' high-water mark, before the batch baseline builds its own map
            out["peak_rss_bytes"] = memory.peak()

        rep = measure_online(
            rep_cls, params, captures, run_dir, options.online, out, enter, options.seed, streamed
        )
    else:
        enter("build")
        rep = rep_cls(params)
        out["baseline_rss_bytes"] = memory.start()
        wall0, cpu0 = time.perf_counter(), cpu_seconds()
        rep.build(train)
        out["build_s"] = time.perf_counter() - wall0
        out["cpu_s"] = cpu_seconds() - cpu0
        # the build's high-water mark: the loaded captures (the baseline) plus what build needed
        out["peak_rss_bytes"] = memory.peak()
    out["rss_method"] = memory.method
    out["build_info"] = rep.build_info()
    return rep


def evaluate(
    rep: Any,
    captures: Any,
    run_dir: Path,
    name: str,
    options: MeasureOptions,
    out: dict[str, Any],
    clock: _EvalClock,
) -> None:
    """The measurements of a built map, each stage timed by `clock`: the query rate, the
    occupancy IoU (with a ground truth), the held-out and extrapolation views (a
    `Renderable`), the surface (a `HasSurface`) and the distance (a `Distance`)."""
    from repbench.core.representation import Distance, HasSurface, Renderable

    clock.enter("query")
    out.update(query_rate(rep, captures.bounds, options))
    gt = captures.ground_truth
    if gt is not None:
        clock.enter("occupancy")
        centres = gt.occupancy_centres()
        pred = np.asarray(rep.query(centres))
        check_occupancy(pred, len(centres))
        out["iou"] = metrics.occupancy_iou(pred.reshape(gt.occupancy.shape) >= 0.5, gt.occupancy)
    if isinstance(rep, Renderable) and captures.test.size:
        clock.enter("render")
        out.update(image_metrics(rep, captures, run_dir, name, options))
    if isinstance(rep, Renderable) and captures.extrapolation.size:
        clock.enter("render extrapolation")
        out.update(extrapolation_metrics(rep, captures, run_dir, name, options))
    if isinstance(rep, HasSurface) and gt is not None:
        clock.enter("surface")
        out.update(geometry_metrics(rep, gt, options))
    if isinstance(rep, Distance) and gt is not None:
        from repbench.bench.harness.distance import score_distance

        clock.enter("distance")
        n = options.query_points if options.distance_points is None else options.distance_points
        # seed + 2: the query points and the geometry subsets use seed and seed + 1
        out.update(score_distance(rep, captures, n, options.seed + 2))
    clock.finish()


def query_rate(rep: Any, bounds: Any, options: MeasureOptions) -> dict[str, Any]:
    """ "query_points", "query_rate" (points per second) and "occupied_fraction" (occupancy
    >= 0.5) of `options.query_points` points uniform in `bounds` ((2, 3) min, max; seed
    `options.seed`)."""
    rng = np.random.default_rng(options.seed)
    lo, hi = bounds
    pts = rng.uniform(lo, hi, size=(options.query_points, 3))
    t = time.perf_counter()
    occ = np.asarray(rep.query(pts))
    dt = time.perf_counter() - t
    check_occupancy(occ, len(pts))
    return {
        "query_points": len(pts),
        "query_rate": len(pts) / dt if dt > 0 else math.inf,
        "occupied_fraction": float((occ >= 0.5).mean()) if len(occ) else None,
    }


class _EvalClock:
    """Times the evaluation stages of `measure`: wall seconds per stage into
    `out["eval_stage_s"]` as each ends, and on `finish` "eval_s" and "eval_cpu_s" in all."""

    def __init__(self, enter: Callable[[str], None], out: dict[str, Any]) -> None:
        self._enter = enter
        self._stages: dict[str, float] = {}
        out["eval_stage_s"] = self._stages
        self._out = out
        self._stage: str | None = None
        self._wall0, self._cpu0 = time.perf_counter(), cpu_seconds()
        self._t = self._wall0

    def enter(self, name: str) -> None:
        """End the current stage (if any) and enter `name`."""
        self._close()
        self._stage = name
        self._enter(name)

    def finish(self) -> None:
        self._close()
        self._out["eval_s"] = time.perf_counter() - self._wall0
        self._out["eval_cpu_s"] = cpu_seconds() - self._cpu0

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
