"""The TUM RGB-D layout (also ETH3D SLAM's), read and written::

    rgb.txt          "timestamp rgb/<t>.png" per line, "#" comments
    depth.txt        "timestamp depth/<t>.png": 16-bit PNG, value / 5000 = metres, 0 = none
    groundtruth.txt  "timestamp tx ty tz qx qy qz qw": the colour camera's optical centre and
                     orientation, camera-to-world, OpenCV axes (x right, y down, z forward)
    calibration.txt  "fx fy cx cy" in pixels (ETH3D SLAM's file; TUM has none, see below)

Each RGB image takes the depth image and the pose nearest in time within 20 ms, each used once,
the closest pairs first (`associate`, the rule of TUM's `associate.py`); frames left without
either are dropped, and `metadata["dropped"]` says how many and why. Without calibration.txt
the intrinsics are TUM's published ones for the sensor its folder name names (freiburg1, 2 or
3), else its ROS default (525, 525, 319.5, 239.5); `metadata["intrinsics"]` says which. TUM's
lens distortion (freiburg1 and 2) is not undone.

Timestamps are seconds (the files' own, usually Unix time); the capture's count from the first
frame.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core.atomic import atomic_dir
from repbench.core.captures import CaptureSet
from repbench.core.errors import CaptureError
from repbench.datasets.formats._common import resolve_inside
from repbench.datasets.formats._sequence import (
    CV_TO_GL,
    Frame,
    Intrinsics,
    depth_units,
    matrix_quaternion,
    opencv_pose,
    quaternion_matrix,
    sequence_captures,
    shared_intrinsics,
    text_rows,
    write_split,
)
from repbench.datasets.formats.folders import check_output_folder, remove_stale_temps

DEPTH_SCALE = 5000.0  # units per metre in TUM's depth PNGs
MAX_DIFFERENCE_S = 0.02  # associate.py's default --max_difference
#: TUM's published intrinsics (fx, fy, cx, cy) per sensor, OpenCV's pixel convention
TUM_INTRINSICS = {
    "freiburg1": (517.3, 516.5, 318.6, 255.3),
    "freiburg2": (520.9, 521.0, 325.1, 249.7),
    "freiburg3": (535.4, 539.2, 320.1, 247.6),
}
ROS_DEFAULT_INTRINSICS = (525.0, 525.0, 319.5, 239.5)
#: seconds of the first frame written by `save_tum` (a Unix time, as TUM's files have)
WRITE_T0 = 1.0e9
WRITE_FRAME_RATE_HZ = 30.0  # frame times when a capture has no increasing ones of its own


def is_tum(folder: Path) -> bool:
    """Whether `folder` looks like the layout (rgb.txt and depth.txt)."""
    return (folder / "rgb.txt").is_file() and (folder / "depth.txt").is_file()


def read_list(path: Path, columns: int) -> list[tuple[float, list[str], str]]:
    """The data lines of a TUM list file: (timestamp in seconds, the other `columns` - 1
    fields, "file:line" for messages), in file order; "#" lines and blank lines skipped.

    Raises:
        CaptureError: naming the file and line: missing, too large, a line with another
            number of fields, a timestamp that is not a finite number, two lines at one time.
    """
    if not path.is_file():
        raise CaptureError(f"{path}: missing (the TUM layout needs rgb.txt, depth.txt and groundtruth.txt)")
    rows: list[tuple[float, list[str], str]] = []
    seen: dict[float, str] = {}
    for words, where in text_rows(path):
        if len(words) != columns:
            raise CaptureError(
                f"{where}: expected {columns} fields (timestamp first), got {len(words)}: {words}"
            )
        try:
            t = float(words[0])
        except ValueError:
            raise CaptureError(f"{where}: timestamp {words[0]!r} is not a number of seconds") from None
        if not math.isfinite(t):
            raise CaptureError(
                f"{where}: timestamp {words[0]!r} is not finite, so the frames cannot be ordered"
            )
        if t in seen:
            raise CaptureError(f"{where}: timestamp {words[0]} is also on {seen[t]}: two frames at one time")
        seen[t] = where
        rows.append((t, words[1:], where))
    if not rows:
        raise CaptureError(f"{path}: no data line (only comments or blank lines)")
    return rows


def associate(
    first: NDArray[np.float64], second: NDArray[np.float64], max_difference: float = MAX_DIFFERENCE_S
) -> list[tuple[int, int]]:
    """Pairs (i, j) of `first[i]` and `second[j]` less than `max_difference` seconds apart,
    each index used once, the closest pairs taken first, sorted by i: TUM's `associate.py`
    (offset 0), with the candidate pairs found by sorting instead of over all pairs."""
    order = np.argsort(second, kind="stable")
    s = second[order]
    candidates: list[tuple[float, float, float, int, int]] = []
    for i, a in enumerate(first):
        lo = int(np.searchsorted(s, a - max_difference, side="left"))
        hi = int(np.searchsorted(s, a + max_difference, side="right"))
        for k in range(lo, hi):
            diff = abs(float(a) - float(s[k]))
            if diff < max_difference:
                candidates.append((diff, float(a), float(s[k]), i, int(order[k])))
    candidates.sort()  # as associate.py: by difference, then the first time, then the second
    used_i: set[int] = set()
    used_j: set[int] = set()
    pairs = []
    for _, _, _, i, j in candidates:
        if i not in used_i and j not in used_j:
            used_i.add(i)
            used_j.add(j)
            pairs.append((i, j))
    return sorted(pairs, key=lambda p: float(first[p[0]]))


def _poses(path: Path) -> tuple[NDArray[np.float64], list[NDArray[np.float64]]]:
    """(M,) timestamps and M OpenGL camera-to-world poses of groundtruth.txt."""
    times, poses = [], []
    for t, fields, where in read_list(path, 8):
        try:
            v = np.asarray([float(x) for x in fields], np.float64)
        except ValueError:
            raise CaptureError(f"{where}: tx ty tz qx qy qz qw must be numbers, got {fields}") from None
        if not np.isfinite(v[:3]).all():
            raise CaptureError(f"{where}: position (tx ty tz) = {v[:3].tolist()} is not finite")
        c2w = np.eye(4)
        c2w[:3, :3] = quaternion_matrix(v[3:], where)
        c2w[:3, 3] = v[:3]
        times.append(t)
        poses.append(opencv_pose(c2w, where))
    return np.asarray(times, np.float64), poses


def _intrinsics(folder: Path) -> tuple[Intrinsics, str]:
    """The camera (OpenCV convention) and where it came from (see the module docstring)."""
    calib = folder / "calibration.txt"
    if calib.is_file():
        rows = text_rows(calib)
        if len(rows) != 1 or len(rows[0][0]) != 4:
            raise CaptureError(f"{calib}: expected one line 'fx fy cx cy'")
        words, where = rows[0]
        try:
            fx, fy, cx, cy = (float(x) for x in words)
        except ValueError:
            raise CaptureError(f"{where}: fx fy cx cy must be numbers, got {words}") from None
        if not all(math.isfinite(v) for v in (fx, fy, cx, cy)) or min(fx, fy) <= 0:
            raise CaptureError(f"{where}: fx fy cx cy must be finite with fx, fy > 0, got {words}")
        return Intrinsics(fx, fy, cx, cy), "calibration.txt"
    name = folder.resolve().name
    for sensor, values in TUM_INTRINSICS.items():
        if sensor in name:
            return Intrinsics(*values), f"TUM's published {sensor} intrinsics (from the folder name)"
    return Intrinsics(*ROS_DEFAULT_INTRINSICS), "TUM's ROS default intrinsics (no calibration.txt)"


def load_tum(folder: Path, split: Path | None = None) -> CaptureSet:
    """Read the TUM RGB-D layout in `folder` (see the module docstring).

    Raises:
        CaptureError: naming the file and line: a list file missing or malformed, a depth
            image of another size than its RGB image or not 16 bits, a pose with a non-unit
            quaternion or a NaN, a groundtruth.txt that covers no RGB frame.
    """
    rgb_rows = sorted(read_list(folder / "rgb.txt", 2))
    depth_rows = sorted(read_list(folder / "depth.txt", 2))
    gt_path = folder / "groundtruth.txt"
    gt_times, poses = _poses(gt_path)
    rgb_t = np.asarray([r[0] for r in rgb_rows])
    with_depth = associate(rgb_t, np.asarray([r[0] for r in depth_rows]))
    with_pose = dict(associate(rgb_t, gt_times))
    if not with_pose:
        raise CaptureError(
            f"{gt_path}: no pose within {MAX_DIFFERENCE_S * 1000:g} ms of any RGB frame "
            f"(poses {gt_times.min():.6f} to {gt_times.max():.6f} s, RGB {rgb_t.min():.6f} to {rgb_t.max():.6f} s)"
        )
    frames = []
    for i, j in with_depth:
        if i not in with_pose:
            continue
        t, (rgb_rel,), where = rgb_rows[i]
        depth_rel = depth_rows[j][1][0]
        frames.append(
            Frame(
                rgb=resolve_inside(folder, rgb_rel, f"{where}: image"),
                depth=resolve_inside(folder, depth_rel, f"{depth_rows[j][2]}: depth image"),
                c2w_gl=poses[with_pose[i]],
                name=rgb_rel,
                where=f"{where} (depth: {depth_rows[j][2]})",
                timestamp=t,
            )
        )
    paired = {i for i, _ in with_depth}
    no_pose = sum(1 for i in paired if i not in with_pose)
    intrinsics, source = _intrinsics(folder)
    ms = f"{MAX_DIFFERENCE_S * 1000:g} ms"
    metadata: dict[str, Any] = {
        "format": "tum",
        "intrinsics": source,
        "dropped": {
            f"RGB frames without a depth image within {ms}": len(rgb_rows) - len(paired),
            f"RGB frames with depth but without a pose within {ms}": no_pose,
        },
    }
    return sequence_captures(
        frames,
        folder / "rgb.txt",
        folder,
        depth_scale=DEPTH_SCALE,
        intrinsics=intrinsics,
        metadata=metadata,
        split=split,
    )


def _write_times(captures: CaptureSet) -> NDArray[np.float64]:
    """(N,) seconds for the files: the capture's own when they increase, else 30 Hz frames."""
    ts = captures.timestamps
    if ts is not None and (np.diff(ts) > 1e-6).all():
        return WRITE_T0 + ts
    return WRITE_T0 + np.arange(captures.num_views) / WRITE_FRAME_RATE_HZ


