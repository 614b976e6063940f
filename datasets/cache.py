"""The default capture set, generated once and cached on disk."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from repbench.core.captures import CaptureSet

if TYPE_CHECKING:
    from repbench.datasets.pybullet_capture import CaptureOptions

LOCK_TIMEOUT_S = 3600.0  # generating the default set takes about a minute; a stuck lock ends in an error


def cache_root() -> Path:
    """Where generated capture sets are kept: `$REPBENCH_CACHE` or `~/.cache/repbench`."""
    return Path(os.environ.get("REPBENCH_CACHE", Path.home() / ".cache" / "repbench"))


def capture_key(opts: CaptureOptions) -> str:
    """12 hex digits naming the cached set of `opts`.

    A hash of the options as the capture stores them (`stored_options`: a field appended to
    CaptureOptions is left out at its default, so the default set keeps its folder), the file
    format's and the generator's versions and, for a scene file, the sha256 of its bytes (an
    edited file is another scene under the same name).
    """
    from repbench.datasets.formats import FORMAT_VERSION
    from repbench.datasets.pybullet_capture import GENERATOR_VERSION, resolve_object_preset, stored_options
    from repbench.datasets.scenes import load_scene

    opts = resolve_object_preset(opts)
    spec: dict[str, Any] = {
        "options": stored_options(opts),
        "format_version": FORMAT_VERSION,
        "generator": GENERATOR_VERSION,
    }
    if opts.scene is not None:
        sha = load_scene(opts.scene).sha256
        if sha is not None:
            spec["scene_sha256"] = sha
    return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:12]


def cached_capture_dir(object_name: str = "r2d2.urdf", *, workers: int | None = None, **options: Any) -> Path:
    """The capture folder for these generator options, generated now if absent.

    `options` are CaptureOptions fields (`scene="tabletop"` for a scene). The folder name
    carries `capture_key`, so changing the options, the scene file or the file format makes a
    new set. A lock file beside the folder (`filelock`) makes a
    second process that asks for the same set at the same time wait for the first and reuse
    its folder, instead of generating it again and replacing it under the first's readers.
    `workers`: render processes (`generate_captures`; None: its default, one per CPU),
    which do not change the files and so are not part of the key.
    """
    from filelock import FileLock

    from repbench.datasets.formats import TRANSFORMS, save_captures
    from repbench.datasets.pybullet_capture import CaptureOptions, generate_captures

    opts = CaptureOptions(object=object_name, **options)
    key = capture_key(opts)
    stem = Path(opts.scene if opts.scene is not None else object_name).stem.replace(".", "_")
    folder = cache_root() / "captures" / f"{stem}-{key}"
    if (folder / TRANSFORMS).is_file():
        return folder  # the common case takes no lock
    folder.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(str(folder.parent / f".{folder.name}.lock"), timeout=LOCK_TIMEOUT_S):
        if not (folder / TRANSFORMS).is_file():  # another process may have made it meanwhile
            save_captures(generate_captures(opts, workers=workers), folder)
    return folder


def default_captures(object_name: str = "r2d2.urdf", **options: Any) -> CaptureSet:
    """The cached capture set of `object_name` with the paper's defaults (106 views, 100x100)."""
    from repbench.datasets.formats import load_captures

    return load_captures(cached_capture_dir(object_name, **options))
