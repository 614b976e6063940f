"""A benchmark run as a library call: choose the plugins and their params, build and measure each.

`run_benchmark` builds every selected plugin on one capture set, one after another, each in
its own child process (`harness.parent.run_plugin`), writing each row to the run folder as it exists
(`results.RunFolder`); `write_report_or_reason` then writes the report (`report`). The CLI's
`repbench run` is these calls behind click options; a script can make them directly.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from repbench.bench.environment import collect_environment
from repbench.bench.harness import parent
from repbench.bench.harness.job import MeasureOptions, PluginJob
from repbench.bench.harness.memory_cap import memory_capped
from repbench.bench.harness.pool import run_in_threads
from repbench.bench.results import ResultRow, RunFolder
from repbench.core.atomic import atomic_path
from repbench.core.errors import InputError, ParamError
from repbench.core.incremental import check_stream
from repbench.core.registry import Registry
from repbench.core.representation import Representation

# called as on_event(kind, data): "plugin" ({"name", "index", "total"}) as a plugin starts,
# "stage" ({"name", "stage", "elapsed_s"}) as its child moves on, "row" ({"row", "done",
# "total"}) when it has finished
Event = Callable[[str, dict[str, Any]], None]


def select_plugins(registry: Registry, names: Sequence[str]) -> dict[str, type[Representation]]:
    """The classes of `names` (each once, in the order given); every registered one when empty.

    Raises:
        InputError: an unknown plugin (the available ones listed), or nothing registered.
    """
    chosen = list(dict.fromkeys(names)) if names else registry.names()
    if not chosen:
        raise InputError("no representations registered; see `repbench list`")
    return {n: registry.get(n) for n in chosen}


def plugin_params(cls: type[Representation], profile: str, overrides: Mapping[str, str]) -> Any:
    """The profile's params of `cls` with `--set` overrides (text) applied.

    Raises:
        ParamError: an unknown parameter or a bad value, naming `plugin.field`.
    """
    base = cls.profile_params(profile)
    if not overrides:
        return base
    parsed = cls.Params.from_strings(dict(overrides), owner=cls.name)
    return dataclasses.replace(base, **{k: getattr(parsed, k) for k in overrides})


def default_workers(classes: Mapping[str, type[Representation]], params: Mapping[str, Any]) -> int:
    """Plugins to build at once by default: the usable CPU cores over the most threads one
    plugin's build uses (`PluginJob.threads`), at most one per plugin, at least one."""
    from repbench.bench.environment import usable_cpus

    threads = max((PluginJob.from_class(cls, params[n]).threads for n, cls in classes.items()), default=1)
    return max(1, min(len(classes), usable_cpus() // max(1, threads)))


def check_cuda_devices(params: Mapping[str, Any]) -> None:
    """Refuse a CUDA device when torch sees none, before any child starts.

    Args:
        params: plugin name -> its `RepParams`; any field named `device` whose value starts
            with "cuda" ("cuda", "cuda:1") needs `torch.cuda.is_available()`.

    Raises:
        ParamError: naming the plugin, the value and why.
    """
    wanted = [
        (name, str(value))
        for name, p in params.items()
        if isinstance(value := getattr(p, "device", None), str) and value.strip().lower().startswith("cuda")
    ]
    if not wanted:
        return
    reason = _cuda_missing_reason()
    if reason is None:
        return
    name, value = wanted[0]
    raise ParamError(f"{name}.device={value}: CUDA is not available: {reason}; use device=cpu")


def _cuda_missing_reason() -> str | None:
    """Why torch cannot use CUDA here; None when it can."""
    try:
        import torch
    except ImportError:
        return "torch is not installed"
    if torch.cuda.is_available():
        return None
    if torch.version.cuda is None:
        return "this torch has no CUDA support"
    return "torch.cuda.is_available() is False (no CUDA device or driver)"


def capture_baselines(captures: Any) -> dict[str, float]:
    """PSNR (dB) of constant predictions on the capture's test views ({} without test views)."""
    from repbench.core.metrics import constant_baselines

    targets = [captures.target_rgb(i) for i in captures.test.tolist()]
    return constant_baselines(np.stack(targets), captures.background) if targets else {}


def run_benchmark(
    classes: Mapping[str, type[Representation]],
    params: Mapping[str, Any],
    captures_dir: Path,
    run_dir: Path,
    options: MeasureOptions,
    *,
    profile: str = "quick",
    memory_limit_bytes: int | None = None,
    on_event: Event | None = None,
    workers: int = 1,
) -> list[ResultRow]:
    """Run the plugins into `run_dir`, `workers` at a time; returns their rows in run order.

    Args:
        classes: plugin name -> class, in run order (`select_plugins`).
        params: plugin name -> its params (`plugin_params`).
        captures_dir: the capture folder every plugin builds from.
        run_dir: the run folder to make (it must not hold a run).
        options: how each plugin is measured, with its time limit.
        profile: the profile the params came from (recorded in run.json).
        memory_limit_bytes: each plugin's memory limit; None: no limit.
        on_event: progress, see `Event`.
        workers: plugins built at once, each in its own child (`harness.pool`). Above 1 the
            costliest start first (`PluginJob.expected_cpu_s` of `profile`), so that the
            longest build does not start last; each child's limit counts its own CPU time,
            so a concurrent build does not make it fail.

    The capture set is read (and validated) before the run folder is made, so bad input
    leaves nothing behind. The report is the caller's (`write_report_or_reason`). On Ctrl-C
    the run folder is marked interrupted, the report of the finished rows written, and
    `KeyboardInterrupt` raised again.
    """
    from repbench.datasets.formats import load_captures

    with memory_capped(memory_limit_bytes, str(captures_dir)):  # the parent under the children's limit
        captures = load_captures(captures_dir, options.capture_format, options.capture_split)
    if options.online is not None:
        check_stream(captures)  # a frame every online map would refuse: bad input, before any child
    jobs = [PluginJob.from_class(classes[n], params[n]) for n in classes]
    info = _run_info(captures, captures_dir, jobs, classes, options, profile)
    info |= {"memory_limit_bytes": memory_limit_bytes, "interrupted": False, "workers": workers}
    folder = _start_folder(run_dir, info, captures, options, profile)
    try:
        if workers <= 1:
            return [
                _run_one(job, index, jobs, captures_dir, folder, options, memory_limit_bytes, on_event)
                for index, job in enumerate(jobs, 1)
            ]
        return _run_concurrently(
            jobs, workers, profile, captures_dir, folder, options, memory_limit_bytes, on_event
        )
    except KeyboardInterrupt:
        # what finished is on disk already; say the run is incomplete, report it, give up
        folder.mark_interrupted()
        if folder.read_rows():
            write_report_or_reason(folder.root)
        raise


def _start_folder(
    run_dir: Path, info: dict[str, Any], captures: Any, options: MeasureOptions, profile: str
) -> RunFolder:
    """Make the run folder with its run.json (`info`), environment and ground-truth views."""
    folder = RunFolder(run_dir)
    folder.create()
    folder.write_run_info(info)
    folder.write_environment(
        collect_environment(
            seeds={"query_points": options.seed, "captures": captures.metadata.get("seed")},
            extra={"profile": profile},
        )
    )
    _save_ground_truth_views(captures, folder, options.saved_renders)
    return folder


def _run_one(
    job: PluginJob,
    index: int,
    jobs: list[PluginJob],
    captures_dir: Path,
    folder: RunFolder,
    options: MeasureOptions,
    memory_limit_bytes: int | None,
    on_event: Event | None,
) -> ResultRow:
    """Build and measure one plugin, write its row; returns the row."""
    emit = on_event or (lambda kind, data: None)
    emit("plugin", {"name": job.name, "index": index, "total": len(jobs)})
    stage = _stage_emitter(emit)
    # through the module, so a test (or a wrapper) that replaces parent.run_plugin is used
    row = parent.run_plugin(
        job, captures_dir, folder.root, options, stage, memory_limit_bytes=memory_limit_bytes
    )
    folder.write_result(row, [j.name for j in jobs])
    emit("row", {"row": row, "done": index, "total": len(jobs)})
    return row


def _run_concurrently(
    jobs: list[PluginJob],
    workers: int,
    profile: str,
    captures_dir: Path,
    folder: RunFolder,
    options: MeasureOptions,
    memory_limit_bytes: int | None,
    on_event: Event | None,
) -> list[ResultRow]:
    """`_run_one` for every job on `workers` threads, costliest first; rows in `jobs` order."""
    emit = on_event or (lambda kind, data: None)
    names = [j.name for j in jobs]
    costliest = costliest_first(jobs, profile)

    def build(job: PluginJob) -> ResultRow:
        emit("plugin", {"name": job.name, "index": names.index(job.name) + 1, "total": len(jobs)})
        stage = _stage_emitter(emit)
        return parent.run_plugin(
            job, captures_dir, folder.root, options, stage, memory_limit_bytes=memory_limit_bytes
        )

    done: dict[str, ResultRow] = {}
    for job, row in run_in_threads(costliest, build, workers):
        if isinstance(row, Exception):  # the harness's own fault, not the plugin's
            error = f"run: {type(row).__name__}: {row}"
            row = ResultRow(name=job.name, params=job.params, status="failed", stage=None, error=error)
        folder.write_result(row, names)  # here, on the one thread that writes the folder
        done[job.name] = row
        emit("row", {"row": row, "done": len(done), "total": len(jobs)})
    return [done[n] for n in names]


def costliest_first(jobs: Sequence[PluginJob], profile: str) -> list[PluginJob]:
    """`jobs` by their declared cost in `profile` (`expected_cpu_s`), highest first; a job that
    declares none counts as free, and equal costs keep the run order."""
    return sorted(jobs, key=lambda j: -j.expected_cpu_s.get(profile, 0.0))


def _stage_emitter(emit: Event) -> Callable[[str, str, float], None]:
    """The harness's stage callback, as the run's "stage" event."""

    def stage(name: str, text: str, elapsed: float) -> None:
        emit("stage", {"name": name, "stage": text, "elapsed_s": elapsed})

    return stage


def write_report_or_reason(run_dir: Path) -> str | None:
    """Write the run's report; None on success, else why not (a full disk, a read-only folder).

    The rows are on disk before the report is written, so a failure here loses nothing else.
    """
    from repbench.bench.report.run_report import write_report

    try:
        write_report(run_dir)
    except OSError as exc:
        return os_reason(exc)
    return None


def os_reason(exc: OSError) -> str:
    """The OS's words and the file, e.g. "No space left on device (RUN/report.html)"."""
    where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
    return f"{exc.strerror or exc}{where}"


def _run_info(
    captures: Any,
    captures_dir: Path,
    jobs: list[PluginJob],
    classes: Mapping[str, type[Representation]],
    options: MeasureOptions,
    profile: str,
) -> dict[str, Any]:
    """run.json: when, the profile, the capture set, the plugins and their params, the options."""
    return {
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "profile": profile,
        "captures": {
            "path": str(captures_dir),
            "views": captures.num_views,
            "image_size": list(captures.image_size),
            "train": captures.train.tolist(),
            "test": captures.test.tolist(),
            "ground_truth": captures.ground_truth is not None,
            "metadata": captures.metadata,
        },
        "plugins": [
            {
                "name": j.name,
                "class": f"{j.module}.{j.qualname}",
                "params": j.params,
                "description": classes[j.name].description,
            }
            for j in jobs
        ],
        "options": dataclasses.asdict(options),
        "baselines": capture_baselines(captures),
        "render_views": captures.test.tolist()[: options.saved_renders],
    }


def _save_ground_truth_views(captures: Any, folder: RunFolder, count: int) -> None:
    """The first `count` test views' targets as PNG, beside the plugins' renders of them."""
    from PIL import Image

    for i in captures.test.tolist()[:count]:
        path = folder.render_path("ground_truth", i)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            Image.fromarray(np.round(captures.target_rgb(i) * 255).astype(np.uint8)).save(tmp, format="PNG")
