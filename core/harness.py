"""Build and measure each plugin in its own process, with a time limit.

The parent hands a child process (multiprocessing "spawn": no forked torch/Open3D threads)
the plugin as (module, qualname, params), the capture folder and the run folder. The child
imports the class, builds it from the train views, saves it, and measures it: bytes on disk,
build wall/CPU time and peak RSS (its own `getrusage(RUSAGE_SELF)`, so no other plugin's
memory counts), query rate, held-out view quality and geometry against the ground truth. It
sends the row back through a pipe and exits. The parent stays light: it polls the child's
memory and CPU time with psutil, kills it at the time limit, and turns a crash (non-zero exit,
a signal), a hang (timeout) or an exception (traceback) into a failed row with the reason.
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
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core import metrics
from repbench.core.representation import Representation

# how often the parent looks at the child: memory peaks shorter than this can be missed by the
# parent's poll, but the child's own ru_maxrss catches them
POLL_S = 0.1
# seconds a child may take to start Python and import the harness before its clock starts
STARTUP_GRACE_S = 60.0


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
    """

    name: str
    module: str
    qualname: str
    params: dict[str, Any]
    source_file: str | None = None

    @classmethod
    def from_class(cls, rep_cls: type[Representation], params: Any) -> PluginJob:
        """A job for `rep_cls` with `params` (a `RepParams` instance)."""
        try:
            source = inspect.getsourcefile(rep_cls)
        except TypeError:
            source = None
        return cls(rep_cls.name, rep_cls.__module__, rep_cls.__qualname__, params.to_dict(), source)


@dataclass(frozen=True)
class MeasureOptions:
    """How each plugin is measured.

    Attributes:
        timeout_s: wall seconds the plugin may take in all (import, build and measurements),
            counted from the child's first message, so a slow interpreter start on a loaded
            machine does not eat into it (the start itself gets `STARTUP_GRACE_S` more); None:
            no limit.
        query_points: points uniform in the capture bounds for the query rate.
        surface_points: points asked of `surface_points(n)` for Chamfer and F-score.
        gt_points: ground-truth surface points used (a fixed random subset when there are more).
        saved_renders: how many held-out views to save as PNG for the report's grid.
        fscore_fraction: F-score threshold as a fraction of the ground truth's bbox diagonal.
        seed: seed of the query points and subsets.
    """

    timeout_s: float | None = 900.0
    query_points: int = 1_000_000
    surface_points: int = 100_000
    gt_points: int = 100_000
    saved_renders: int = 3
    fscore_fraction: float = 0.01
    seed: int = 0


@dataclass
class _ChildWatch:
    """What the parent sees of a running child."""

    stage: str = "starting"
    started: float | None = None  # perf_counter of the child's first message
    peak_rss: int = 0
    cpu_s: float = 0.0
    messages: list[tuple[str, Any]] = field(default_factory=list)


Progress = Callable[[str, str, float], None]


