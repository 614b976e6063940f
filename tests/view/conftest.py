"""A tiny run folder shared by the viewer's tests (maps of real plugins, built in-process)."""

from __future__ import annotations

from pathlib import Path

import _tiny_run
import pytest


@pytest.fixture(scope="session")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _tiny_run.make_run(tmp_path_factory.mktemp("view"))
