"""A tiny run folder written in-process: maps of real plugins built on an analytic capture."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest

from repbench.bench.results import RunFolder
from repbench.core.analytic import analytic_captures
from repbench.core.registry import load_registry
from repbench.datasets.formats import save_captures

#: plugin -> parameter overrides on top of its smoke profile (a few training steps: a map to
#: draw, not a good one)
PLUGINS: dict[str, dict[str, Any]] = {
    "point_cloud": {},
    "poisson_mesh": {},
    "voxel_carving": {},
    "octree": {},
    "tsdf": {},
    "gaussian_splats": {"iterations": 3},
    "tiny_nerf": {"iterations": 3},
}


def make_run(root: Path, plugins: dict[str, dict[str, Any]] | None = None) -> Path:
    """RUN_DIR with run.json (naming a saved capture folder), a row and a map per plugin."""
    plugins = PLUGINS if plugins is None else plugins
    captures = analytic_captures("sphere", size=0.5, views=10, width=32, height=24, test_fraction=0.2)
    cap_dir = save_captures(captures, root / "captures")
    folder = RunFolder(root / "run")
    folder.create()
    folder.write_run_info(
        {"profile": "smoke", "plugins": [{"name": n} for n in plugins], "captures": {"path": str(cap_dir)}}
    )
    registry = load_registry()
    for name, overrides in plugins.items():
        cls = registry.get(name)
        params = dataclasses.replace(cls.profile_params("smoke"), **overrides)
        rep = cls(params)
        rep.build(captures)
        saved = rep.save(folder.maps_dir / f"{name}{cls.suffix}")
        folder.write_result(
            {
                "name": name,
                "status": "ok",
                "size_bytes": saved.stat().st_size,
                "psnr": 20.5,
                "fscore": 0.75,
                "distance_mae": 0.004,
                "fscore_threshold": 0.0173,
                "map_file": str(saved.relative_to(folder.root)),
            }
        )
    return folder.root


_BUILT: dict[Path, Path] = {}


def shared_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny run, built once per test session however many modules ask for it (each
    module's `run_dir` fixture calls this; a conftest.py here would shadow tests/conftest.py,
    which tests import by name)."""
    base = tmp_path_factory.getbasetemp()
    if base not in _BUILT:
        _BUILT[base] = make_run(tmp_path_factory.mktemp("view"))
    return _BUILT[base]
