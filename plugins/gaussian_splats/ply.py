"""The standard 3DGS PLY: what the Inria code writes and gsplat, SuperSplat and web viewers read.

One `vertex` element of float32 properties, in the Inria order: x, y, z, nx, ny, nz (zeros),
f_dc_0..2, f_rest_0..(3 (K - 1) - 1) channel-major (all of red's higher bands, then green's,
then blue's), opacity (logit), scale_0..2 (log metres), rot_0..3 (w, x, y, z). repbench adds
header comments only: a format line, the render background, the build parameters as one
JSON line and the few train cameras `surface_points` renders depth from (one JSON line), so
any 3DGS file loads (with default parameters, a white background and no cameras) and ours
open in any 3DGS viewer.

Reading goes through `repbench.plugins._ply.read_ply`: the header is bounded and its vertex
count checked against the body before anything is allocated; the f_rest count must be one of
an SH degree 0..3's (0, 9, 24, 45); every value must be finite.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from repbench.core.camera import Camera
from repbench.core.errors import InputError
from repbench.core.schema import parse_json
from repbench.plugins import _neural as N
from repbench.plugins import _ply
from repbench.plugins.gaussian_splats.gaussians import Gaussians, sh_bases

FORMAT_COMMENT = "repbench.gaussian_splats/1"
PARAMS_PREFIX = "params "
CAMERAS_PREFIX = "cameras "
#: cameras a file may declare (ours hold `plugin.SURFACE_CAMERAS`; the header is bounded too)
MAX_CAMERAS = 64
#: the largest image side of a stored camera (surface_points renders its full image)
MAX_IMAGE_SIDE = 4096
#: f_rest property count -> SH degree
REST_DEGREE = {3 * (sh_bases(d) - 1): d for d in range(4)}


def property_names(degree: int) -> list[str]:
    """The vertex properties of a degree's file, in the Inria order."""
    rest = 3 * (sh_bases(degree) - 1)
    return (
        ["x", "y", "z", "nx", "ny", "nz"]
        + [f"f_dc_{i}" for i in range(3)]
        + [f"f_rest_{i}" for i in range(rest)]
        + ["opacity"]
        + [f"scale_{i}" for i in range(3)]
        + [f"rot_{i}" for i in range(4)]
    )


def vertex_array(g: Gaussians) -> NDArray[Any]:
    """(N,) structured float32 array of the Gaussians in the 3DGS layout."""
    n, rest = len(g), 3 * (sh_bases(g.degree) - 1)
    cols = [
        g.means,
        torch.zeros(n, 3),
        g.sh_dc.reshape(n, 3),
        # (N, K-1, 3) -> (N, 3, K-1): channel-major, as the Inria code flattens it (the
        # width is explicit: a map of no Gaussians, an online one before its first frame)
        g.sh_rest.transpose(1, 2).reshape(n, rest),
        g.opacity_logits.reshape(n, 1),
        g.log_scales,
        g.quats,
    ]
    flat = torch.cat([c.detach().float().cpu() for c in cols], 1).numpy()
    names = property_names(g.degree)
    arr = np.empty(n, np.dtype([(k, "<f4") for k in names]))
    for j, k in enumerate(names):
        arr[k] = flat[:, j]
    return arr


def comments(background: NDArray[np.float32], params: dict[str, Any], cameras: list[Camera]) -> list[str]:
    lines = [FORMAT_COMMENT, _ply.background_comment(background), PARAMS_PREFIX + json.dumps(params)]
    if cameras:  # a file without cameras (a foreign 3DGS file) has no such line
        lines.append(CAMERAS_PREFIX + json.dumps([c.to_dict() for c in cameras]))
    return lines


def write(
    path: str | os.PathLike[str],
    g: Gaussians,
    background: NDArray[np.float32],
    params: dict[str, Any],
    cameras: list[Camera],
) -> Path:
    """Write the Gaussians atomically as a binary little-endian 3DGS PLY."""
    lines = comments(background, params, cameras)
    return _ply.write_ply(path, [("vertex", vertex_array(g))], comments=lines)


