"""Pinhole cameras in the OpenGL / NeRF convention.

Camera frame: x right, y up, the camera looks down -z. `c2w` maps camera coordinates to
world coordinates (metres). Pixel (u, v) has its centre at (u + 0.5, v + 0.5), v growing
downwards, as in nerfstudio and OpenGL rasterisation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class Camera:
    """One pinhole view.

    Attributes:
        fx, fy: focal lengths in pixels.
        cx, cy: principal point in pixels (the image centre is (width / 2, height / 2)).
        width, height: image size in pixels.
        c2w: (4, 4) float64 camera-to-world transform, OpenGL axes.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    c2w: NDArray[np.float64] = field(repr=False)

    @classmethod
    def from_fov(cls, fov_y_deg: float, width: int, height: int, c2w: NDArray[np.float64]) -> Camera:
        """A centred camera with vertical field of view `fov_y_deg` degrees, square pixels."""
        fy = 0.5 * height / math.tan(math.radians(fov_y_deg) / 2)
        return cls(fy, fy, width / 2, height / 2, width, height, np.asarray(c2w, np.float64))

    @property
    def origin(self) -> NDArray[np.float64]:
        """(3,) camera centre in world coordinates."""
        return self.c2w[:3, 3].copy()

    @property
    def fov_y_deg(self) -> float:
        """Vertical field of view in degrees."""
        return math.degrees(2 * math.atan(0.5 * self.height / self.fy))

    def pixel_dirs_camera(self) -> NDArray[np.float64]:
        """(H, W, 3) ray directions in the camera frame with z = -1, so t is depth."""
        u = np.arange(self.width) + 0.5
        v = np.arange(self.height) + 0.5
        uu, vv = np.meshgrid(u, v)
        x = (uu - self.cx) / self.fx
        y = -(vv - self.cy) / self.fy
        return np.stack([x, y, -np.ones_like(x)], axis=-1)

    def rays(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """World rays of every pixel, row-major.

        Returns:
            origins: (H*W, 3) float64. directions: (H*W, 3) float64, scaled so that the
            point `o + t * d` lies at depth t (metres along the optical axis), not unit length.
        """
        d = rotate_rows(self.pixel_dirs_camera().reshape(-1, 3), self.c2w[:3, :3].T)
        o = np.broadcast_to(self.origin, d.shape).copy()
        return o, d

    def unproject(self, depth: NDArray[np.floating]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """World points of the pixels with finite depth.

        Args:
            depth: (H, W) depth in metres along the optical axis, NaN where nothing was hit.

        Returns:
            points: (K, 3) float64 world points. valid: (H, W) bool, which pixels gave them.
        """
        if depth.shape != (self.height, self.width):
            raise ValueError(f"depth has shape {depth.shape}, camera is {(self.height, self.width)}")
        valid = np.isfinite(depth) & (depth > 0)
        o, d = self.rays()
        t = depth.reshape(-1).astype(np.float64)
        keep = valid.reshape(-1)
        return o[keep] + d[keep] * t[keep, None], valid

    def project(self, points: NDArray[np.floating]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Project world points into the image.

        Args:
            points: (N, 3) world points.

        Returns:
            uv: (N, 2) float64 continuous pixel coordinates (u right, v down; pixel (i, j)
            covers [j, j+1) x [i, i+1)). depth: (N,) float64 metres in front of the camera
            (negative behind it).
        """
        w2c = np.asarray(np.linalg.inv(self.c2w), np.float64)
        p = rotate_rows(np.asarray(points, np.float64), w2c[:3, :3].T) + w2c[:3, 3]
        z = -p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.cx + self.fx * p[:, 0] / z
            v = self.cy - self.fy * p[:, 1] / z
        return np.stack([u, v], axis=1), z

    def to_dict(self) -> dict[str, object]:
        """JSON-ready fields."""
        return {
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "width": self.width,
            "height": self.height,
            "c2w": self.c2w.tolist(),
        }


#: rows per matmul in `rotate_rows`: below the size at which OpenBLAS splits a product over threads
ROTATE_CHUNK = 1 << 16


def rotate_rows(points: NDArray[np.float64], m: NDArray[np.floating]) -> NDArray[np.float64]:
    """`points @ m` for (N, 3) float64 rows and a (3, 3) matrix, bit-identical, fast on a busy CPU.

    Two NumPy/OpenBLAS costs of this tiny product, measured on a loaded 2-core machine: a
    transposed (non-contiguous) `m` took ~300x as long as a contiguous one (80 ms against
    0.24 ms for 100k rows), and from about 250k rows OpenBLAS splits the product over threads
    that then wait for a busy core (171 ms against 3 ms single-threaded for 300k rows). So `m`
    is made contiguous and the rows go in blocks of ROTATE_CHUNK; every row's result is the
    same as in one product.
    """
    mc = np.ascontiguousarray(m, np.float64)
    if len(points) <= ROTATE_CHUNK:
        return np.asarray(points @ mc, np.float64)
    out = np.empty((len(points), mc.shape[1]), np.float64)
    for s in range(0, len(points), ROTATE_CHUNK):
        np.matmul(points[s : s + ROTATE_CHUNK], mc, out=out[s : s + ROTATE_CHUNK])
    return out


def look_at(
    eye: NDArray[np.floating], target: NDArray[np.floating], up: NDArray[np.floating]
) -> NDArray[np.float64]:
    """Camera-to-world (4, 4) of a camera at `eye` looking at `target`, OpenGL axes.

    When the view direction is parallel to `up` (a camera at the pole) another up vector is
    used, so the matrix is never NaN.
    """
    eye = np.asarray(eye, np.float64)
    forward = np.asarray(target, np.float64) - eye
    forward /= np.linalg.norm(forward)
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    if abs(float(forward @ up)) > 1 - 1e-9:
        # at the pole any horizontal axis will do; pick one that is stable for a given up
        up = np.array([0.0, 1.0, 0.0]) if abs(up[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    c2w = np.eye(4)
    c2w[:3, 0] = right
    c2w[:3, 1] = true_up
    c2w[:3, 2] = -forward
    c2w[:3, 3] = eye
    return c2w


# a stored rotation is orthonormal to this many digits (JSON keeps 17, hand edits fewer)
POSE_TOLERANCE = 1e-4


def pose_problem(c2w: NDArray[np.floating], tol: float = POSE_TOLERANCE) -> str | None:
    """Why `c2w` is not a rigid camera-to-world pose, or None if it is one.

    A pose is a (4, 4) finite matrix whose upper-left 3x3 is a rotation (R^T R = I and
    det R = 1 within `tol`) and whose last row is (0, 0, 0, 1). A scaled, sheared, mirrored or
    singular matrix makes every ray and projection meaningless, so readers refuse it.
    """
    m = np.asarray(c2w, np.float64)
    if m.shape != (4, 4):
        return f"must be 4x4, got shape {m.shape}"
    if not np.isfinite(m).all():
        return "has a non-finite entry"
    if np.abs(m[3] - [0, 0, 0, 1]).max() > tol:
        return f"last row must be [0, 0, 0, 1], got {m[3].tolist()}"
    r = m[:3, :3]
    err = float(np.abs(r.T @ r - np.eye(3)).max())
    if err > tol:
        return f"rotation is not orthonormal (max |R^T R - I| = {err:.3g} > {tol})"
    det = float(np.linalg.det(r))
    if abs(det - 1) > tol:
        return f"rotation has determinant {det:.6g}, expected 1 (a mirror image)"
    return None
