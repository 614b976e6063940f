"""The default capture set, generated once and cached on disk."""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict
from pathlib import Path

from repbench.core.captures import CaptureSet


def cache_root() -> Path:
    """Where generated capture sets are kept: `$REPBENCH_CACHE` or `~/.cache/repbench`."""
    return Path(os.environ.get("REPBENCH_CACHE", Path.home() / ".cache" / "repbench"))


def cached_capture_dir(object_name: str = "r2d2.urdf", **options: object) -> Path:
    """The capture folder for these generator options, generated now if absent.

    The folder name carries a hash of the options, so changing any option makes a new set.
    """
    from repbench.datasets.formats import TRANSFORMS, save_captures
    from repbench.datasets.pybullet_capture import CaptureOptions, generate_captures

    opts = CaptureOptions(object=object_name, **options)
    key = hashlib.sha256(json.dumps(asdict(opts), sort_keys=True, default=str).encode()).hexdigest()[:12]
    stem = Path(object_name).stem.replace(".", "_")
    folder = cache_root() / "captures" / f"{stem}-{key}"
    if not (folder / TRANSFORMS).is_file():
        save_captures(generate_captures(opts), folder)
    return folder


def default_captures(object_name: str = "r2d2.urdf", **options: object) -> CaptureSet:
    """The cached capture set of `object_name` with the paper's defaults (106 views, 100x100)."""
    from repbench.datasets.formats import load_captures

    return load_captures(cached_capture_dir(object_name, **options))
