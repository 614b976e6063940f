"""What the RGB-D sequence layouts (TUM, Replica, ScanNet) share: recorded frames in path order,
depth PNGs of a fixed scale, OpenCV camera axes, no object masks, and no ground truth unless
a reference mesh is in the folder (`reference_mesh`).

A reader lists its frames (`Frame`: the RGB and depth files, the camera-to-world pose, the
line of the listing file that named them) and `sequence_captures` turns them into a
`CaptureSet`:

- masks: every pixel True, with `metadata["has_masks"] = False`. The views are of a scene,
  not of an object on a background: every pixel is a target (`CaptureSet.target_rgb` keeps
  the whole image), and a map that needs object silhouettes says `not_applicable`.
- depth: metres along the optical axis, NaN where the sensor gave 0 (no measurement).
- background: white, what a map shows where it holds nothing (as in repbench's own captures);
  with no masks it is never part of a target image.
- cameras: OpenCV's pixel convention puts the centre of pixel (0, 0) at (0, 0); repbench's
  (`repbench.core.camera`) at (0.5, 0.5): cx and cy gain 0.5 on reading, lose it on writing.
  OpenCV axes (x right, y down, z forward) become OpenGL's (x right, y up, z backward) by
  negating the camera's y and z axes: c2w_gl = c2w_cv @ diag(1, -1, -1, 1).
- the split: `repbench_split.json` in the folder when there is one (or a file given: lists
  of frame names, or a stride that reads every s-th frame of a long sequence), else every
  k-th frame is held out (`repbench.core.poses.interval_split`, as the camera paths of
  `repbench capture`), recorded in `metadata["split"]` (`frame_split`).
- ground truth: from the folder's reference mesh when it has one (Replica's `<scene>_mesh.ply`,
  ScanNet's `<scan>_vh_clean_2.ply`, or `reference_mesh.ply`: `reference_mesh`), recorded as
  `metadata["reference_mesh"]`; else none, and the geometry metrics are "not available".
- near/far from the finite depth (0.9 x the nearest, 1.1 x the farthest), bounds the box of
  every unprojected depth pixel padded by 5% of its largest side.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import Camera, pose_problem
from repbench.core.captures import CaptureSet
from repbench.core.errors import CaptureError
from repbench.core.poses import interval_split
from repbench.datasets.formats._common import MAX_TOTAL_PIXELS, MAX_VIEWS, read_image, read_object
from repbench.datasets.formats.reference_mesh import find_reference_mesh, reference_ground_truth
from repbench.datasets.safe_read import require_regular

#: camera-to-world in OpenCV axes times this is the same camera in OpenGL axes (and back)
CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])
#: the name of a split file in a sequence folder, read when no other is given
SPLIT_FILE = "repbench_split.json"
#: the share of the frames held out when no split file is given (every 10th frame)
TEST_FRACTION = 0.1
#: |‖q‖ - 1| above this is not a rotation (TUM writes 4 decimals: about 2e-4 at most)
QUATERNION_TOLERANCE = 1e-3
MAX_LIST_BYTES = 64 * 2**20  # a list file of an hour at 100 Hz is about 20 MB


@dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera in OpenCV's convention (pixel (0, 0) centred at (0, 0)), in pixels."""

    fx: float
    fy: float
    cx: float
    cy: float

    def camera(self, width: int, height: int, c2w_gl: NDArray[np.float64]) -> Camera:
        """The repbench camera of these intrinsics (principal point + 0.5) and an OpenGL pose."""
        return Camera(self.fx, self.fy, self.cx + 0.5, self.cy + 0.5, width, height, c2w_gl)

    @classmethod
    def of(cls, camera: Camera) -> Intrinsics:
        """The OpenCV intrinsics of a repbench camera."""
        return cls(camera.fx, camera.fy, camera.cx - 0.5, camera.cy - 0.5)


@dataclass(frozen=True)
class Frame:
    """One recorded view of a sequence, before its pixels are read.

    Attributes:
        rgb, depth: the image files, inside the capture folder.
        c2w_gl: (4, 4) float64 camera-to-world, OpenGL axes, metres.
        name: how the layout names the frame (the RGB path relative to the folder): what a
            split file lists.
        where: the file and line that listed the frame, for messages.
        timestamp: seconds, or None when the layout records no time.
    """

    rgb: Path
    depth: Path
    c2w_gl: NDArray[np.float64] = field(repr=False)
    name: str
    where: str
    timestamp: float | None = None


