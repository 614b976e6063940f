"""Capture sets on disk: one module per layout, and `load_captures`, which recognises them.

- `transforms`: repbench's own layout, nerfstudio's `transforms.json` (written and read).
- `blender`: the Blender NeRF-synthetic layout (`transforms_{train,test}.json`, RGBA,
  `camera_angle_x`).
- `tiny_nerf`: `tiny_nerf_data.npz` (images, poses, focal).
- `tum`, `replica`, `scannet`: the RGB-D sequence layouts of TUM RGB-D (and ETH3D SLAM),
  Replica as NICE-SLAM renders it, and ScanNet's exported frames (`_sequence` holds what they
  share: no masks, no ground truth, OpenCV axes, a split by frame order or a split file);
  each is written too (`WRITERS`), so the readers are tested on known captures.

Every path read from a file must stay inside the capture folder; every error names the file
and field; declared sizes are checked before anything is allocated (`safe_read`).
"""

from __future__ import annotations

import os
from collections.abc import Callable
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
from repbench.datasets.formats.replica import is_replica, load_replica, save_replica
from repbench.datasets.formats.scannet import is_scannet, load_scannet, save_scannet
from repbench.datasets.formats.tiny_nerf import load_tiny_nerf_npz
from repbench.datasets.formats.transforms import (
    FORMAT_VERSION,
    TRANSFORMS,
    depth_to_mm,
    load_transforms,
    save_captures,
)
from repbench.datasets.formats.tum import is_tum, load_tum, save_tum

__all__ = [
    "FORMATS",
    "FORMAT_VERSION",
    "MAX_DEPTH_M",
    "MAX_GT_GRID",
    "MAX_IMAGE_SIDE",
    "MAX_TOTAL_PIXELS",
    "MAX_VIEWS",
    "MIN_BOUNDS_EXTENT_M",
    "STALE_TEMP_AGE_S",
    "TRANSFORMS",
    "WRITERS",
    "check_output_folder",
    "depth_to_mm",
    "detect_format",
    "load_blender",
    "load_captures",
    "load_replica",
    "load_scannet",
    "load_tiny_nerf_npz",
    "load_transforms",
    "load_tum",
    "output_lock",
    "remove_stale_temps",
    "resolve_inside",
    "save_captures",
    "save_replica",
    "save_scannet",
    "save_tum",
]


#: the layouts `load_captures` reads, by the name `--format` takes
FORMATS = ("repbench", "nerfstudio", "blender", "tiny_nerf", "tum", "replica", "scannet")
#: the layouts `repbench capture --format` writes (besides repbench's own, `save_captures`)
WRITERS: dict[str, Callable[[CaptureSet, Path], Path]] = {
    "tum": save_tum,
    "replica": save_replica,
    "scannet": save_scannet,
}
_SEQUENCES: dict[str, Callable[[Path, Path | None], CaptureSet]] = {
    "tum": load_tum,
    "replica": load_replica,
    "scannet": load_scannet,
}


def detect_format(path: Path) -> str:
    """The layout of the capture at `path` (one of `FORMATS`; "repbench" for any
    transforms.json, which nerfstudio's tools write too).

    Raises:
        CaptureError: no such path, or no layout recognised (naming what each needs).
    """
    if path.is_file() and path.suffix == ".npz":
        return "tiny_nerf"
    if not path.exists():
        raise CaptureError(f"{path}: no such capture folder or file")
    if not path.is_dir():
        raise CaptureError(f"{path}: not a capture folder (nor a tiny_nerf .npz file)")
    checks = (
        ("repbench", (path / TRANSFORMS).is_file()),
        ("blender", (path / "transforms_train.json").is_file()),
        ("tiny_nerf", (path / "tiny_nerf_data.npz").is_file()),
        ("tum", is_tum(path)),
        ("replica", is_replica(path)),
        ("scannet", is_scannet(path)),
    )
    for name, found in checks:
        if found:
            return name
    raise CaptureError(
        f"{path}: found neither {TRANSFORMS} (repbench, nerfstudio), "
        "transforms_train.json (Blender), tiny_nerf_data.npz, rgb.txt + depth.txt (TUM RGB-D), "
        "results/ + traj.txt (Replica), nor color/ depth/ pose/ intrinsic/ (ScanNet)"
    )


def load_captures(
    path: str | os.PathLike[str], fmt: str | None = None, split: str | os.PathLike[str] | None = None
) -> CaptureSet:
    """Read a capture set from a folder in one of `FORMATS`, or a tiny_nerf .npz file.

    Args:
        path: the folder (or .npz file).
        fmt: the layout, or None to recognise it (`detect_format`).
        split: a split file for a sequence layout (`_sequence.frame_split`); None reads the
            folder's `repbench_split.json` if it has one, else holds out every k-th frame.

    Raises:
        CaptureError: missing or malformed input; the message names the file and field
            (and line, for the text files of the sequence layouts).
    """
    path = Path(path)
    if fmt is not None and fmt not in FORMATS:
        raise CaptureError(f"format {fmt!r} is not one of {', '.join(FORMATS)}")
    if not path.exists():
        raise CaptureError(f"{path}: no such capture folder or file")
    fmt = fmt or detect_format(path)
    split_path = None if split is None else Path(split)
    if split_path is not None and fmt not in _SEQUENCES:
        raise CaptureError(
            f"{split_path}: a split file is for the {', '.join(_SEQUENCES)} layouts, not {fmt}"
        )
    if fmt in _SEQUENCES:
        return _SEQUENCES[fmt](path, split_path)
    if fmt == "tiny_nerf":
        return load_tiny_nerf_npz(path if path.is_file() else path / "tiny_nerf_data.npz")
    if fmt == "blender":
        return load_blender(path)
    return load_transforms(path)
