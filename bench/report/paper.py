"""The paper's numbers (Gante et al., `docs/paper.md`), in one place.

Its results table (sizes and build times of four maps), the two ratios of its conclusion, the
capture protocol a run must follow to be set beside it, and its Tiny-NeRF grid of 36 runs
(Table 1: seed x learning rate x encoding functions L) with the PSNR of each run. The run
report (`report.py`) and the sweep report (`sweep_report.py`) read them from here.
Units: sizes in MB of 10^6 bytes (the paper's), times in seconds, PSNR in dB.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

MB = 1e6  # the paper's MB are 10^6 bytes


@dataclass(frozen=True)
class PaperRow:
    """One row of the paper's results table: which plugin stands for it, its size and time."""

    label: str
    plugin: str
    size_mb: float
    time_s: float
    note: str = ""


PAPER_ROWS = (
    PaperRow("mesh", "poisson_mesh", 4.5, 28800.0),
    PaperRow("point cloud", "point_cloud", 12.0, 2.0),
    PaperRow("voxel map", "voxel_carving", 21.2, 166.0),
    PaperRow("Tiny-NeRF", "tiny_nerf", 1.5, 1808.33, "1808.33 s per run in the text, 1008 s in the table"),
)
PAPER_NERF_TABLE_TIME_S = 1008.0

# the paper's conclusion, "Tiny-NeRF needs about 3x less memory and about 6x more time":
# 3x is the mesh's size over Tiny-NeRF's (4.5 / 1.5); 6x is Tiny-NeRF's table time over the
# voxel map's (1008 / 166 = 6.07; with the text's 1808.33 s it is 10.9)
CLAIMS = (
    ("less memory", "Tiny-NeRF needs {r}x less memory than the mesh", "poisson_mesh", "tiny_nerf", "size"),
    ("more time", "Tiny-NeRF needs {r}x more time than the voxel map", "tiny_nerf", "voxel_carving", "time"),
)

# the paper's capture protocol: what a run must match to be set beside it
PAPER_OBJECT = "r2d2.urdf"
PAPER_VIEWS = 106
PAPER_IMAGE = [100, 100]  # (height, width), as `CaptureSet.image_size`
PAPER_CAMERA_PATH = "hemisphere"
PAPER_FOV_DEG = 17.70
PAPER_PROFILE = "paper"

# The paper's Tiny-NeRF grid (Table 1), by the tiny_nerf plugin's Params names: L is num_freqs.
PAPER_PLUGIN = "tiny_nerf"
PAPER_GRID: dict[str, list[Any]] = {
    "seed": [2057, 5680, 7461],
    "lr": [5e-3, 5e-4, 5e-5],
    "num_freqs": [6, 9, 10, 12],
}
PAPER_COLLAPSED_DB = 2.6257  # every collapsed run of the paper scored exactly this
PAPER_POOR_DB = 20.0  # its two other failed runs (10.36, 13.07 dB) sit far below the converged ones
# paper Table 1, PSNR dB: (seed, lr) -> values for L = 6, 9, 10, 12
_PAPER_ROWS: dict[tuple[int, float], tuple[float, float, float, float]] = {
    (2057, 5e-3): (2.6257, 25.2288, 13.0715, 2.6257),
    (2057, 5e-4): (2.6257, 26.0206, 2.6257, 2.6257),
    (2057, 5e-5): (2.6257, 25.8503, 2.6257, 2.6257),
    (7461, 5e-3): (10.3574, 24.9485, 2.6257, 2.6257),
    (7461, 5e-4): (2.6257, 25.8503, 2.6257, 2.6257),
    (7461, 5e-5): (2.6257, 26.0206, 2.6257, 2.6257),
    (5680, 5e-3): (2.6257, 24.9485, 2.6257, 24.8149),
    (5680, 5e-4): (2.6257, 25.6864, 2.6257, 26.1979),
    (5680, 5e-5): (2.6257, 25.6864, 2.6257, 25.6864),
}
PAPER_PSNR: dict[tuple[int, float, int], float] = {
    (seed, lr, L): v
    for (seed, lr), vals in _PAPER_ROWS.items()
    for L, v in zip((6, 9, 10, 12), vals, strict=True)
}


