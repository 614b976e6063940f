"""PEP 561: every repbench part ships py.typed, and an outside plugin type-checks against it."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2]
HULL = ROOT / "tests" / "thirdparty" / "repbench_hull" / "src" / "repbench_hull.py"
# what a plugin author's strict mypy settings look like: scipy ships no annotations
MYPY_INI = (
    "[mypy]\nstrict = True\nwarn_unused_ignores = True\n\n[mypy-scipy.*]\nignore_missing_imports = True\n"
)


def _setuptools() -> dict[str, object]:
    return dict(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"])


def _folder(package: str, package_dir: dict[str, str]) -> Path:
    """The checkout folder of a package named in [tool.setuptools] packages (via package-dir)."""
    parts = package.split(".")
    for n in range(len(parts), 0, -1):
        mapped = package_dir.get(".".join(parts[:n]))
        if mapped is not None:
            return ROOT / mapped / Path(*parts[n:])
    raise AssertionError(f"{package}: not under any package-dir entry")


def test_every_package_of_the_wheel_has_the_marker_and_package_data_ships_it() -> None:
    conf = _setuptools()
    package_data, package_dir, packages = conf["package-data"], conf["package-dir"], conf["packages"]
    assert isinstance(package_data, dict) and isinstance(package_dir, dict) and isinstance(packages, list)
    assert "py.typed" in package_data["*"]
    for package in packages:
        assert (_folder(package, package_dir) / "py.typed").is_file(), package


@pytest.mark.slow
def test_an_outside_plugin_type_checks_strictly_in_this_venv(tmp_path: Path) -> None:
    # mypy --strict on the example plugin, in the interpreter's own environment as
    # scripts/setup.sh made it (the strict editable install's tree of links) or as a wheel
    # installs it: no PYTHONPATH and no tree of our own, so an install mode whose import hook
    # mypy cannot follow fails here ("Class cannot subclass RepParams (has type Any)",
    # "Cannot find implementation or library stub for module named repbench.core").
    (tmp_path / "mypy.ini").write_text(MYPY_INI)
    assert "type: ignore" not in HULL.read_text()  # clean without ignores
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "MYPYPATH")}
    cmd = [sys.executable, "-m", "mypy", "--config-file", "mypy.ini", "--cache-dir", os.devnull, str(HULL)]
    done = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "Success: no issues found in 1 source file" in done.stdout