def save_tum(captures: CaptureSet, folder: str | os.PathLike[str]) -> Path:
    """Write `captures` in the TUM RGB-D layout, atomically (the folder appears whole or not at
    all), with calibration.txt (the first camera's intrinsics: every view must share them) and
    the capture's split in `SPLIT_FILE`. RGB PNGs are lossless; depth keeps 1/5000 m.

    Raises:
        CaptureError: the views do not share one camera model.
    """
    from PIL import Image

    folder = Path(folder)
    intr = shared_intrinsics(captures)
    check_output_folder(folder)
    remove_stale_temps(folder)
    times = _write_times(captures)
    with atomic_dir(folder) as tmp:
        (tmp / "rgb").mkdir()
        (tmp / "depth").mkdir()
        rgb_lines, depth_lines, gt_lines, names = [], [], [], []
        for i, cam in enumerate(captures.cameras):
            stamp = f"{times[i]:.6f}"
            name = f"rgb/{stamp}.png"
            Image.fromarray(captures.rgb[i]).save(tmp / name, optimize=False)
            Image.fromarray(depth_units(captures.depth[i], DEPTH_SCALE)).save(tmp / f"depth/{stamp}.png")
            c2w_cv = cam.c2w @ CV_TO_GL
            q = matrix_quaternion(c2w_cv[:3, :3])
            values = [*c2w_cv[:3, 3], *q]
            rgb_lines.append(f"{stamp} {name}")
            depth_lines.append(f"{stamp} depth/{stamp}.png")
            gt_lines.append(stamp + " " + " ".join(repr(float(v)) for v in values))
            names.append(name)
        head = "# written by repbench capture --format tum\n"
        (tmp / "rgb.txt").write_text(head + "# timestamp filename\n" + "\n".join(rgb_lines) + "\n")
        (tmp / "depth.txt").write_text(head + "# timestamp filename\n" + "\n".join(depth_lines) + "\n")
        (tmp / "groundtruth.txt").write_text(
            head + "# timestamp tx ty tz qx qy qz qw\n" + "\n".join(gt_lines) + "\n"
        )
        (tmp / "calibration.txt").write_text(
            " ".join(repr(v) for v in (intr.fx, intr.fy, intr.cx, intr.cy)) + "\n"
        )
        write_split(tmp, captures, names)
    return folder