def paper_psnr(plugin: str, factors: Mapping[str, Any]) -> float | None:
    """The paper's PSNR (dB) for this run's seed, lr and L, where the paper ran them."""
    if plugin != PAPER_PLUGIN or not all(k in factors for k in PAPER_GRID):
        return None
    try:
        key = (int(factors["seed"]), float(factors["lr"]), int(factors["num_freqs"]))
    except (TypeError, ValueError):
        return None
    for (s, lr, L), v in PAPER_PSNR.items():
        if (s, L) == key[::2] and math.isclose(lr, key[1], rel_tol=1e-9):
            return v
    return None


def image_size_text(size: Any) -> str:
    """A run's `image_size` (height, width) as `WxH`, the order `repbench capture --size` takes.

    Args:
        size: the run record's `[height, width]` pixels; anything else prints as given.

    Returns:
        e.g. "96x80" for a `--size 96x80` capture (80 rows of 96 pixels); "unknown" when empty.
    """
    values = list(size or [])
    if len(values) == 2:
        return f"{values[1]}x{values[0]}"
    return "x".join(map(str, values)) or "unknown"


def paper_status(value: float | None) -> str | None:
    """The status of one of the paper's runs: None where absent.

    "collapsed": the constant-output score 2.6257 dB (22 runs); "poor": far below the converged
    runs (10.36 and 13.07 dB; the paper counts these two with the collapsed ones as its 24 of
    36 failed runs); "ok": the rest (24.8-26.2 dB).
    """
    if value is None:
        return None
    if math.isclose(value, PAPER_COLLAPSED_DB, abs_tol=1e-4):
        return "collapsed"
    return "poor" if value < PAPER_POOR_DB else "ok"


def _mapping(value: Any) -> dict[str, Any]:
    """`value` when it is a dict, else {} (run.json written by older or other tools)."""
    return value if isinstance(value, dict) else {}


def _camera_path(meta: dict[str, Any]) -> str | None:
    """The capture's camera path name where its metadata records one."""
    opts = _mapping(meta.get("options"))
    for src in (meta, opts):
        for key in ("camera_path", "path"):
            if isinstance(src.get(key), str):
                return str(src[key])
    return None


def paper_caveats(info: dict[str, Any]) -> list[str]:
    """Why this run's numbers are not comparable with the paper's ([] when they are).

    The paper used r2d2.urdf, 106 hemisphere views of 100x100 px at 17.70 degrees, and its own
    settings (the `paper` profile: e.g. Tiny-NeRF's 5000 iterations). Read from run_info's
    profile and the capture's metadata; a capture that records no generator options (a Blender
    or npz set) is not known to follow the protocol.
    """
    caps = _mapping(info.get("captures"))
    meta = _mapping(caps.get("metadata"))
    opts = _mapping(meta.get("options"))
    out = []
    profile = info.get("profile")
    if profile != PAPER_PROFILE:
        out.append(f"the {profile or 'unknown'} profile, not the paper's settings (--profile paper)")
    obj = meta.get("object")
    if obj != PAPER_OBJECT:
        out.append(f"object {obj or 'unknown'}, not {PAPER_OBJECT}")
    if caps.get("views") != PAPER_VIEWS:
        out.append(f"{caps.get('views', 'unknown')} views, not {PAPER_VIEWS}")
    size = list(caps.get("image_size") or [])
    if size != PAPER_IMAGE:
        out.append(f"{image_size_text(size)} px images, not {image_size_text(PAPER_IMAGE)}")
    path = _camera_path(meta)
    if path is not None and path != PAPER_CAMERA_PATH:
        out.append(f"camera path {path}, not the paper's {PAPER_CAMERA_PATH}")
    elif path is None and not opts:
        out.append("camera poses of unknown origin (the capture records no generator options)")
    fov = opts.get("fov_deg")
    if isinstance(fov, int | float) and not math.isclose(float(fov), PAPER_FOV_DEG, abs_tol=1e-6):
        out.append(f"field of view {fov:g} degrees, not {PAPER_FOV_DEG:g}")
    return out