# ----------------------------------------------------------------------------- parent
def run_plugin(
    job: PluginJob,
    captures_dir: Path,
    run_dir: Path,
    options: MeasureOptions,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Run one plugin in a fresh child process and return its row (never raises for plugin faults).

    Args:
        job: the plugin to build.
        captures_dir: a capture folder `load_captures` reads.
        run_dir: the run folder (the child writes maps/ and renders/ there).
        options: measurement settings and the time limit.
        progress: called as `progress(name, stage, elapsed_s)` when the stage changes.

    Returns:
        The row: status "ok" or "failed" with "error" (the reason) and "stage" (where it failed).
    """
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(
        target=child_main,
        args=(send, job, str(Path(captures_dir).resolve()), str(Path(run_dir).resolve()), options),
        name=f"repbench-{job.name}",
    )
    t0 = time.perf_counter()
    proc.start()
    send.close()  # the parent only reads; EOF then means the child is gone
    watch = _ChildWatch()
    ps = _ps_process(proc.pid)
    result: dict[str, Any] | None = None
    failure: dict[str, Any] | None = None
    timed_out = False
    try:
        while True:
            _sample(ps, watch)
            got = _drain(recv, watch, job.name, t0, progress)
            if got is not None:
                kind, payload = got
                if kind == "result":
                    result = payload
                else:
                    failure = payload
                break
            if not proc.is_alive():
                got = _drain(recv, watch, job.name, t0, progress)
                if got is not None:
                    result, failure = (got[1], None) if got[0] == "result" else (None, got[1])
                break
            if _over_time(watch, t0, options.timeout_s):
                timed_out = True
                break
    finally:
        if timed_out or failure is not None or result is not None:
            proc.join(timeout=5.0 if not timed_out else 0.0)
        _kill_tree(ps, proc)
        recv.close()
    wall = time.perf_counter() - t0
    row: dict[str, Any] = {"name": job.name, "params": job.params}
    if result is not None:
        row.update(result)
        row.update(status="ok", error=None, stage=None)
    elif failure is not None:
        row.update(failure.get("partial", {}))
        row.update(
            status="failed",
            stage=failure["stage"],
            error=failure["error"],
            traceback=failure.get("traceback"),
        )
    elif timed_out:
        row.update(
            status="failed",
            stage=watch.stage,
            error=f"timeout: killed after {options.timeout_s:g} s (during {watch.stage})",
        )
    else:
        row.update(status="failed", stage=watch.stage, error=_exit_reason(proc.exitcode, watch.stage))
    row.update(
        child_wall_s=wall,
        child_peak_rss_bytes=watch.peak_rss or None,
        child_cpu_s=watch.cpu_s or None,
        exitcode=proc.exitcode,
    )
    return row


def _ps_process(pid: int | None) -> Any:
    import psutil

    try:
        return psutil.Process(pid)
    except (psutil.Error, TypeError):
        return None


def _sample(ps: Any, watch: _ChildWatch) -> None:
    """Add the child's (and its own children's) RSS and CPU time to the watch."""
    import psutil

    if ps is None:
        return
    try:
        with ps.oneshot():
            rss = ps.memory_info().rss
            t = ps.cpu_times()
            cpu = t.user + t.system + t.children_user + t.children_system
        for sub in ps.children(recursive=True):
            with contextlib.suppress(psutil.Error):
                rss += sub.memory_info().rss
    except psutil.Error:
        return
    watch.peak_rss = max(watch.peak_rss, rss)
    watch.cpu_s = max(watch.cpu_s, cpu)


def _drain(
    recv: Any, watch: _ChildWatch, name: str, t0: float, progress: Progress | None
) -> tuple[str, Any] | None:
    """Read pending messages; return the final ("result" | "failure", payload) if one came."""
    while True:
        try:
            if not recv.poll(POLL_S):
                return None
            kind, payload = recv.recv()
        except (EOFError, OSError):
            return None
        if watch.started is None:
            watch.started = time.perf_counter()
        if kind == "stage":
            watch.stage = payload
            if progress is not None:
                progress(name, payload, time.perf_counter() - t0)
        else:
            return kind, payload


def _over_time(watch: _ChildWatch, t0: float, timeout_s: float | None) -> bool:
    if timeout_s is None:
        return False
    now = time.perf_counter()
    if watch.started is None:
        return now - t0 > timeout_s + STARTUP_GRACE_S
    return now - watch.started > timeout_s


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
def child_main(conn: Any, job: PluginJob, captures_dir: str, run_dir: str, options: MeasureOptions) -> None:
    """Entry point of the child process: build, save, measure, send the row, exit.

    Plugins' prints go to stderr, so `repbench run --json` keeps stdout clean.
    """
    with contextlib.suppress(OSError, ValueError):
        sys.stdout.flush()
        os.dup2(2, 1)
    _thread_lock_for_tqdm()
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
    """
    import psutil

    from repbench.core.representation import HasSurface, Renderable
    from repbench.datasets.formats import load_captures

    enter("load captures")
    captures = load_captures(captures_dir)
    train = captures.train_set()

    enter("build")
    rep = rep_cls(params)
    out["baseline_rss_bytes"] = int(psutil.Process().memory_info().rss)
    wall0, cpu0 = time.perf_counter(), _rusage_cpu()
    rep.build(train)
    out["build_s"] = time.perf_counter() - wall0
    out["cpu_s"] = _rusage_cpu() - cpu0
    # the high-water mark of this process: the loaded captures plus everything build needed
    out["peak_rss_bytes"] = _maxrss_bytes()
    out["build_info"] = rep.build_info()

    enter("save")
    map_path = run_dir / "maps" / f"{rep_cls.name}{rep_cls.suffix}"
    saved = Path(rep.save(map_path))
    out["map_file"] = str(saved.relative_to(run_dir)) if saved.is_relative_to(run_dir) else str(saved)
    out["file_bytes"] = saved.stat().st_size
    out["size_bytes"] = int(rep.size())

    enter("query")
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
        enter("occupancy")
        centres = gt.occupancy_centres()
        pred = np.asarray(rep.query(centres))
        _check_occupancy(pred, len(centres))
        out["iou"] = metrics.occupancy_iou(pred.reshape(gt.occupancy.shape) >= 0.5, gt.occupancy)

    if isinstance(rep, Renderable) and captures.test.size:
        enter("render")
        out.update(image_metrics(rep, captures, run_dir, rep_cls.name, options))
    if isinstance(rep, HasSurface) and gt is not None:
        enter("surface")
        out.update(geometry_metrics(rep, gt, options))


