"""Online mapping: the optional `Incremental` capability and the frames it integrates.

A robot's mapper does not see all views at once: frames arrive one at a time from a moving
camera and the map must answer between them. A plugin opts in by implementing two methods::

    class MyMap(Representation[MyMapParams]):
        def begin(self, header: CaptureSet) -> None:
            self._gate = FrameGate(header)        # checks every frame before it changes the map
            ...                                   # empty map over header.bounds

        def integrate(self, frame: Frame) -> None:
            self._gate.check(frame)               # InputError naming the frame and field
            ...                                   # fuse the frame
            self._gate.accept(frame)

        def build(self, captures: CaptureSet) -> None:
            integrate_all(self, captures)         # batch = every train frame in order

`header` is the capture set with zero views (`stream_header`): bounds, near/far, background,
image size (`header.image_size`) and metadata, no pixels. Between frames `query`, `size`,
`save` and the other capabilities the plugin has answer on what has been integrated so far;
with zero frames they answer "empty", never an error: one "no evidence" occupancy everywhere
(0 free, or 0.5 unknown), `surface_points(n)` of shape (0, 3), renders of the header's
background with NaN depth, `distance` +inf (no obstacle known), and a file `load` reads back.
Keep `integrate`'s cost set by the frame, not by the map: derive what the queries need
(meshes, trees, distance fields) lazily, on the first call after new frames. The conformance
suite checks that `integrate_all` of the train frames gives the map `build` gives, within the
plugin's `incremental_tolerance`, the empty answers, and that a refused frame changes nothing.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import Camera, pose_problem
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError


@dataclass(frozen=True)
class Frame:
    """One view as it arrives from the sensor.

    Attributes:
        index: the view's index in its capture set (what error messages name).
        rgb: (H, W, 3) uint8 colour.
        depth: (H, W) float32 metres along the optical axis, NaN where the sensor has no return.
        mask: (H, W) bool object pixels, or None where the capture has no masks.
        camera: the view's camera (intrinsics and camera-to-world pose, OpenGL axes).
        timestamp: seconds since the first frame of the stream.
    """

    index: int
    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32]
    mask: NDArray[np.bool_] | None
    camera: Camera
    timestamp: float


@runtime_checkable
class Incremental(Protocol):
    """A representation that grows its map one frame at a time (see the module doc)."""

    def begin(self, header: CaptureSet) -> None:
        """Start an empty map for a stream whose frames share `header`'s bounds and image size."""
        ...

    def integrate(self, frame: Frame) -> None:
        """Fuse one frame into the map.

        Raises:
            InputError: the frame is unusable (non-finite or non-rigid pose, an image of
                another size than the header's, a timestamp not after the previous frame's);
                the message names the frame index and the field, and the map is unchanged.
        """
        ...


def stream_header(captures: CaptureSet) -> CaptureSet:
    """`captures` with zero views: what `Incremental.begin` receives (image size kept)."""
    empty = np.zeros(0, np.int64)
    header = captures.subset(empty)
    # subset of no views keeps (0, H, W, 3) arrays, so header.image_size is still the capture's
    return header


def stream_order(captures: CaptureSet, indices: NDArray[np.int64] | None = None) -> NDArray[np.int64]:
    """The views `indices` (default: the train split) in the order a robot would receive them.

    By timestamp where the capture has timestamps (a stable sort, so equal times keep their
    stored order), else in the stored order (the hemisphere's).

    Returns:
        (K,) int64 view indices.
    """
    idx = np.asarray(captures.train if indices is None else indices, np.int64).reshape(-1)
    if captures.timestamps is None:
        return idx
    return idx[np.argsort(captures.timestamps[idx], kind="stable")]


def frame_at(captures: CaptureSet, view: int, timestamp: float) -> Frame:
    """View `view` of `captures` as a `Frame` stamped `timestamp` seconds (arrays shared, not copied)."""
    return Frame(
        index=int(view),
        rgb=captures.rgb[view],
        depth=captures.depth[view],
        mask=captures.mask[view],
        camera=captures.cameras[view],
        timestamp=float(timestamp),
    )


def stream_frames(captures: CaptureSet, indices: NDArray[np.int64] | None = None) -> Iterator[Frame]:
    """The frames of `stream_order(captures, indices)`, stamped with the capture's timestamps.

    A capture without timestamps (the hemisphere) is stamped 0.1 s apart (10 Hz) in its stored
    order, so every stream has strictly increasing times.
    """
    order = stream_order(captures, indices)
    for k, view in enumerate(order):
        t = float(captures.timestamps[view]) if captures.timestamps is not None else 0.1 * k
        yield frame_at(captures, int(view), t)


def check_stream(captures: CaptureSet, indices: NDArray[np.int64] | None = None) -> None:
    """Check every frame of `stream_frames(captures, indices)` as `FrameGate` would, integrating
    nothing: what an online run checks before any map is built.

    Raises:
        InputError: the first unusable frame (its index and field), e.g. two train frames
            with the same timestamp.
    """
    gate = FrameGate(stream_header(captures))
    for frame in stream_frames(captures, indices):
        gate.check(frame)
        gate.accept(frame)


def integrate_all(rep: Incremental, captures: CaptureSet) -> None:
    """Begin a map on `captures`' header and integrate its train frames in stream order."""
    rep.begin(stream_header(captures))
    for frame in stream_frames(captures):
        rep.integrate(frame)


class FrameGate:
    """Checks each incoming frame against the stream's header and the frames before it.

    `check` raises before the plugin touches its map; `accept` records the frame once it is
    integrated, so a refused or failed frame leaves the order check as it was.
    """

    def __init__(self, header: CaptureSet) -> None:
        self.height, self.width = header.image_size
        self.last_timestamp: float | None = None
        self.count = 0

    def check(self, frame: Frame) -> None:
        """Raise `InputError` naming `frame.index` and the field when the frame is unusable."""
        where = f"frame {frame.index}"
        hw = (self.height, self.width)
        if frame.rgb.shape != (*hw, 3) or frame.rgb.dtype != np.uint8:
            raise InputError(
                f"{where}: rgb must be {hw[0]}x{hw[1]}x3 uint8, got {frame.rgb.shape} {frame.rgb.dtype}"
            )
        if frame.depth.shape != hw:
            raise InputError(
                f"{where}: depth must be {hw[0]}x{hw[1]} like the stream's images, got {frame.depth.shape}"
            )
        if frame.mask is not None and frame.mask.shape != hw:
            raise InputError(f"{where}: mask must be {hw[0]}x{hw[1]}, got {frame.mask.shape}")
        cam = frame.camera
        if (cam.height, cam.width) != hw:
            raise InputError(
                f"{where}: camera is {cam.width}x{cam.height}, the stream's images {hw[1]}x{hw[0]}"
            )
        problem = pose_problem(cam.c2w)
        if problem is not None:
            raise InputError(f"{where}: camera pose {problem}")
        if not np.isfinite(frame.timestamp):
            raise InputError(f"{where}: timestamp must be finite, got {frame.timestamp}")
        if self.last_timestamp is not None and not frame.timestamp > self.last_timestamp:
            raise InputError(
                f"{where}: timestamp {frame.timestamp} s is not after the previous frame's "
                f"{self.last_timestamp} s (frames must arrive in time order, no duplicates)"
            )

    def accept(self, frame: Frame) -> None:
        """Record `frame` as integrated."""
        self.last_timestamp = frame.timestamp
        self.count += 1
