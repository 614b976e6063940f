"""Capture sets on disk: one module per layout, and `load_captures`, which recognises them.

- `transforms`: repbench's own layout, nerfstudio's `transforms.json` (written and read).
- `blender`: the Blender NeRF-synthetic layout (`transforms_{train,test}.json`, RGBA,
  `camera_angle_x`).
- `tiny_nerf`: `tiny_nerf_data.npz` (images, poses, focal).

Every path read from a file must stay inside the capture folder; every error names the file
and field; declared sizes are checked before anything is allocated (`safe_read`).
"""

from __future__ import annotations

import os
from pathlib import Path

from repbench.core.captures import CaptureSet
from repbench.core.errors import CaptureError
from repbench.datasets.formats._common import (
    MAX_DEPTH_M,
    MAX_IMAGE_SIDE,
    MAX_TOTAL_PIXELS,
    MAX_VIEWS,
    MIN_BOUNDS_EXTENT_M,
    resolve_inside,
)
from repbench.datasets.formats.blender import load_blender
from repbench.datasets.formats.folders import (
    STALE_TEMP_AGE_S,
    check_output_folder,
    output_lock,
    remove_stale_temps,
)
from repbench.datasets.formats.ground_truth_files import MAX_GT_GRID
from repbench.datasets.formats.tiny_nerf import load_tiny_nerf_npz
from repbench.datasets.formats.transforms import (
    FORMAT_VERSION,
    TRANSFORMS,
    depth_to_mm,
    load_transforms,
    save_captures,
)

__all__ = [
    "FORMAT_VERSION",
    "MAX_DEPTH_M",
    "MAX_GT_GRID",
    "MAX_IMAGE_SIDE",
    "MAX_TOTAL_PIXELS",
    "MAX_VIEWS",
    "MIN_BOUNDS_EXTENT_M",
    "STALE_TEMP_AGE_S",
    "TRANSFORMS",
    "check_output_folder",
    "depth_to_mm",
    "load_blender",
    "load_captures",
    "load_tiny_nerf_npz",
    "load_transforms",
    "output_lock",
    "remove_stale_temps",
    "resolve_inside",
    "save_captures",
]


def load_captures(path: str | os.PathLike[str]) -> CaptureSet:
    """Read a capture set from a folder (transforms.json or Blender layout) or an .npz file.

    Raises:
        CaptureError: missing or malformed input; the message names the file and field.
    """
    path = Path(path)
    if path.is_file() and path.suffix == ".npz":
        return load_tiny_nerf_npz(path)
    if not path.exists():
        raise CaptureError(f"{path}: no such capture folder or file")
    if not path.is_dir():
        raise CaptureError(f"{path}: not a capture folder (nor a tiny_nerf .npz file)")
    if (path / TRANSFORMS).is_file():
        return load_transforms(path)
    if (path / "transforms_train.json").is_file():
        return load_blender(path)
    npz = path / "tiny_nerf_data.npz"
    if npz.is_file():
        return load_tiny_nerf_npz(npz)
    raise CaptureError(f"{path}: found neither {TRANSFORMS}, transforms_train.json nor tiny_nerf_data.npz")
