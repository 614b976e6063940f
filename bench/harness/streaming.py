"""Online mapping: a capture's train frames fed one at a time to an `Incremental` map.

This is how a robot's mapper receives its data: frames in timestamp order from a moving
camera. Two clocks:

- *fast* (as fast as possible): every frame is integrated; what is measured is the latency of
  each `integrate` call (wall and CPU seconds), the resident memory and the map's size after it.
- *realtime*: frame k arrives at its capture timestamp (or k / fps). The mapper's clock is the
  sum of its integration times (waiting for a frame that has not arrived yet moves it to that
  arrival); when it is free it takes the newest frame that has arrived and drops the ones it
  skipped, as iSDF does (frame = int(compute_time * fps)). The result says how many it kept.

At checkpoints (every `checkpoint_frames` integrated frames, and after the last) a callback
scores the map; that evaluation is off the mapper's clock, as are the memory and size readings.
What a map deferred to its next question (a Poisson solve, a mesh extraction) is timed at each
checkpoint as "ready_s", the wall seconds of the first query after the frames since the last
one: the latency a planner asking the map would see.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from repbench.bench.harness.process import cpu_seconds, maxrss_bytes, status_bytes
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.core.incremental import Incremental, frame_at, stream_header, stream_order

Clock = Literal["fast", "realtime"]
CLOCKS: tuple[Clock, ...] = ("fast", "realtime")
#: frames per second assumed for a capture without timestamps (the hemisphere's stored order)
DEFAULT_FPS = 10.0


@dataclass(frozen=True)
class StreamOptions:
    """How frames are fed.

    Attributes:
        clock: "fast" (every frame) or "realtime" (frames arrive on time; a busy mapper drops).
        fps: arrival rate in frames per second for "realtime"; None: the capture's own
            timestamps (DEFAULT_FPS where it has none).
        checkpoint_frames: score the map after every this many integrated frames (and after
            the last one).
        size_every: read the map's size after every this many frames (`size()` may save the
            map to measure it; it is off the mapper's clock either way).
    """

    clock: Clock = "fast"
    fps: float | None = None
    checkpoint_frames: int = 10
    size_every: int = 1

    def __post_init__(self) -> None:
        if self.clock not in CLOCKS:
            raise InputError(f"online clock must be one of {', '.join(CLOCKS)}, got {self.clock!r}")
        if self.fps is not None and not (math.isfinite(self.fps) and 0.01 <= self.fps <= 10_000):
            raise InputError(f"fps must be between 0.01 and 10000 frames per second, got {self.fps}")
        if not 1 <= self.checkpoint_frames <= 1_000_000:
            raise InputError(f"checkpoint_frames must be between 1 and 1000000, got {self.checkpoint_frames}")
        if not 1 <= self.size_every <= 1_000_000:
            raise InputError(f"size_every must be between 1 and 1000000, got {self.size_every}")


@dataclass(frozen=True)
class FrameRecord:
    """One integrated frame.

    Attributes:
        view: the frame's view index in the capture.
        arrival_s: when it arrived on the stream's clock (seconds from the first frame).
        start_s: when the mapper began it on its own clock, seconds (in "fast": the sum of
            the latencies before it; in "realtime": at or after its arrival).
        latency_s, cpu_s: wall and CPU seconds (all threads) of its `integrate` call.
        rss_bytes: the process's resident memory after it.
        size_bytes: the map's size after it, or None on frames where it was not read.
    """

    view: int
    arrival_s: float
    start_s: float
    latency_s: float
    cpu_s: float
    rss_bytes: int
    size_bytes: int | None


@dataclass
class StreamResult:
    """What one stream produced: per-frame records, dropped views and checkpoint scores."""

    clock: Clock
    fps: float
    frames_total: int
    frames: list[FrameRecord] = field(default_factory=list)
    dropped: list[int] = field(default_factory=list)
    checkpoints: list[dict[str, Any]] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """JSON-ready aggregates for a result row (see `latency_summary`)."""
        kept = len(self.frames)
        ready = [c["ready_s"] for c in self.checkpoints if isinstance(c.get("ready_s"), float)]
        return {
            "ready_median_s": float(np.median(ready)) if ready else None,
            "ready_max_s": max(ready) if ready else None,
            "clock": self.clock,
            "fps": self.fps,
            "frames_total": self.frames_total,
            "frames_kept": kept,
            "kept_fraction": kept / self.frames_total if self.frames_total else None,
            **latency_summary(self.frames),
            "mapper_s": (self.frames[-1].start_s + self.frames[-1].latency_s) if self.frames else 0.0,
        }

    def to_json(self) -> dict[str, Any]:
        """The whole series: the summary, every frame record, the dropped views, the checkpoints."""
        return {
            "summary": self.summary(),
            "frames": [asdict(f) for f in self.frames],
            "dropped": self.dropped,
            "checkpoints": self.checkpoints,
        }


def latency_summary(frames: list[FrameRecord]) -> dict[str, Any]:
    """Median, 95th percentile and max of the per-frame latencies (wall "latency_*_s" and
    CPU "cpu_*_s"), the least-squares slope of wall latency against the number of frames
    already integrated ("latency_slope_s_per_frame": near 0 when the cost does not grow with
    the map), and the resident-memory growth from the first frame to the last."""
    if not frames:
        return {"latency_median_s": None, "latency_p95_s": None, "latency_max_s": None}
    wall = np.array([f.latency_s for f in frames])
    cpu = np.array([f.cpu_s for f in frames])
    out: dict[str, Any] = {
        "latency_median_s": float(np.median(wall)),
        "latency_p95_s": float(np.percentile(wall, 95)),
        "latency_max_s": float(wall.max()),
        "cpu_median_s": float(np.median(cpu)),
        "cpu_p95_s": float(np.percentile(cpu, 95)),
        "cpu_max_s": float(cpu.max()),
        "latency_slope_s_per_frame": float(np.polyfit(np.arange(len(wall)), wall, 1)[0])
        if len(wall) > 1
        else 0.0,
        "rss_growth_bytes": int(frames[-1].rss_bytes - frames[0].rss_bytes),
    }
    sizes = [f.size_bytes for f in frames if f.size_bytes is not None]
    out["final_size_bytes"] = sizes[-1] if sizes else None
    return out


def arrival_times(
    captures: CaptureSet, order: NDArray[np.int64], fps: float | None
) -> tuple[NDArray[np.float64], float]:
    """(K,) arrival seconds of the frames `order` and the rate they arrive at.

    With `fps`, frame k arrives at k / fps. Else the capture's timestamps relative to the first
    frame's, and the rate is 1 / the median interval; a capture without timestamps arrives at
    DEFAULT_FPS.
    """
    n = len(order)
    if fps is None and captures.timestamps is not None and n > 1:
        t = captures.timestamps[order] - captures.timestamps[order[0]]
        step = float(np.median(np.diff(t)))
        if step > 0:
            return t.astype(np.float64), 1.0 / step
    rate = DEFAULT_FPS if fps is None else float(fps)
    return np.arange(n, dtype=np.float64) / rate, rate


Checkpoint = Callable[[Incremental, list[int]], dict[str, Any]]


def feed(
    rep: Incremental,
    captures: CaptureSet,
    options: StreamOptions,
    checkpoint: Checkpoint | None = None,
    size: Callable[[], int] | None = None,
    progress: Callable[[int, int], None] | None = None,
    timer: Callable[[], float] = time.perf_counter,
) -> StreamResult:
    """Stream `captures`' train frames into `rep` (already constructed, not begun).

    Args:
        rep: the map; `begin` is called here with the capture's header.
        captures: the capture set; its train views are the stream, in `stream_order`.
        options: the clock and the checkpoint interval.
        checkpoint: called as `checkpoint(rep, views_integrated)` off the mapper's clock; its
            dict is stored with "frames", "mapper_s" and "arrival_s" added.
        size: the map's size in bytes (usually `rep.size`), read off the clock.
        progress: called as `progress(frames_done, frames_total)` after each frame.
        timer: the wall clock the latencies are read from (a test passes a fake one).

    Returns:
        The per-frame records, dropped views and checkpoint results.
    """
    order = stream_order(captures)
    arrival, rate = arrival_times(captures, order, options.fps)
    stamps = captures.timestamps
    result = StreamResult(clock=options.clock, fps=rate, frames_total=len(order))
    rep.begin(stream_header(captures))
    probe = captures.bounds.mean(axis=0, keepdims=True)  # (1, 3): one point in the scene
    integrated: list[int] = []
    mapper, k = 0.0, 0
    while k < len(order):
        if options.clock == "realtime":
            mapper = max(mapper, float(arrival[k]))  # idle until the next frame arrives
            k = _skip_to_newest(arrival, order, k, mapper, result.dropped)
        view = int(order[k])
        frame = frame_at(captures, view, float(stamps[view]) if stamps is not None else float(arrival[k]))
        start = mapper
        latency, cpu = _timed_integrate(rep, frame, timer)
        mapper = start + latency
        integrated.append(view)
        n, last = len(integrated), k == len(order) - 1
        at_checkpoint = checkpoint is not None and (n % options.checkpoint_frames == 0 or last)
        # a map may defer work to its next question (a Poisson solve, a mesh extraction): the
        # first query after the frames since the last checkpoint pays it, and is timed first
        ready_s = _first_query_s(rep, probe, timer) if at_checkpoint else None
        bytes_now = size() if size is not None and (n % options.size_every == 0 or last) else None
        result.frames.append(
            FrameRecord(view, float(arrival[k]), start, latency, cpu, rss_bytes(), bytes_now)
        )
        if at_checkpoint and checkpoint is not None:
            mark = {"frames": n, "mapper_s": mapper, "arrival_s": float(arrival[k]), "ready_s": ready_s}
            result.checkpoints.append({**mark, **checkpoint(rep, list(integrated))})
        k += 1
        if progress is not None:
            progress(k, len(order))
    if checkpoint is not None and not integrated:
        result.checkpoints.append({"frames": 0, "mapper_s": 0.0, "arrival_s": 0.0, **checkpoint(rep, [])})
    return result


def _timed_integrate(rep: Incremental, frame: Any, timer: Callable[[], float]) -> tuple[float, float]:
    """`rep.integrate(frame)`; returns its (wall seconds by `timer`, CPU seconds of this process)."""
    wall0, cpu0 = timer(), cpu_seconds()
    rep.integrate(frame)
    return timer() - wall0, cpu_seconds() - cpu0


def rss_bytes() -> int:
    """This process's resident memory in bytes (VmRSS; the life's peak where there is none)."""
    rss = status_bytes("VmRSS")
    return rss if rss is not None else maxrss_bytes()


def _skip_to_newest(
    arrival: NDArray[np.float64], order: NDArray[np.int64], k: int, now: float, dropped: list[int]
) -> int:
    """The position of the newest frame that has arrived by `now` (at least `k`); the frames
    from `k` up to it are appended to `dropped` (the real-time rule of the module doc)."""
    newest = int(np.searchsorted(arrival, now, side="right")) - 1
    if newest > k:
        dropped.extend(int(v) for v in order[k:newest])
        return newest
    return k


def _first_query_s(rep: Any, probe: NDArray[np.float64], timer: Callable[[], float]) -> float | None:
    """Wall seconds of one `query` of `probe` (None for a map without `query`)."""
    query = getattr(rep, "query", None)
    if query is None:
        return None
    t = timer()
    query(probe)
    return timer() - t
