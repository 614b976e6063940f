"""The wheel holds every subpackage: pyproject's `packages` against the folders on disk."""

from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


# the source folders and the package each installs as (pyproject's package-dir)
FOLDERS = {folder: package for package, folder in pyproject()["tool"]["setuptools"]["package-dir"].items()}


def packages_on_disk(root: Path = ROOT) -> set[str]:
    """Dotted names of every folder with an __init__.py under the source folders."""
    found = set()
    for folder, package in FOLDERS.items():
        if not (root / folder).is_dir():
            continue
        for init in (root / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(root / folder)
            found.add(".".join([package, *rel.parts]))
    return found


def test_every_subpackage_is_listed_in_pyproject() -> None:
    listed = set(pyproject()["tool"]["setuptools"]["packages"])
    missing = packages_on_disk() - listed
    assert not missing, f"pyproject.toml [tool.setuptools] packages lacks {sorted(missing)}"


def test_the_check_sees_a_subpackage(tmp_path: Path) -> None:
    # the walk itself: a nested package is found, a folder without __init__.py is not
    for sub in ("core", "plugins/deep/er", "plugins/data_only", "datasets"):
        (tmp_path / sub).mkdir(parents=True, exist_ok=True)
    for sub in ("core", "plugins", "plugins/deep", "plugins/deep/er", "datasets"):
        (tmp_path / sub / "__init__.py").write_text("")
    assert packages_on_disk(tmp_path) == {
        "repbench.core",
        "repbench.plugins",
        "repbench.plugins.deep",
        "repbench.plugins.deep.er",
        "repbench.datasets",
    }


def test_package_dir_maps_the_source_folders() -> None:
    assert pyproject()["tool"]["setuptools"]["package-dir"] == {v: k for k, v in FOLDERS.items()}
