"""What every capture reader shares: the caps, paths kept inside the folder, JSON objects,
numeric fields, checked poses and images whose size and channels are checked before decoding.

Every error names the file and field (`CaptureError`, exit 2 from the CLI).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import pose_problem
from repbench.core.errors import CaptureError
from repbench.datasets import capture_schema as schema
from repbench.datasets.safe_read import read_json

# what a capture may declare before anything is read (repbench capture has the same caps)
MAX_IMAGE_SIDE = schema.MAX_IMAGE_SIDE
MAX_VIEWS = schema.MAX_VIEWS
#: metres: the smallest extent of the bounds along any axis (a micron)
MIN_BOUNDS_EXTENT_M = 1e-6
#: metres: depth beyond this is not a measurement (the schema's farthest extent)
MAX_DEPTH_M = schema.MAX_EXTENT_M
MAX_TOTAL_PIXELS = 2**27  # about 1.1 GB of rgb, depth and masks in memory


def resolve_inside(root: Path, rel: Any, where: str) -> Path:
    """`root / rel`, refusing anything that is not a relative path staying inside `root`.

    Raises:
        CaptureError: `rel` is not a string, is absolute, or escapes `root` (also via symlinks).
    """
    if not isinstance(rel, str) or not rel:
        raise CaptureError(f"{where}: expected a relative path string, got {rel!r}")
    if os.path.isabs(rel):
        raise CaptureError(f"{where}: absolute path {rel!r} is not allowed; paths stay inside {root}")
    try:
        root_real = root.resolve()
        full = (root / rel).resolve()
    except (RuntimeError, OSError, ValueError) as exc:  # a symlink loop, a NUL byte, ENAMETOOLONG
        raise CaptureError(f"{where}: path {rel!r} cannot be resolved ({exc})") from None
    if full != root_real and root_real not in full.parents:
        raise CaptureError(f"{where}: path {rel!r} escapes the capture folder {root}")
    return full


def read_object(path: Path) -> dict[str, Any]:
    doc = read_json(path)
    if not isinstance(doc, dict):
        raise CaptureError(f"{path}: expected a JSON object at the top level")
    return doc


def number_field(
    doc: dict[str, Any], key: str, where: str, kind: type | tuple[type, ...] = (int, float)
) -> Any:
    if key not in doc:
        raise CaptureError(f"{where}: missing field {key!r}")
    value = doc[key]
    if not isinstance(value, kind) or isinstance(value, bool):
        raise CaptureError(f"{where}: field {key!r} has invalid value {value!r}")
    return value


def pose_matrix(value: Any, where: str) -> NDArray[np.float64]:
    """A checked camera-to-world pose from a 3x4 or 4x4 nested list."""
    try:
        m = np.asarray(value, np.float64)
    except (TypeError, ValueError, OverflowError):
        raise CaptureError(f"{where}: transform_matrix is not numeric") from None
    if m.shape == (3, 4):
        m = np.vstack([m, [0, 0, 0, 1]])
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise CaptureError(f"{where}: transform_matrix must be a finite 4x4 matrix, got shape {m.shape}")
    problem = pose_problem(m)
    if problem:
        raise CaptureError(f"{where}: transform_matrix {problem}")
    return m


_CHANNELS = {"1": 1, "L": 1, "P": 1, "I;16": 1, "I": 1, "LA": 2, "RGB": 3, "RGBA": 4}


def read_image(
    path: Path, where: str, size: tuple[int, int] | None = None, channels: tuple[int, ...] = (3, 4)
) -> NDArray[Any]:
    """The pixels of the image `path`, after its size and channels have been checked.

    Args:
        size: required (H, W), checked on the header before any pixel is decoded (so a
            small file that declares a huge image is refused without allocating it).
        channels: allowed channel counts (1 for grey or 16-bit, 3 RGB, 4 RGBA).
    """
    from PIL import Image

    if not path.is_file():
        raise CaptureError(f"{where}: image file {path} does not exist")
    try:
        with Image.open(path) as im:
            w, h = im.size
            if max(h, w) > MAX_IMAGE_SIDE:
                raise CaptureError(
                    f"{where}: image {path.name} is {h}x{w} pixels, over the {MAX_IMAGE_SIDE} limit"
                )
            if size is not None and (h, w) != size:
                raise CaptureError(
                    f"{where}: image {path.name} is {h}x{w} pixels (HxW), expected {size[0]}x{size[1]}"
                )
            n = _CHANNELS.get(im.mode)
            if n not in channels:
                want = " or ".join(str(c) for c in channels)
                raise CaptureError(
                    f"{where}: image {path.name} has {n if n else 'unknown'} channel(s) (mode {im.mode}), "
                    f"expected {want}"
                )
            im.load()
            arr = np.asarray(im.convert("L") if im.mode == "P" else im)
    except CaptureError:
        raise
    except Exception as exc:  # PIL raises OSError, SyntaxError, DecompressionBombError, ...
        raise CaptureError(f"{where}: cannot read image {path} ({type(exc).__name__}: {exc})") from None
    return arr
