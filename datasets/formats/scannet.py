"""ScanNet's exported frames (its SensReader's `--export_*` output), read and written::

    color/<i>.jpg                  RGB (1296 x 968 in ScanNet)
    depth/<i>.png                  16-bit millimetres, 0 = none (640 x 480 in ScanNet)
    pose/<i>.txt                   4x4 camera-to-world, OpenCV axes; rows of -inf where the
                                   tracking was lost
    intrinsic/intrinsic_color.txt  4x4 (fx, fy on the diagonal, cx, cy in the last column)
    intrinsic/intrinsic_depth.txt

A frame whose pose holds -inf (lost tracking) is dropped, and `metadata["dropped"]` counts them.
ScanNet registers depth to colour but stores them at other sizes; when the sizes differ the
camera is the depth camera (intrinsic_depth.txt) and each colour image is resized to the depth
image's size (bilinear), as the SLAM methods that read ScanNet do; `metadata["color_resized"]`
says so. Frames are 30 Hz sensor frames numbered in order: timestamps are i / 30 s.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core.atomic import atomic_dir
from repbench.core.captures import CaptureSet
from repbench.core.errors import CaptureError
from repbench.datasets.formats._common import read_image, resolve_inside
from repbench.datasets.formats._sequence import (
    CV_TO_GL,
    Frame,
    Intrinsics,
    depth_units,
    numbered_files,
    opencv_pose,
    sequence_captures,
    shared_intrinsics,
    text_rows,
    write_split,
)
from repbench.datasets.formats.folders import check_output_folder, remove_stale_temps

DEPTH_SCALE = 1000.0  # millimetres
FRAME_RATE_HZ = 30.0
JPEG_QUALITY = 95


def is_scannet(folder: Path) -> bool:
    """Whether `folder` looks like the layout (color/, depth/, pose/ and intrinsic/)."""
    return all((folder / sub).is_dir() for sub in ("color", "depth", "pose", "intrinsic"))


def _matrix(path: Path) -> NDArray[np.float64]:
    """The 4x4 matrix of a text file (4 lines of 4 numbers; -inf and nan are numbers here)."""
    rows = text_rows(path)
    try:
        m = np.asarray([[float(x) for x in words] for words, _ in rows], np.float64)
    except ValueError:
        raise CaptureError(f"{path}: expected a 4x4 matrix of numbers") from None
    if m.shape != (4, 4):
        raise CaptureError(f"{path}: expected a 4x4 matrix (4 lines of 4 numbers), got shape {m.shape}")
    return m


def _intrinsics(path: Path) -> Intrinsics:
    k = _matrix(path)
    if not np.isfinite(k).all() or min(k[0, 0], k[1, 1]) <= 0:
        raise CaptureError(f"{path}: intrinsics must be finite with fx, fy > 0")
    return Intrinsics(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]))


# ASCII digits only, as str.isdigit on an ASCII stem
_COLOR = re.compile(r"([0-9]+)\.jpg")


def _frame_ids(color: Path) -> list[int]:
    """The numbers of color/<i>.jpg, ascending."""
    return numbered_files(color, _COLOR, "<number>.jpg")


def load_scannet(folder: Path, split: Path | None = None) -> CaptureSet:
    """Read ScanNet's exported frames in `folder` (see the module docstring).

    Raises:
        CaptureError: naming the file: a missing depth image or pose, a pose with NaN or not
            rigid, intrinsics that are not a 4x4 matrix, a depth image that is not 16 bits,
            every pose lost.
    """
    frames, lost = [], 0
    for i in _frame_ids(folder / "color"):
        pose_path = resolve_inside(folder, f"pose/{i}.txt", f"{folder / 'color'}/{i}.jpg")
        m = _matrix(pose_path)
        if np.isnan(m).any():
            raise CaptureError(f"{pose_path}: the pose holds NaN (lost tracking is written as -inf)")
        if np.isinf(m).any():
            lost += 1
            continue
        # through resolve_inside: a symlinked image must not lead out of the folder
        frames.append(
            Frame(
                rgb=resolve_inside(folder, f"color/{i}.jpg", str(pose_path)),
                depth=resolve_inside(folder, f"depth/{i}.png", str(pose_path)),
                c2w_gl=opencv_pose(m, str(pose_path)),
                name=f"color/{i}.jpg",
                where=f"{folder / 'color' / f'{i}.jpg'} (pose: {pose_path})",
                timestamp=i / FRAME_RATE_HZ,
            )
        )
    if not frames:
        raise CaptureError(f"{folder / 'pose'}: every pose is lost (-inf): no frame to read")
    color_hw = read_image(frames[0].rgb, frames[0].where).shape[:2]
    depth_hw = read_image(frames[0].depth, str(frames[0].depth), None, (1,)).shape[:2]
    resized = tuple(color_hw) != tuple(depth_hw)
    which = "intrinsic_depth.txt" if resized else "intrinsic_color.txt"
    intrinsics = _intrinsics(folder / "intrinsic" / which)
    metadata: dict[str, Any] = {
        "format": "scannet",
        "intrinsics": f"intrinsic/{which}",
        "dropped": {"frames whose pose is -inf (lost tracking)": lost},
    }
    if resized:
        metadata["color_resized"] = {"from_hw": list(color_hw), "to_hw": list(depth_hw)}
    return sequence_captures(
        frames,
        folder / "pose",
        folder,
        depth_scale=DEPTH_SCALE,
        intrinsics=intrinsics,
        metadata=metadata,
        split=split,
        rgb_size=(int(depth_hw[0]), int(depth_hw[1])) if resized else None,
    )


def _matrix_text(m: NDArray[np.floating]) -> str:
    return "\n".join(" ".join(repr(float(v)) for v in row) for row in np.asarray(m)) + "\n"


def save_scannet(captures: CaptureSet, folder: str | os.PathLike[str]) -> Path:
    """Write `captures` as ScanNet's exported frames, atomically: colour and depth at one size
    (so the colour camera is the depth camera), both intrinsics files, the split file. RGB is
    JPEG (quality 95, lossy, as ScanNet's); depth keeps millimetres.

    Raises:
        CaptureError: the views do not share one camera model.
    """
    from PIL import Image

    folder = Path(folder)
    intr = shared_intrinsics(captures)
    check_output_folder(folder)
    remove_stale_temps(folder)
    k = np.array([[intr.fx, 0, intr.cx, 0], [0, intr.fy, intr.cy, 0], [0, 0, 1, 0], [0, 0, 0, 1]], np.float64)
    with atomic_dir(folder) as tmp:
        for sub in ("color", "depth", "pose", "intrinsic"):
            (tmp / sub).mkdir()
        names = []
        for i, cam in enumerate(captures.cameras):
            Image.fromarray(captures.rgb[i]).save(tmp / f"color/{i}.jpg", quality=JPEG_QUALITY)
            Image.fromarray(depth_units(captures.depth[i], DEPTH_SCALE)).save(tmp / f"depth/{i}.png")
            (tmp / f"pose/{i}.txt").write_text(_matrix_text(cam.c2w @ CV_TO_GL))
            names.append(f"color/{i}.jpg")
        for name in ("intrinsic_color.txt", "intrinsic_depth.txt"):
            (tmp / "intrinsic" / name).write_text(_matrix_text(k))
        for name in ("extrinsic_color.txt", "extrinsic_depth.txt"):
            (tmp / "intrinsic" / name).write_text(_matrix_text(np.eye(4)))
        write_split(tmp, captures, names)
    return folder