def _check_occupancy(occ: NDArray[Any], n: int) -> None:
    if occ.shape != (n,):
        raise ValueError(f"query returned shape {occ.shape}, expected ({n},)")
    if n and not (np.isfinite(occ).all() and occ.min() >= 0 and occ.max() <= 1):
        raise ValueError("query returned values outside [0, 1]")


def image_metrics(
    rep: Any, captures: Any, run_dir: Path, name: str, options: MeasureOptions
) -> dict[str, Any]:
    """PSNR (whole and object pixels), SSIM and LPIPS on the held-out views of a `Renderable`.

    PSNR is of the MSE pooled over all test views (as the constant baselines it is compared
    with); SSIM and LPIPS are means over views. The first `options.saved_renders` renders are
    saved as `run_dir/renders/<name>/view_<index>.png`.
    """
    from PIL import Image

    preds, targets, masks, seconds = [], [], [], []
    for k, i in enumerate(captures.test.tolist()):
        t = time.perf_counter()
        rgb, _depth = rep.render(captures.cameras[i])
        seconds.append(time.perf_counter() - t)
        rgb = np.asarray(rgb, np.float32)
        target = captures.target_rgb(i)
        if rgb.shape != target.shape:
            raise ValueError(f"render returned shape {rgb.shape}, expected {target.shape}")
        preds.append(np.clip(rgb, 0, 1))
        targets.append(target)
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
        # pooled over all test views, like the constant baselines it is compared with
        "psnr": metrics.psnr(p, g),
        "psnr_object": metrics.psnr(p, g, m),
        "psnr_views": [metrics.psnr(a, b) for a, b in zip(p, g, strict=True)],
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
    out["collapsed"] = metrics.is_collapsed(out["psnr"], baselines)
    return out


def geometry_metrics(rep: Any, gt: Any, options: MeasureOptions) -> dict[str, Any]:
    """Chamfer-L1 (metres) and F-score of a `HasSurface`'s points against the ground-truth surface."""
    pred = np.asarray(rep.surface_points(options.surface_points), np.float64)
    if pred.ndim != 2 or pred.shape[1] != 3:
        raise ValueError(f"surface_points returned shape {pred.shape}, expected (n, 3)")
    ref = np.asarray(gt.surface_points, np.float64)
    if len(ref) > options.gt_points:
        rng = np.random.default_rng(options.seed + 1)
        ref = ref[rng.choice(len(ref), options.gt_points, replace=False)]
    threshold = options.fscore_fraction * gt.diagonal
    f = metrics.fscore(pred, ref, threshold)
    return {
        "chamfer_l1": metrics.chamfer_l1(pred, ref),
        "fscore": f["fscore"],
        "precision": f["precision"],
        "recall": f["recall"],
        "fscore_threshold": threshold,
    }
