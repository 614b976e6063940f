"""The Replica layout of NICE-SLAM (and the SLAM methods that reuse its renders), read and written::

    results/frame000000.jpg   RGB
    results/depth000000.png   16-bit, value / 6553.5 = metres, 0 = none
    traj.txt                  line i: frame i's camera-to-world, 16 numbers, a row-major 4x4,
                              OpenCV axes (NICE-SLAM negates its y and z columns on reading)
    cam_params.json           {"camera": {"w", "h", "fx", "fy", "cx", "cy", "scale"}}, here or
                              in the folder above (where the Replica download keeps it)

Without cam_params.json the camera is NICE-SLAM's `configs/Replica/replica.yaml` one (1200 x
680, fx = fy = 600, cx 599.5, cy 339.5, scale 6553.5), for images of that size only. The frames
are renders without times: the capture has no timestamps, its frame order is the path.
"""

from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from repbench.core.atomic import atomic_dir
from repbench.core.captures import CaptureSet
from repbench.core.errors import CaptureError
from repbench.datasets.formats._common import read_image, read_object, resolve_inside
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

DEPTH_SCALE = 6553.5  # NICE-SLAM's png_depth_scale for Replica
#: NICE-SLAM's Replica camera (w, h, fx, fy, cx, cy), OpenCV's pixel convention
NICE_SLAM_CAMERA = (1200, 680, 600.0, 600.0, 599.5, 339.5)
JPEG_QUALITY = 95
_FRAME = re.compile(r"frame(\d+)\.jpg")


def is_replica(folder: Path) -> bool:
    """Whether `folder` looks like the layout (results/ and traj.txt)."""
    return (folder / "results").is_dir() and (folder / "traj.txt").is_file()


def _camera(folder: Path, hw: tuple[int, int]) -> tuple[Intrinsics, float, str]:
    """(intrinsics, depth scale, where they came from) for images of size `hw`."""
    for path in (folder / "cam_params.json", folder.parent / "cam_params.json"):
        if path.is_file():
            cam: Any = read_object(path).get("camera")
            keys = ("w", "h", "fx", "fy", "cx", "cy", "scale")
            ok = isinstance(cam, dict) and all(
                isinstance(cam.get(k), int | float)
                and not isinstance(cam.get(k), bool)
                and math.isfinite(cam[k])
                for k in keys
            )
            if not ok or min(cam["fx"], cam["fy"], cam["scale"]) <= 0:
                raise CaptureError(
                    f"{path}: camera must hold finite numbers {', '.join(keys)} (fx, fy, scale > 0)"
                )
            if (int(cam["h"]), int(cam["w"])) != hw:
                raise CaptureError(
                    f"{path}: camera is {cam['h']}x{cam['w']} (HxW) but the images are {hw[0]}x{hw[1]}"
                )
            return Intrinsics(cam["fx"], cam["fy"], cam["cx"], cam["cy"]), float(cam["scale"]), str(path)
    w, h, fx, fy, cx, cy = NICE_SLAM_CAMERA
    if (h, w) != hw:
        raise CaptureError(
            f"{folder}: no cam_params.json here or above, and the images are {hw[0]}x{hw[1]}, not "
            f"NICE-SLAM's Replica {h}x{w}: give the camera in cam_params.json"
        )
    return Intrinsics(fx, fy, cx, cy), DEPTH_SCALE, "NICE-SLAM's configs/Replica/replica.yaml"


def _frame_numbers(results: Path) -> list[int]:
    """The numbers of results/frame*.jpg, ascending."""
    return numbered_files(results, _FRAME, "frame*.jpg")


def load_replica(folder: Path, split: Path | None = None) -> CaptureSet:
    """Read the Replica / NICE-SLAM layout in `folder` (see the module docstring).

    Raises:
        CaptureError: naming the file and line: a traj.txt line that is not 16 numbers or not a
            rigid pose, fewer poses than frames, a missing depth image, one of another size
            than its RGB image or not 16 bits.
    """
    results, traj = folder / "results", folder / "traj.txt"
    numbers = _frame_numbers(results)
    rows = text_rows(traj)
    if len(rows) < numbers[-1] + 1:
        raise CaptureError(
            f"{traj}: {len(rows)} poses, but frame{numbers[-1]:06d}.jpg needs line {numbers[-1] + 1}"
        )
    frames = []
    for k in numbers:
        words, where = rows[k]
        try:
            m = np.asarray([float(x) for x in words], np.float64)
        except ValueError:
            raise CaptureError(
                f"{where}: a pose is 16 numbers (a row-major 4x4), got {words[:4]}..."
            ) from None
        if m.size != 16:
            raise CaptureError(f"{where}: a pose is 16 numbers (a row-major 4x4), got {m.size}")
        # through resolve_inside: a symlinked image must not lead out of the folder
        rgb = resolve_inside(folder, f"results/frame{k:06d}.jpg", where)
        frames.append(
            Frame(
                rgb=rgb,
                depth=resolve_inside(folder, f"results/depth{k:06d}.png", where),
                c2w_gl=opencv_pose(m.reshape(4, 4), where),
                name=f"results/{rgb.name}",
                where=f"{rgb} (pose: {where})",
            )
        )
    hw = read_image(frames[0].rgb, frames[0].where).shape[:2]
    intrinsics, scale, source = _camera(folder, (int(hw[0]), int(hw[1])))
    metadata: dict[str, Any] = {"format": "replica", "intrinsics": source, "dropped": {}}
    return sequence_captures(
        frames, traj, folder, depth_scale=scale, intrinsics=intrinsics, metadata=metadata, split=split
    )


def save_replica(captures: CaptureSet, folder: str | os.PathLike[str]) -> Path:
    """Write `captures` in the Replica / NICE-SLAM layout, atomically, with cam_params.json and
    the split file. RGB is JPEG (quality 95, lossy, as the layout's); depth keeps 1/6553.5 m.

    Raises:
        CaptureError: the views do not share one camera model.
    """
    from PIL import Image

    folder = Path(folder)
    intr = shared_intrinsics(captures)
    cam0 = captures.cameras[0]
    check_output_folder(folder)
    remove_stale_temps(folder)
    with atomic_dir(folder) as tmp:
        (tmp / "results").mkdir()
        lines, names = [], []
        for i, cam in enumerate(captures.cameras):
            Image.fromarray(captures.rgb[i]).save(tmp / f"results/frame{i:06d}.jpg", quality=JPEG_QUALITY)
            Image.fromarray(depth_units(captures.depth[i], DEPTH_SCALE)).save(
                tmp / f"results/depth{i:06d}.png"
            )
            lines.append(" ".join(repr(float(v)) for v in (cam.c2w @ CV_TO_GL).reshape(-1)))
            names.append(f"results/frame{i:06d}.jpg")
        (tmp / "traj.txt").write_text("\n".join(lines) + "\n")
        camera = {
            "w": cam0.width,
            "h": cam0.height,
            "fx": intr.fx,
            "fy": intr.fy,
            "cx": intr.cx,
            "cy": intr.cy,
        }
        (tmp / "cam_params.json").write_text(
            json.dumps({"camera": {**camera, "scale": DEPTH_SCALE}}, indent=2) + "\n"
        )
        write_split(tmp, captures, names)
    return folder
