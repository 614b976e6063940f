"""What a plugin hands back, checked the same way by the conformance suite and by the run.

`check_render` is the contract of `Renderable.render` (float32 colours in [0, 1] of the camera's
(height, width), depth in metres or NaN) and `check_saved` that of `Representation.save` (the
map is the one path `save` is given). Each raises `PluginOutputError` with what it got and
what it expected, so a plugin author reads the same sentence in a failed conformance test and
in a failed row of `repbench run`.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from repbench.core.camera import Camera

#: stray paths named in one message; the rest are counted
_STRAYS_SHOWN = 5


class PluginOutputError(Exception):
    """A plugin returned something its contract does not allow (a plugin fault, not bad input)."""


def check_render(
    rgb: object, depth: object, camera: Camera
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Check one `render(camera)` result and return it unchanged.

    Args:
        rgb: what render returned as the colour image; must be an (H, W, 3) float32 array
            with every value in [0, 1], H = `camera.height` and W = `camera.width`.
        depth: the depth image; must be an (H, W) float32 array of metres along the optical
            axis, > 0 where something is hit and NaN elsewhere (never inf, never <= 0).
        camera: the camera the view was rendered for.

    Returns:
        (rgb, depth) as given.

    Raises:
        PluginOutputError: the message says what was returned and what was expected, with a
            hint for the usual slips (0-255 colours, float64, height and width swapped).
    """
    h, w = camera.height, camera.width
    want_rgb = f"expected float32 in [0, 1] of shape ({h}, {w}, 3) (height, width, 3)"
    if not isinstance(rgb, np.ndarray):
        raise PluginOutputError(f"render() returned rgb of type {type(rgb).__name__}; {want_rgb}")
    if rgb.dtype != np.float32 or rgb.shape != (h, w, 3):
        raise PluginOutputError(
            f"render() returned rgb of dtype {rgb.dtype}, shape (H, W, 3) = {rgb.shape}; "
            f"{want_rgb}{_image_hint(rgb, (h, w, 3))}"
        )
    finite = np.isfinite(rgb)
    if not finite.all() or rgb.min() < 0 or rgb.max() > 1:
        shown = rgb[finite]
        span = f"[{shown.min():.4g}, {shown.max():.4g}]" if shown.size else "none finite"
        bad = int((~finite).sum())
        not_finite = f", {bad} not finite" if bad else ""
        hint = " (0-255 colours? divide by 255)" if shown.size and shown.max() > 1.5 else ""
        raise PluginOutputError(f"render() returned rgb with values {span}{not_finite}; {want_rgb}{hint}")

    want_depth = f"expected float32 metres of shape ({h}, {w}) (height, width), NaN where nothing is hit"
    if not isinstance(depth, np.ndarray):
        raise PluginOutputError(f"render() returned depth of type {type(depth).__name__}; {want_depth}")
    if depth.dtype != np.float32 or depth.shape != (h, w):
        raise PluginOutputError(
            f"render() returned depth of dtype {depth.dtype}, shape (H, W) = {depth.shape}; "
            f"{want_depth}{_image_hint(depth, (h, w))}"
        )
    hit = depth[~np.isnan(depth)]
    wrong = ~(np.isfinite(hit) & (hit > 0))
    if wrong.any():
        raise PluginOutputError(
            f"render() returned depth with {int(wrong.sum())} pixels that are neither NaN nor a "
            f"finite depth > 0 (e.g. {float(hit[wrong][0])!r}); depth is metres along the optical "
            "axis where something is hit, NaN where nothing is"
        )
    return rgb, depth


def _image_hint(a: NDArray[np.generic], want: tuple[int, ...]) -> str:
    """A hint for the usual slip behind a wrong dtype or shape, or ""."""
    h, w = want[:2]
    if h != w and a.shape[:2] == (w, h) and a.shape[2:] == want[2:]:
        return " (height and width swapped? an image is (camera.height, camera.width))"
    if np.issubdtype(a.dtype, np.integer):
        return " (0-255 colours? return float32 / 255)" if len(want) == 3 else " (integer depth?)"
    if a.dtype != np.float32 and np.issubdtype(a.dtype, np.floating):
        return " (cast with .astype(np.float32))"
    return ""


def stray_paths(root: Path, keep: Path) -> list[str]:
    """Everything under `root` other than `keep`, what `keep` holds, and the folders above it.

    Args:
        root: a folder.
        keep: a path under `root` (a file, or a directory whose whole content is kept).

    Returns:
        The other paths, relative to `root`, as sorted POSIX strings.
    """
    root, keep = Path(root).resolve(), Path(keep).resolve()
    allowed_dirs = {keep, *keep.parents}
    out = []
    for folder, dirs, files in os.walk(root):
        here = Path(folder)
        if here == keep or keep in here.parents:
            dirs.clear()  # inside the kept directory: all of it belongs to the map
            continue
        for name in [*dirs, *files]:
            p = here / name
            if p != keep and p not in allowed_dirs:
                out.append(p.relative_to(root).as_posix())
        dirs[:] = [d for d in dirs if here / d in allowed_dirs]
    return sorted(out)


def check_saved(returned: object, given: Path, root: Path) -> Path:
    """Check what `save(given)` did and return the saved path.

    `save(path)` writes the map at `path` (one file, or one directory that holds the map's
    files) and returns it: `load(path)` is given that path alone, so nothing may live beside
    it. `root` is a folder that was empty before the call and holds `given`, directly or in
    a subfolder, so that a sidecar written next to `given` or one folder above it shows up.

    Args:
        returned: what `save` returned.
        given: the path `save` was called with.
        root: the folder to look in.

    Returns:
        `given`.

    Raises:
        PluginOutputError: `save` returned another path, left nothing at `given`, or wrote
            anything else under `root` (the message names those paths).
    """
    if not isinstance(returned, str | os.PathLike):
        raise PluginOutputError(f"save() returned {returned!r}; expected the path it was given, {given}")
    path = Path(returned)
    if path.resolve() != Path(given).resolve():
        raise PluginOutputError(f"save() returned {path}; expected the path it was given, {given}")
    if not path.exists():
        raise PluginOutputError(f"save() returned {path}, but nothing is there")
    strays = stray_paths(root, given)
    if strays:
        # named from the map's folder, so "../x" is a file written one folder up
        base, top = Path(given).resolve().parent, Path(root).resolve()
        names = [Path(os.path.relpath(top / s, base)).as_posix() for s in strays]
        shown = ", ".join(names[:_STRAYS_SHOWN])
        more = f" and {len(names) - _STRAYS_SHOWN} more" if len(names) > _STRAYS_SHOWN else ""
        raise PluginOutputError(
            f"save({Path(given).name}) also wrote {shown}{more} beside it: load() is given the saved "
            "path alone, so a map is that one file (or one directory holding all its files)"
        )
    return path
