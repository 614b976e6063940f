"""The import-linter contract ([tool.importlinter] in pyproject.toml) holds, and fails on a planted break.

Each test copies the five packages into a temporary `repbench/` namespace beside a copy of
pyproject.toml and runs `lint-imports` there, so a planted import changes the copy only.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PARTS = ("core", "datasets", "plugins", "bench", "cli")
LINT_IMPORTS = Path(sys.executable).parent / "lint-imports"

# each lint-imports run analyses the whole copy: a few seconds
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not LINT_IMPORTS.exists(), reason="import-linter is not installed (dev extra)"),
]


def _copy_tree(tmp_path: Path) -> Path:
    """tmp/repbench/<part> for each part, and tmp/pyproject.toml; returns tmp/repbench."""
    pkg = tmp_path / "repbench"
    for part in PARTS:
        shutil.copytree(ROOT / part, pkg / part, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    return pkg


def _lint(where: Path) -> subprocess.CompletedProcess[str]:
    # the copy first on the path: it, not the installed (editable) repbench, is what is analysed
    env = {**os.environ, "PYTHONPATH": str(where)}
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache"], cwd=where, env=env, capture_output=True, text=True, timeout=120
    )


def _plant(path: Path, line: str) -> None:
    """Add an import line after the module's `from __future__` line."""
    text = path.read_text()
    head, sep, tail = text.partition("from __future__ import annotations\n")
    assert sep, f"{path} has no __future__ import to plant after"
    path.write_text(f"{head}{sep}\n{line}\n{tail}")


def test_the_tree_keeps_the_contract(tmp_path: Path) -> None:
    _copy_tree(tmp_path)
    res = _lint(tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "Contracts: 4 kept, 0 broken." in res.stdout


@pytest.mark.parametrize(
    ("module", "line", "broken"),
    [
        # an upward import: the contract (core) imports the CLI
        ("core/errors.py", "import repbench.cli.main  # noqa", "Layers: cli -> bench -> datasets -> core"),
        # the bench imports a plugin by name
        (
            "bench/results.py",
            "import repbench.plugins.octree  # noqa",
            "The bench and the CLI know no plugin",
        ),
        # a plugin imports the bench
        (
            "plugins/octree.py",
            "import repbench.bench.harness  # noqa",
            "Plugins import the contract (core) only",
        ),
        # the cycle that cli/main had: a command module importing main back
        ("cli/run.py", "import repbench.cli.main  # noqa", "No import cycles between the modules of a layer"),
        # the cycle that sweep_report had: the tables importing the sweep runner back
        (
            "bench/report/sweep_report.py",
            "import repbench.bench.sweeps.grid  # noqa",
            "No import cycles between the modules of a layer",
        ),
    ],
)
def test_a_planted_import_breaks_the_contract(tmp_path: Path, module: str, line: str, broken: str) -> None:
    pkg = _copy_tree(tmp_path)
    _plant(pkg / module, line)
    res = _lint(tmp_path)
    assert res.returncode != 0, res.stdout
    assert f"{broken} BROKEN" in res.stdout