def opencv_pose(m: NDArray[np.floating], where: str) -> NDArray[np.float64]:
    """The OpenGL camera-to-world of an OpenCV one (a checked rigid (4, 4) pose).

    Raises:
        CaptureError: naming `where`, when `m` is not a rigid pose.
    """
    m = np.asarray(m, np.float64)
    problem = pose_problem(m)
    if problem:
        raise CaptureError(f"{where}: the pose {problem}")
    return m @ CV_TO_GL


def quaternion_matrix(q: NDArray[np.floating], where: str) -> NDArray[np.float64]:
    """(3, 3) rotation of the unit quaternion `q` = (qx, qy, qz, qw), Hamilton convention.

    Raises:
        CaptureError: a non-finite entry or a norm more than `QUATERNION_TOLERANCE` from 1.
    """
    q = np.asarray(q, np.float64)
    norm = float(np.linalg.norm(q))
    if not np.isfinite(q).all() or abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise CaptureError(
            f"{where}: quaternion (qx qy qz qw) = {q.tolist()} is not a unit quaternion "
            f"(norm {norm:.6g}, allowed 1 ± {QUATERNION_TOLERANCE:g})"
        )
    x, y, z, w = q / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_quaternion(r: NDArray[np.floating]) -> NDArray[np.float64]:
    """(qx, qy, qz, qw) with qw >= 0 of the rotation `r` (3, 3) (Shepperd's method: the
    largest of the four squares first, so no division by a small number)."""
    r = np.asarray(r, np.float64)
    t = np.trace(r)
    diag = [t, r[0, 0], r[1, 1], r[2, 2]]
    k = int(np.argmax(diag))
    if k == 0:
        s = 2 * math.sqrt(1 + t)
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4]
    elif k == 1:
        s = 2 * math.sqrt(1 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s]
    elif k == 2:
        s = 2 * math.sqrt(1 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s]
    else:
        s = 2 * math.sqrt(1 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4, (r[1, 0] - r[0, 1]) / s]
    out = np.asarray(q, np.float64)
    out /= np.linalg.norm(out)
    return -out if out[3] < 0 else out


def read_depth_png(path: Path, where: str, hw: tuple[int, int], scale: float) -> NDArray[np.float32]:
    """(H, W) float32 metres of a 16-bit depth PNG holding `scale` units per metre; NaN where
    it holds 0 (no measurement).

    Raises:
        CaptureError: naming `where` and the file: missing, another size than `hw` (the RGB
            image's), or not 16 bits (an 8-bit PNG cannot hold the layout's depth).
    """
    img = read_image(path, where, hw, (1,))
    # Pillow opens a 16-bit PNG as "I;16" (uint16), or as "I" (int32) in some versions
    wide = img.dtype == np.int32 and (img.size == 0 or (img.min() >= 0 and img.max() <= 65535))
    if img.dtype != np.uint16 and not wide:
        bits = 1 if img.dtype == np.bool_ else img.dtype.itemsize * 8
        raise CaptureError(
            f"{where}: depth image {path.name} has {bits}-bit pixels ({img.dtype}); the layout's depth "
            f"is 16-bit (value / {scale:g} = metres)"
        )
    depth = img.astype(np.float32) / np.float32(scale)
    return np.where(img > 0, depth, np.nan).astype(np.float32)


def depth_units(depth: NDArray[np.floating], scale: float) -> NDArray[np.uint16]:
    """(H, W) metres (NaN = unknown) to the uint16 units of a depth PNG, 0 = unknown; depth the
    16 bits cannot hold (beyond 65535 / scale metres) is written as 0, not clipped."""
    units = np.round(np.asarray(depth, np.float64) * scale)
    ok = np.isfinite(units) & (units >= 1) & (units <= np.iinfo(np.uint16).max)
    return np.where(ok, units, 0).astype(np.uint16)


