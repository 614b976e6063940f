"""A rectified stereo pair with a ground-truth disparity map as a two-view real capture.

The left view, with the depth its disparity gives, is the train view; the right view is held
out (its RGB for the image metrics; it has no depth of its own). The world frame is the left
camera's OpenCV frame (x right, y down, z forward, metres); the right camera sits `baseline_m`
along x, rectified (same orientation), its principal point `doffs_px` to the right of the
left one's (Middlebury's convention: doffs = cx_right - cx_left). Depth along the optical
axis: z = f * B / (d + doffs), Middlebury's formula; pixels without a finite disparity have
none (NaN). A pixel of the left image at column u_L is seen by the right camera at
u_R = u_L - d.

`motorcycle_captures` is the Middlebury 2014 "motorcycle" pair that scikit-image ships
(`skimage.data.stereo_motorcycle()`, 4x down-sampled, calibration in its docstring): one real
RGB-D view with exact depth, for tests and the README's real-data example. No masks (every
pixel is a target, `metadata["has_masks"]` False) and no ground-truth mesh.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.datasets.formats._sequence import CV_TO_GL, Intrinsics, depth_bounds, depth_near_far


@dataclass(frozen=True)
class StereoCalibration:
    """A rectified pair's calibration, OpenCV's pixel convention (pixel (0, 0) centred at 0).

    Attributes:
        focal_px: focal length of both cameras. cx, cy: the left camera's principal point.
        baseline_m: the right camera's offset along the left camera's x axis, metres.
        doffs_px: cx_right - cx_left.
    """

    focal_px: float
    cx: float
    cy: float
    baseline_m: float
    doffs_px: float


#: scikit-image's down-sampled motorcycle pair (its `stereo_motorcycle` docstring)
MOTORCYCLE = StereoCalibration(focal_px=994.978, cx=311.193, cy=254.877, baseline_m=0.193001, doffs_px=31.086)


def disparity_depth(disparity: NDArray[np.floating], calib: StereoCalibration) -> NDArray[np.float32]:
    """(H, W) float32 metres z = f * B / (d + doffs) of a disparity map in pixels; NaN where the
    disparity is not finite (Middlebury marks unknown pixels inf, scikit-image NaN)."""
    d = np.asarray(disparity, np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = calib.focal_px * calib.baseline_m / (d + calib.doffs_px)
        ok = np.isfinite(d) & (d + calib.doffs_px > 0)
    return np.where(ok, z, np.nan).astype(np.float32)


def _block_mean(img: NDArray[Any], s: int) -> NDArray[np.float64]:
    """The mean of each s x s block (the image cropped to whole blocks); NaN propagates."""
    h, w = img.shape[0] // s * s, img.shape[1] // s * s
    x = np.asarray(img[:h, :w], np.float64)
    return x.reshape(h // s, s, w // s, s, *x.shape[2:]).mean(axis=(1, 3))


def _downsample(
    left: NDArray[np.uint8],
    right: NDArray[np.uint8],
    disparity: NDArray[np.floating],
    calib: StereoCalibration,
    s: int,
) -> tuple[NDArray[np.uint8], NDArray[np.float64], StereoCalibration]:
    """Both views and the disparity as means of s x s blocks, and the calibration that goes
    with them: (2, H/s, W/s, 3) uint8 images, (H/s, W/s) disparity in small-image pixels."""
    rgb = np.stack([np.round(_block_mean(v, s)) for v in (left, right)]).astype(np.uint8)
    disp = _block_mean(disparity, s) / s  # pixels of the small image
    small = StereoCalibration(
        calib.focal_px / s,
        (calib.cx + 0.5) / s - 0.5,
        (calib.cy + 0.5) / s - 0.5,
        calib.baseline_m,
        calib.doffs_px / s,
    )
    return rgb, disp, small


def _pair_cameras(calib: StereoCalibration, w: int, h: int) -> list[Camera]:
    """The left camera at the origin and the right one `baseline_m` to its right (rectified),
    whose principal point is offset by doffs (Middlebury's convention), OpenGL axes."""
    right_cv = np.eye(4)
    right_cv[0, 3] = calib.baseline_m
    f = calib.focal_px
    return [
        Intrinsics(f, f, calib.cx, calib.cy).camera(w, h, CV_TO_GL.copy()),
        Intrinsics(f, f, calib.cx + calib.doffs_px, calib.cy).camera(w, h, right_cv @ CV_TO_GL),
    ]


def stereo_pair_captures(
    left: NDArray[np.uint8],
    right: NDArray[np.uint8],
    disparity: NDArray[np.floating],
    calib: StereoCalibration,
    *,
    stride: int = 1,
    source: str = "stereo pair",
) -> CaptureSet:
    """The two-view capture of a rectified pair (see the module docstring).

    Args:
        left, right: (H, W, 3) uint8 images. disparity: (H, W) of the left image, pixels.
        calib: the pair's calibration at this resolution.
        stride: down-sample both views by the mean of stride x stride blocks (the disparity
            too, before it becomes depth: a block with an unknown pixel is unknown), so a test
            can use a small copy; the intrinsics follow (f / s, (c + 0.5) / s - 0.5).
        source: recorded in the metadata.

    Raises:
        InputError: images of other shapes, or a stride below 1.
    """
    if left.shape != right.shape or left.ndim != 3 or left.shape[2] != 3 or disparity.shape != left.shape[:2]:
        raise InputError(
            f"{source}: left {left.shape}, right {right.shape} and disparity {disparity.shape} must be "
            "(H, W, 3), (H, W, 3) and (H, W)"
        )
    if stride < 1:
        raise InputError(f"{source}: stride must be at least 1, got {stride}")
    rgb, disp, small = _downsample(left, right, disparity, calib, stride)
    depth_left = disparity_depth(disp, small)
    h, w = depth_left.shape
    cams = _pair_cameras(small, w, h)
    depth = np.stack([depth_left, np.full((h, w), np.nan, np.float32)])
    near, far = depth_near_far(depth, source)
    metadata: dict[str, Any] = {
        "format": "stereo_pair",
        "source": source,
        "has_masks": False,
        "calibration": asdict(calib),
        "stride": stride,
        "split": {"rule": "left view trains, right view held out"},
    }
    return CaptureSet(
        rgb=rgb,
        depth=depth,
        mask=np.ones((2, h, w), bool),
        cameras=cams,
        near=near,
        far=far,
        bounds=depth_bounds(cams, depth),
        # what a map shows where it holds nothing: white, as in repbench's own captures
        background=np.ones(3, np.float32),
        train=np.array([0]),
        test=np.array([1]),
        ground_truth=None,
        metadata=metadata,
    )


def motorcycle_captures(stride: int = 1) -> CaptureSet:
    """The Middlebury 2014 motorcycle pair from scikit-image (500 x 741 at stride 1), as
    `stereo_pair_captures` makes it.

    Raises:
        InputError: scikit-image (a development dependency) is not installed.
    """
    try:
        from skimage import data
    except ImportError:
        raise InputError("the motorcycle pair comes with scikit-image: pip install scikit-image") from None
    left, right, disparity = data.stereo_motorcycle()
    source = "Middlebury 2014 motorcycle (scikit-image data.stereo_motorcycle)"
    return stereo_pair_captures(left, right, disparity, MOTORCYCLE, stride=stride, source=source)
