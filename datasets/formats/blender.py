"""The Blender NeRF-synthetic layout (lego, chair, ...): `transforms_{train,val,test}.json`,
RGBA PNGs, `camera_angle_x`."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.core.errors import CaptureError
from repbench.core.schema import validate
from repbench.datasets import capture_schema as schema
from repbench.datasets.formats._common import pose_matrix, read_image, read_object, resolve_inside


def _split_rgba(
    img: NDArray[np.uint8], background: NDArray[np.float32]
) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
    """RGBA -> (RGB composited on `background`, mask alpha > 0.5)."""
    if img.ndim == 3 and img.shape[2] == 4:
        a = img[..., 3:].astype(np.float32) / 255.0
        rgb = img[..., :3].astype(np.float32) / 255.0 * a + background * (1 - a)
        return np.round(rgb * 255).astype(np.uint8), a[..., 0] > 0.5
    if img.ndim == 3 and img.shape[2] == 3:
        return img, np.ones(img.shape[:2], bool)
    raise ValueError(f"expected RGB or RGBA, got shape {img.shape}")


def load_blender(folder: Path) -> CaptureSet:
    """Read the Blender NeRF-synthetic layout (lego, chair, ...): `transforms_{split}.json`.

    `file_path` has no extension in those files (".png" is added). Images are RGBA; alpha
    becomes the mask and the colour is composited on white, as the NeRF paper does. Test
    views come from `transforms_test.json` (`transforms_val.json` is ignored). There is no
    depth, so near/far default to the dataset's 2 and 6.
    """
    background = np.ones(3, np.float32)
    views: list[_View] = []
    for split_name in ("train", "test"):
        jpath = folder / f"transforms_{split_name}.json"
        if not jpath.is_file():
            if split_name == "train":
                raise CaptureError(f"{jpath}: missing")
            continue
        views += _read_split(folder, jpath, split_name, background)
    sizes = {v.rgb.shape for v in views}
    if len(sizes) > 1:
        raise CaptureError(f"{folder}: images have different sizes {sorted(sizes)}; repbench needs one size")
    rgb_arr = np.stack([v.rgb for v in views])
    n, h, w = rgb_arr.shape[:3]
    split_arr = np.asarray([v.split for v in views])
    return CaptureSet(
        rgb=rgb_arr,
        depth=np.full((n, h, w), np.nan, np.float32),
        mask=np.stack([v.mask for v in views]),
        cameras=[v.camera for v in views],
        near=2.0,
        far=6.0,
        bounds=np.array([[-1.5] * 3, [1.5] * 3]),
        background=background,
        train=np.flatnonzero(split_arr == "train"),
        test=np.flatnonzero(split_arr == "test"),
        metadata={"source": str(folder), "format": "blender"},
    )


@dataclass(frozen=True)
class _View:
    """One frame of a split file: RGB (H, W, 3) uint8 on the background, mask (H, W) bool."""

    rgb: NDArray[np.uint8]
    mask: NDArray[np.bool_]
    camera: Camera
    split: str


def _read_split(folder: Path, jpath: Path, split_name: str, background: NDArray[np.float32]) -> list[_View]:
    """The frames of one `transforms_{split_name}.json`, validated against the schema first."""
    doc = read_object(jpath)
    # camera_angle_x in (0, pi), 1 to MAX_VIEWS frames of a path and a pose (the schema)
    validate(schema.Blender, doc, jpath, error=CaptureError)
    angle = float(doc["camera_angle_x"])
    views = []
    for i, fr in enumerate(doc["frames"]):
        where = f"{jpath}: frames[{i}]"
        rel = fr["file_path"]
        if not rel.endswith(".png"):
            rel = rel + ".png"
        img = read_image(resolve_inside(folder, rel, f"{where}.file_path"), where)
        try:
            rgb, mask = _split_rgba(img, background)
        except ValueError as exc:
            raise CaptureError(f"{where}: {exc}") from None
        h, w = rgb.shape[:2]
        focal = 0.5 * w / math.tan(0.5 * angle)
        c2w = pose_matrix(fr.get("transform_matrix"), where)
        views.append(_View(rgb, mask, Camera(focal, focal, w / 2, h / 2, w, h, c2w), split_name))
    return views