def size(g: Gaussians, background: NDArray[np.float32], params: dict[str, Any], cameras: list[Camera]) -> int:
    """The bytes `write` writes, without writing."""
    arr = np.empty(len(g), np.dtype([(k, "<f4") for k in property_names(g.degree)]))
    return _ply.ply_size([("vertex", arr)], comments=comments(background, params, cameras))


def read(
    path: str | os.PathLike[str],
) -> tuple[Gaussians, NDArray[np.float32], dict[str, Any] | None, list[Camera]]:
    """Gaussians, background, the build parameters (when the file has them) and the stored
    cameras (empty when it has none) of a 3DGS PLY.

    Raises:
        FileNotFoundError: no such file. InputError: not a 3DGS PLY, a property missing, an
        f_rest count of no SH degree 0..3, a non-finite value, a malformed params or cameras
        comment (the message names the file).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"gaussian_splats: no such file {path}")
    ply = _ply.read_ply(path)
    g = _gaussians(ply)
    background = _ply.parse_background(ply.name, ply.comments)
    params = _json_comment(ply, PARAMS_PREFIX, dict)
    cams = _json_comment(ply, CAMERAS_PREFIX, list)
    return g, background, params, _cameras(ply.name, cams or [])


def _gaussians(ply: _ply.PlyFile) -> Gaussians:
    """The vertex element as Gaussians (checks the layout and that every value is finite)."""
    vert = ply.require("vertex", ["x", "y", "z", "opacity"])
    names = vert.dtype.names or ()
    n_rest = sum(1 for k in names if k.startswith("f_rest_"))
    if n_rest not in REST_DEGREE:
        raise InputError(f"{ply.name}: {n_rest} f_rest properties is no SH degree 0..3 (0, 9, 24 or 45)")
    degree = REST_DEGREE[n_rest]
    want = property_names(degree)
    ply.require("vertex", want)
    cols = np.stack([vert[k].astype(np.float32) for k in want], 1)
    if not np.isfinite(cols).all():
        raise InputError(f"{ply.name}: a Gaussian property is NaN or infinite")
    t = torch.from_numpy(np.ascontiguousarray(cols))
    n, k = len(t), sh_bases(degree)
    rest0 = 9 + 3 * (k - 1)
    quats = t[:, rest0 + 4 : rest0 + 8]
    if len(quats) and bool((quats.norm(dim=1) == 0).any()):
        raise InputError(f"{ply.name}: a Gaussian has a zero rotation quaternion")
    return Gaussians(
        means=t[:, 0:3].clone(),
        log_scales=t[:, rest0 + 1 : rest0 + 4].clone(),
        quats=quats.clone(),
        opacity_logits=t[:, rest0].clone(),
        sh_dc=t[:, 6:9].reshape(n, 1, 3).clone(),
        sh_rest=t[:, 9:rest0].reshape(n, 3, k - 1).transpose(1, 2).contiguous(),
    )


def _json_comment(ply: _ply.PlyFile, prefix: str, kind: type) -> Any:
    """The JSON value of the comment line starting with `prefix` (None if absent), of type `kind`."""
    what = prefix.strip()
    for c in ply.comments:
        if c.startswith(prefix):
            try:
                # the schema layer's parser: bounded nesting, no integer of over 4300 digits
                value = parse_json(c[len(prefix) :], f"{ply.name}: {what} comment")
            except InputError as exc:
                raise InputError(f"{ply.name}: malformed {what} comment: {exc}") from None
            if not isinstance(value, kind):
                json_kind = "object" if kind is dict else "array"
                raise InputError(f"{ply.name}: {what} comment must be a JSON {json_kind}")
            return value
    return None


def _cameras(name: str, cams: list[Any]) -> list[Camera]:
    """Cameras of the cameras comment: at most MAX_CAMERAS, each checked (`camera_from_dict`)."""
    if len(cams) > MAX_CAMERAS:
        raise InputError(f"{name}: {len(cams)} cameras, at most {MAX_CAMERAS}")
    try:
        return [N.camera_from_dict(c, MAX_IMAGE_SIDE) for c in cams]
    except InputError as exc:
        raise InputError(f"{name}: {exc}") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{name}: malformed camera in the cameras comment: {exc!r}") from None
