"""The original tiny_nerf notebook's `tiny_nerf_data.npz` (images, poses, focal)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from repbench.core.camera import Camera, pose_problem
from repbench.core.captures import CaptureSet
from repbench.core.errors import CaptureError
from repbench.datasets.formats._common import MAX_TOTAL_PIXELS
from repbench.datasets.safe_read import read_npz


def load_tiny_nerf_npz(path: Path, test_views: int = 5) -> CaptureSet:
    """Read the original tiny_nerf notebook's `tiny_nerf_data.npz` (images, poses, focal).

    `images` are (N, H, W, 3) float32 in [0, 1] on a black background; poses camera-to-world
    OpenGL. The notebook holds out view 101 for testing; here the last `test_views` views are
    the test split. No masks or depth: every pixel counts, near/far are its 2 and 6.
    """
    z = read_npz(
        path,
        {
            # the capture's pixel cap, three channels: refused from the header, before inflating
            "images": {"kinds": "fu", "ndim": 4, "expect": None, "max_elements": 3 * MAX_TOTAL_PIXELS},
            "poses": {"kinds": "f", "ndim": 3, "expect": None},
            "focal": {"kinds": "fiu", "ndim": 0, "expect": ()},
        },
    )
    images, poses, focal = z["images"], z["poses"], float(z["focal"])
    if images.ndim != 4 or images.shape[-1] != 3:
        raise CaptureError(f"{path}: images must be (N, H, W, 3), got {images.shape}")
    if poses.shape != (images.shape[0], 4, 4):
        raise CaptureError(f"{path}: poses must be ({images.shape[0]}, 4, 4), got {poses.shape}")
    if not (math.isfinite(focal) and focal > 0):
        raise CaptureError(f"{path}: focal must be a finite number > 0, got {focal}")
    n, h, w = images.shape[:3]
    if n < 2 or min(h, w) < 1:
        raise CaptureError(f"{path}: images {images.shape} hold {n} view(s); train and test need at least 2")
    if images.dtype == np.uint8:
        rgb = images
    else:  # view by view: a whole-array clip and scale would hold two more float copies
        rgb = np.empty(images.shape, np.uint8)
        for i in range(n):
            rgb[i] = np.round(np.clip(images[i], 0, 1) * 255)
        del images
    for i in range(n):
        problem = pose_problem(poses[i])
        if problem:
            raise CaptureError(f"{path}: poses[{i}] {problem}")
    cams = [Camera(focal, focal, w / 2, h / 2, w, h, poses[i].astype(np.float64)) for i in range(n)]
    k = min(test_views, n - 1)
    return CaptureSet(
        rgb=rgb,
        depth=np.full((n, h, w), np.nan, np.float32),
        mask=np.ones((n, h, w), bool),
        cameras=cams,
        near=2.0,
        far=6.0,
        bounds=np.array([[-1.5] * 3, [1.5] * 3]),
        background=np.zeros(3, np.float32),
        train=np.arange(n - k),
        test=np.arange(n - k, n),
        metadata={"source": str(path), "format": "tiny_nerf_npz"},
    )
