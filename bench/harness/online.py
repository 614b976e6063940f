"""One plugin measured online: its map grown frame by frame, inside the harness's child.

`measure_online` replaces the batch `build` of `bench.harness.measure` when a run is online
(`repbench run --online`). For each clock asked (`bench.streaming`: "fast", "realtime") a new
map is streamed the capture's train frames; the per-frame records and the checkpoints' anytime
scores go to `online/<plugin>.json` in the run folder, their aggregates to the row's "online"
entry. The map the row's usual metrics then describe is the last clock's ("realtime" when it
ran: what a robot at the capture's frame rate ends with). With `batch_baseline` the plugin's
batch `build` is scored by the same scorer, and the row gives the online-minus-batch
difference of each headline metric.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from repbench.bench.harness.online_scores import CheckpointOptions, CheckpointScorer
from repbench.bench.harness.streaming import CLOCKS, Clock, StreamOptions, feed
from repbench.core.atomic import write_json, write_text
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.core.incremental import Incremental
from repbench.core.representation import Representation

#: the metrics compared between the online map and the batch map
HEADLINE = ("psnr", "fscore", "distance_mae")
#: the folder of the per-frame series inside a run folder
SERIES_DIR = "online"


@dataclass(frozen=True)
class OnlineOptions:
    """How a run streams its frames.

    Attributes:
        clocks: the clocks to stream under, in order ("fast", "realtime"); the last one's
            map is the row's.
        fps: arrival rate for "realtime"; None: the capture's timestamps.
        checkpoint_frames: anytime scores after every this many integrated frames.
        checkpoint_views: test views rendered at a checkpoint (a fixed, evenly spaced subset).
        batch_baseline: also build the batch map and score it the same way.
    """

    clocks: tuple[Clock, ...] = CLOCKS
    fps: float | None = None
    checkpoint_frames: int = 10
    checkpoint_views: int = 4
    batch_baseline: bool = True

    def __post_init__(self) -> None:
        if (
            not self.clocks
            or any(c not in CLOCKS for c in self.clocks)
            or len(set(self.clocks)) != len(self.clocks)
        ):
            raise InputError(
                f"online clocks must be distinct names of {', '.join(CLOCKS)}, got {self.clocks}"
            )
        if not 1 <= self.checkpoint_views <= 10_000:
            raise InputError(f"checkpoint_views must be between 1 and 10000, got {self.checkpoint_views}")
        # the remaining bounds are StreamOptions'
        StreamOptions(fps=self.fps, checkpoint_frames=self.checkpoint_frames)


def not_online(rep_cls: type[Representation[Any]]) -> str | None:
    """Why `rep_cls` cannot be measured online, or None when it has the `Incremental` capability."""
    if isinstance(rep_cls, Incremental):
        return None
    reason = getattr(rep_cls, "online_not_applicable", None)
    return (
        f"no online mode: {reason}"
        if reason
        else "no online mode (the plugin does not implement Incremental)"
    )


def measure_online(
    rep_cls: type[Representation[Any]],
    params: Any,
    captures: CaptureSet,
    run_dir: Path,
    options: OnlineOptions,
    out: dict[str, Any],
    enter: Callable[[str], None],
    seed: int = 0,
    streamed: Callable[[], None] | None = None,
) -> Representation[Any]:
    """Stream the train frames into a new `rep_cls(params)` per clock; fill `out`; return the last map.

    Fills "online" ({clock: summary, "series_file", "batch", "final", "delta"}), "build_s"
    (the last clock's integration seconds, the sum of its frames' latencies: checkpoints and
    waits for frames excluded) and "cpu_s" (their CPU seconds). `streamed` is called when the streams are done, before the
    batch baseline (the caller reads its memory high-water mark there). The caller measures
    the returned map as it measures a batch one.
    """
    scorer = CheckpointScorer(captures, CheckpointOptions(test_views=options.checkpoint_views, seed=seed))
    online: dict[str, Any] = {}
    out["online"] = online
    series: dict[str, Any] = {}
    rep: Any = None
    for clock in options.clocks:
        enter(f"stream {clock}")
        rep = rep_cls(params)
        # the size is read where the quality is: `size()` may save the whole map (seconds)
        every = options.checkpoint_frames
        stream = StreamOptions(clock=clock, fps=options.fps, checkpoint_frames=every, size_every=every)
        result = feed(rep, captures, stream, scorer, size=rep.size)
        series[clock] = result.to_json()
        online[clock] = result.summary()
        # the build time of an online map is its integration time (the realtime clock's
        # waits for frames to arrive are in online[clock]["mapper_s"])
        out["build_s"] = math.fsum(f.latency_s for f in result.frames)
        out["cpu_s"] = math.fsum(f.cpu_s for f in result.frames)
    path = run_dir / SERIES_DIR / f"{rep_cls.name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json(path, series)
    write_text(path.with_suffix(".csv"), frames_csv(series))
    online["series_file"] = str(path.relative_to(run_dir))
    if streamed is not None:
        streamed()
    if options.batch_baseline:
        enter("batch baseline")
        online.update(compare_with_batch(rep_cls, params, rep, captures, scorer))
    assert rep is not None
    built: Representation[Any] = rep
    return built


def compare_with_batch(
    rep_cls: type[Representation[Any]],
    params: Any,
    online_map: Any,
    captures: CaptureSet,
    checkpoints: CheckpointScorer,
) -> dict[str, Any]:
    """The online map and the plugin's batch `build` of the same train frames, scored by the
    checkpoints' scorer on every test view: {"batch": scores, "final": scores, "delta": online -
    batch} for the `HEADLINE` metrics (a metric either map lacks is left out of "delta")."""
    scorer = checkpoints.with_test_views(max(1, len(captures.test)))
    views = [int(v) for v in captures.train]
    batch_map = rep_cls(params)
    batch_map.build(captures.train_set())
    batch = {k: v for k, v in scorer(batch_map, views).items() if k in HEADLINE}
    del batch_map  # freed before the online map is scored, which allocates again
    final = {k: v for k, v in scorer(online_map, views).items() if k in HEADLINE}
    delta = {
        k: final[k] - batch[k]
        for k in HEADLINE
        if isinstance(final.get(k), float) and isinstance(batch.get(k), float)
    }
    return {"batch": batch, "final": final, "delta": delta}


#: the columns of `online/<plugin>.csv`, one row per integrated frame of each clock
FRAME_COLUMNS = ("clock", "view", "arrival_s", "start_s", "latency_s", "cpu_s", "rss_bytes", "size_bytes")


def frames_csv(series: dict[str, Any]) -> str:
    """The per-frame records of every clock of `series` as CSV text (pandas-readable; an
    empty cell where a frame's size was not read)."""
    import csv
    import io

    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(FRAME_COLUMNS)
    for clock, stream in series.items():
        for f in stream["frames"]:
            writer.writerow([clock, *("" if f[k] is None else f[k] for k in FRAME_COLUMNS[1:])])
    return buf.getvalue()