def sequence_captures(
    frames: list[Frame],
    listing: Path,
    folder: Path,
    *,
    depth_scale: float,
    intrinsics: Intrinsics,
    metadata: dict[str, Any],
    split: Path | None = None,
    rgb_size: tuple[int, int] | None = None,
) -> CaptureSet:
    """The capture set of a sequence's frames (see the module docstring for the conventions).

    Args:
        frames: in path order. listing: the file that lists them, for messages.
        folder: the capture folder (split file names are relative to it).
        depth_scale: depth PNG units per metre. intrinsics: OpenCV's, of the depth image.
        metadata: the layout's own record (format, what was dropped and why, ...).
        split: a split file; None reads `SPLIT_FILE` in `folder` if there is one.
        rgb_size: (H, W) to resize the RGB images to (ScanNet's colour is larger than its
            depth), or None: the same size as the depth, else an error.

    Raises:
        CaptureError: naming the file and line of the first bad frame or image.
    """
    chosen = frame_split([fr.name for fr in frames], folder, split)
    frames = [frames[i] for i in chosen.keep]
    n, (h, w) = len(frames), _image_size(frames, listing, rgb_size)
    rgb = np.empty((n, h, w, 3), np.uint8)
    depth = np.empty((n, h, w), np.float32)
    for i, fr in enumerate(frames):
        rgb[i] = _read_rgb(fr, (h, w), resize=rgb_size is not None)
        depth[i] = read_depth_png(fr.depth, fr.where, (h, w), depth_scale)
    cams = [intrinsics.camera(w, h, fr.c2w_gl) for fr in frames]
    near, far = depth_near_far(depth, listing)
    bounds = depth_bounds(cams, depth)
    reference = find_reference_mesh(folder)
    gt = None if reference is None else reference_ground_truth(reference, cams, bounds)
    if reference is not None:
        metadata = dict(metadata, reference_mesh=reference.name)
    return CaptureSet(
        rgb=rgb,
        depth=depth,
        mask=np.ones((n, h, w), bool),
        cameras=cams,
        near=near,
        far=far,
        bounds=bounds,
        # what a map shows where it holds nothing: white, as in repbench's own captures
        background=np.ones(3, np.float32),
        train=chosen.train,
        test=chosen.test,
        ground_truth=gt,
        metadata=dict(
            metadata, source=str(folder), has_masks=False, depth_scale=depth_scale, split=chosen.record
        ),
        timestamps=_seconds_since_first([fr.timestamp for fr in frames]),
        extrapolation=chosen.extrapolation,
    )


def _seconds_since_first(times: list[float | None]) -> NDArray[np.float64] | None:
    """(N,) the frames' timestamps as seconds since the first; None when any frame has none."""
    if not times or any(t is None for t in times):
        return None
    stamps = np.asarray(times, np.float64)
    return stamps - stamps[0]


def _image_size(frames: list[Frame], listing: Path, rgb_size: tuple[int, int] | None) -> tuple[int, int]:
    """(H, W) of every view: `rgb_size`, else the first RGB image's; checked against the caps
    on views and pixels before any image is decoded in full."""
    if not frames:
        raise CaptureError(f"{listing}: no frame has both an image and a pose")
    if len(frames) > MAX_VIEWS:
        raise CaptureError(f"{listing}: {len(frames)} frames is over the {MAX_VIEWS} view limit")
    hw = rgb_size or read_image(frames[0].rgb, frames[0].where).shape[:2]
    h, w = int(hw[0]), int(hw[1])
    if len(frames) * h * w > MAX_TOTAL_PIXELS:
        raise CaptureError(
            f"{listing}: {len(frames)} frames of {h}x{w} is over the {MAX_TOTAL_PIXELS} total pixel limit; "
            f'read every k-th frame with {{"stride": k}} in {SPLIT_FILE}'
        )
    return h, w


def _read_rgb(fr: Frame, hw: tuple[int, int], *, resize: bool) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 of the frame's RGB image: of size `hw`, or resized to it (bilinear)."""
    if not resize:
        return read_image(fr.rgb, fr.where, hw)[..., :3]
    from PIL import Image

    img = read_image(fr.rgb, fr.where)[..., :3]
    if img.shape[:2] == hw:
        return img
    return np.asarray(Image.fromarray(img).resize((hw[1], hw[0]), Image.Resampling.BILINEAR))


