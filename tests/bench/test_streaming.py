"""bench.streaming: the order frames are fed in, the real-time drop rule, checkpoints."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from repbench.bench.harness.online_scores import CheckpointOptions, CheckpointScorer
from repbench.bench.harness.streaming import StreamOptions, arrival_times, feed, latency_summary
from repbench.core.analytic import analytic_captures
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.core.incremental import Frame, FrameGate


class FakeClock:
    """A wall clock that only the toy mapper moves."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class ToyMap:
    """An `Incremental` that keeps the depth points of the frames it got, each costing `cost` s."""

    def __init__(self, clock: FakeClock, cost: float) -> None:
        self.clock, self.cost = clock, cost
        self.views: list[int] = []
        self.points = np.zeros((0, 3))

    def begin(self, header: CaptureSet) -> None:
        assert header.num_views == 0
        self.gate = FrameGate(header)

    def integrate(self, frame: Frame) -> None:
        self.gate.check(frame)
        pts, _valid = frame.camera.unproject(frame.depth)
        self.points = np.concatenate([self.points, pts])
        self.views.append(frame.index)
        self.clock.now += self.cost
        self.gate.accept(frame)

    def surface_points(self, n: int) -> np.ndarray:
        if not len(self.points):
            return np.zeros((0, 3), np.float32)
        return self.points[np.linspace(0, len(self.points) - 1, n).astype(int)].astype(np.float32)


@pytest.fixture(scope="module")
def path_captures() -> CaptureSet:
    """12 views of 32x24 stamped 0.1 s apart in reverse stored order (so order matters)."""
    caps = analytic_captures("sphere", size=0.5, views=12, width=32, height=24)
    caps.timestamps = (11 - np.arange(12)) * 0.1
    return caps


def test_fast_clock_integrates_every_train_frame_in_time_order(path_captures: CaptureSet) -> None:
    clock = FakeClock()
    toy = ToyMap(clock, 0.02)
    got = feed(toy, path_captures, StreamOptions(clock="fast", checkpoint_frames=4), timer=clock)
    train = path_captures.train
    expected = train[np.argsort(path_captures.timestamps[train], kind="stable")].tolist()
    assert toy.views == expected and [f.view for f in got.frames] == expected
    assert got.dropped == [] and got.summary()["kept_fraction"] == 1.0
    # the mapper's clock is the sum of the latencies before each frame
    assert [f.start_s for f in got.frames] == pytest.approx([0.02 * k for k in range(len(expected))])
    assert got.summary()["latency_median_s"] == pytest.approx(0.02)


def test_realtime_keeps_the_newest_arrived_frame_and_drops_the_rest(path_captures: CaptureSet) -> None:
    caps = path_captures.subset(np.arange(12))  # every view a train view
    caps.timestamps = np.arange(12) * 0.1  # 10 Hz
    clock = FakeClock()
    toy = ToyMap(clock, 0.25)
    got = feed(toy, caps, StreamOptions(clock="realtime"), timer=clock)
    # frame 0 at 0 s ends at 0.25: frames 1, 2 have arrived, the newest (2) is taken; 2 ends
    # at 0.5 (frames 3-5 arrived, 5 taken); 5 ends at 0.75 (7 taken); 7 at 1.0 (10); 10 at 1.25 (11)
    assert toy.views == [0, 2, 5, 7, 10, 11]
    assert got.dropped == [1, 3, 4, 6, 8, 9]
    assert got.summary()["kept_fraction"] == pytest.approx(6 / 12)
    assert got.fps == pytest.approx(10.0)
    # a mapper faster than the camera waits for each frame and keeps all of them
    fast = feed(ToyMap(clock, 0.05), caps, StreamOptions(clock="realtime"), timer=clock)
    assert fast.dropped == [] and [f.start_s for f in fast.frames] == pytest.approx(np.arange(12) * 0.1)


def test_fps_overrides_the_timestamps(path_captures: CaptureSet) -> None:
    order = np.arange(5)
    t, rate = arrival_times(path_captures, order, fps=4.0)
    assert rate == 4.0 and t.tolist() == [0.0, 0.25, 0.5, 0.75, 1.0]
    caps = path_captures.subset(order)
    caps.timestamps = None
    t, rate = arrival_times(caps, order, fps=None)
    assert rate == 10.0 and t == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])


def test_checkpoints_every_k_frames_and_after_the_last(path_captures: CaptureSet) -> None:
    clock = FakeClock()
    seen: list[list[int]] = []

    def checkpoint(rep: Any, views: list[int]) -> dict[str, Any]:
        seen.append(views)
        return {"n": len(rep.views)}

    got = feed(
        ToyMap(clock, 0.01), path_captures, StreamOptions(checkpoint_frames=4), checkpoint, timer=clock
    )
    n = len(path_captures.train)
    marks = [k for k in range(4, n + 1, 4)] + ([] if n % 4 == 0 else [n])
    assert [c["frames"] for c in got.checkpoints] == marks == [c["n"] for c in got.checkpoints]
    assert [len(v) for v in seen] == marks


def test_a_bad_frame_stops_the_stream_with_its_index(path_captures: CaptureSet) -> None:
    caps = path_captures.subset(np.arange(6))
    caps.timestamps = np.array([0.0, 0.1, 0.1, 0.3, 0.4, 0.5])  # a duplicate time
    clock = FakeClock()
    with pytest.raises(InputError, match=r"frame 2: timestamp 0.1 s is not after"):
        feed(ToyMap(clock, 0.01), caps, StreamOptions(), timer=clock)


@pytest.mark.parametrize(
    ("field", "value"), [("clock", "slow"), ("fps", 0.0), ("fps", float("nan")), ("checkpoint_frames", 0)]
)
def test_options_are_checked(field: str, value: Any) -> None:
    with pytest.raises(InputError, match=field.split("_")[0]):
        StreamOptions(**{field: value})


def test_latency_slope_is_the_growth_per_frame() -> None:
    from repbench.bench.harness.streaming import FrameRecord

    frames = [FrameRecord(k, 0.1 * k, 0.0, 0.01 + 0.002 * k, 0.01, 1000 + 10 * k, None) for k in range(20)]
    got = latency_summary(frames)
    assert got["latency_slope_s_per_frame"] == pytest.approx(0.002)
    assert got["rss_growth_bytes"] == 190 and got["latency_max_s"] == pytest.approx(0.048)


def test_seen_surface_grows_with_the_frames(path_captures: CaptureSet) -> None:
    scorer = CheckpointScorer(
        path_captures, CheckpointOptions(gt_points=2000, distance_points=0, fscore_fraction=0.05)
    )
    clock = FakeClock()
    toy = ToyMap(clock, 0.01)
    got = feed(toy, path_captures, StreamOptions(checkpoint_frames=1), scorer, timer=clock)
    seen = [c["seen_points"] for c in got.checkpoints]
    assert seen == sorted(seen) and seen[0] < seen[-1] <= 2000
    # the map holds exactly what the frames saw (pixels ~7 cm apart here, so a 5 % threshold):
    # against the seen surface it recalls most of it, against the whole path's much less
    first = got.checkpoints[0]
    assert first["recall_seen"] > 0.8 and first["fscore"] < first["fscore_seen"]
    assert first["fscore"] < got.checkpoints[-1]["fscore"]