def depth_near_far(depth: NDArray[np.float32], listing: str | Path) -> tuple[float, float]:
    """(near, far) metres: 0.9 x the nearest and 1.1 x the farthest finite depth.

    Raises:
        CaptureError: no frame has a depth measurement.
    """
    finite = depth[np.isfinite(depth)]
    if not finite.size:
        raise CaptureError(f"{listing}: no depth image holds a measurement (every pixel is 0)")
    return float(finite.min() * 0.9), float(finite.max() * 1.1)


def depth_bounds(cams: list[Camera], depth: NDArray[np.float32]) -> NDArray[np.float64]:
    """(2, 3) metres: the box of every unprojected depth pixel, padded by 5% of its largest
    side (view by view: a sequence's points together would not fit in memory)."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for i, cam in enumerate(cams):
        pts = cam.unproject(depth[i])[0]
        if len(pts):
            lo, hi = np.minimum(lo, pts.min(0)), np.maximum(hi, pts.max(0))
    pad = 0.05 * float((hi - lo).max())
    pad = max(pad, 1e-3)  # one point seen: still a box
    return np.stack([lo - pad, hi + pad])


@dataclass(frozen=True)
class Split:
    """Which frames of a sequence are read, and their split.

    Attributes:
        keep: (K,) int64 indices of the listed frames that are read, ascending.
        train, test, extrapolation: int64 indices into the kept frames.
        record: how they were chosen (`metadata["split"]`).
    """

    keep: NDArray[np.int64]
    train: NDArray[np.int64]
    test: NDArray[np.int64]
    extrapolation: NDArray[np.int64]
    record: dict[str, Any]


def _every_kth(n: int, stride: int, test_fraction: float, record: dict[str, Any]) -> Split:
    keep = np.arange(0, n, stride, dtype=np.int64)
    train, test = interval_split(len(keep), test_fraction)
    k = len(keep) / max(len(test), 1)
    rule = {"rule": "every k-th frame held out", "test_fraction": test_fraction, "k": k, "stride": stride}
    return Split(keep, train, test, np.zeros(0, np.int64), {**rule, **record})


def frame_split(names: list[str], folder: Path, split: Path | None) -> Split:
    """Which of the frames named `names` are read, and the split (see `Split`).

    Without a split file every frame is read and every k-th held out (`TEST_FRACTION`). A
    split file (JSON, `SPLIT_FILE` in the folder unless another is given) holds either

    - {"stride": s, "test_fraction": f}: read every s-th frame (a long sequence within the
      pixel cap), then hold out every k-th of those (f defaults to `TEST_FRACTION`); or
    - {"test": [names], "train": [names], "extrapolation": [names]}: each name a frame's RGB
      path relative to the folder, as the layout lists it. With "train" only the listed frames
      are read; without it every frame in no other list trains.

    Raises:
        CaptureError: a malformed split file, a name that is no frame, a frame in two lists,
            an empty train split.
    """
    spath = split if split is not None else folder / SPLIT_FILE
    n = len(names)
    if split is None and not spath.is_file():
        return _every_kth(n, 1, TEST_FRACTION, {})
    doc = read_object(spath)
    if "stride" in doc:
        stride, frac = doc["stride"], doc.get("test_fraction", TEST_FRACTION)
        if not isinstance(stride, int) or isinstance(stride, bool) or stride < 1:
            raise CaptureError(f"{spath}: 'stride' must be a whole number of frames >= 1, got {stride!r}")
        if not isinstance(frac, int | float) or isinstance(frac, bool) or not 0 <= frac < 1:
            raise CaptureError(f"{spath}: 'test_fraction' must be a number in [0, 1), got {frac!r}")
        return _every_kth(n, stride, float(frac), {"file": str(spath)})
    index = {name: i for i, name in enumerate(names)}
    lists: dict[str, NDArray[np.int64]] = {}
    for key in ("test", "extrapolation", "train"):
        value = doc.get(key, [])
        if not isinstance(value, list) or not all(isinstance(x, str) for x in value):
            raise CaptureError(f"{spath}: {key!r} must be a list of frame names (RGB paths)")
        unknown = [x for x in value if x not in index]
        if unknown:
            raise CaptureError(f"{spath}: {key!r} names {unknown[0]!r}, which is no frame of {folder}")
        lists[key] = np.asarray([index[x] for x in value], np.int64)
    held = np.concatenate([lists["test"], lists["extrapolation"]])
    if np.unique(held).size != held.size or np.intersect1d(held, lists["train"]).size:
        raise CaptureError(f"{spath}: a frame is in more than one of train, test and extrapolation")
    if "train" not in doc:
        lists["train"] = np.setdiff1d(np.arange(n, dtype=np.int64), held)
    if not lists["train"].size or np.unique(lists["train"]).size != lists["train"].size:
        raise CaptureError(f"{spath}: the train split must list distinct frames, at least one")
    keep = np.sort(np.concatenate([lists["train"], held]))
    at = {int(j): k for k, j in enumerate(keep)}  # listed frame -> position among the kept
    train, test, extrap = (
        np.asarray([at[int(j)] for j in lists[k]], np.int64) for k in ("train", "test", "extrapolation")
    )
    record = {"rule": "split file", "file": str(spath), "frames_not_listed": n - len(keep)}
    return Split(keep, train, test, extrap, record)


def split_document(captures: CaptureSet, names: list[str]) -> dict[str, list[str]]:
    """The split file (`SPLIT_FILE`) of `captures` whose frame i is named `names[i]`."""
    return {
        "train": [names[i] for i in captures.train],
        "test": [names[i] for i in captures.test],
        "extrapolation": [names[i] for i in captures.extrapolation],
    }


def text_rows(path: Path) -> list[tuple[list[str], str]]:
    """The data lines of a small text file (a TUM list, a pose or intrinsics matrix): (fields
    split on white space or commas, "file:line" for messages); "#" lines and blank lines skipped.

    Raises:
        CaptureError: missing, not a regular file, over `MAX_LIST_BYTES`, not UTF-8.
    """
    if not path.is_file():
        raise CaptureError(f"{path}: missing")
    require_regular(path)
    if path.stat().st_size > MAX_LIST_BYTES:
        raise CaptureError(
            f"{path}: larger than the {MAX_LIST_BYTES} bytes a text file of the layout may have"
        )
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CaptureError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    out = []
    for lineno, line in enumerate(text.splitlines(), 1):
        words = line.replace(",", " ").split()
        if words and not words[0].startswith("#"):
            out.append((words, f"{path}:{lineno}"))
    return out


def shared_intrinsics(captures: CaptureSet) -> Intrinsics:
    """The OpenCV intrinsics every view of `captures` shares.

    Raises:
        CaptureError: two views differ (the sequence layouts hold one camera).
    """
    first = Intrinsics.of(captures.cameras[0])
    for i, cam in enumerate(captures.cameras):
        if Intrinsics.of(cam) != first or (cam.width, cam.height) != (
            captures.cameras[0].width,
            captures.cameras[0].height,
        ):
            raise CaptureError(f"view {i} has another camera than view 0; this layout holds one camera model")
    return first


def write_split(folder: Path, captures: CaptureSet, names: list[str]) -> None:
    """`SPLIT_FILE` in `folder`: the capture's split by frame name (what `frame_split` reads)."""
    (folder / SPLIT_FILE).write_text(json.dumps(split_document(captures, names), indent=2) + "\n")


def numbered_files(folder: Path, pattern: re.Pattern[str], what: str) -> list[int]:
    """The numbers that `pattern`'s first group reads from the names in `folder`, ascending.

    Raises:
        CaptureError: more than MAX_VIEWS of them (counted as the folder is listed), or none
            ("no `what`").
    """
    numbers = []
    with os.scandir(folder) as it:
        for entry in it:
            m = pattern.fullmatch(entry.name)
            if m:
                numbers.append(int(m.group(1)))
                if len(numbers) > MAX_VIEWS:
                    raise CaptureError(f"{folder}: more than the {MAX_VIEWS} frames a capture may have")
    if not numbers:
        raise CaptureError(f"{folder}: no {what}")
    return sorted(numbers)
