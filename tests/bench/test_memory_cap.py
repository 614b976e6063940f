"""bench.memory_cap: the parent's reads under the run's memory limit."""

from __future__ import annotations

import resource
from pathlib import Path

import numpy as np
import pytest

from repbench.bench.harness.memory_cap import memory_capped
from repbench.core.analytic import analytic_captures
from repbench.core.errors import InputError
from repbench.datasets.formats import load_captures, save_captures

MiB = 2**20


def test_an_allocation_over_the_cap_is_refused_and_the_limit_restored() -> None:
    before = resource.getrlimit(resource.RLIMIT_DATA)
    refused = r"capture/x: reading it needs more than the memory limit of 0.59 GiB"
    with pytest.raises(InputError, match=refused), memory_capped(600 * MiB, "capture/x"):
        np.ones(1500 * MiB, np.uint8)
    assert resource.getrlimit(resource.RLIMIT_DATA) == before
    assert np.ones(1500 * MiB, np.uint8)[-1] == 1  # the cap is gone after the block


def test_a_tiny_limit_still_lets_the_read_import_its_libraries(tmp_path: Path) -> None:
    # 1 MiB would fail PIL's import (its shared object's data segment): the floor applies
    folder = tmp_path / "cap"
    save_captures(analytic_captures("box", views=4, width=32, height=24), folder)
    with memory_capped(2**20, str(folder)):
        assert load_captures(folder).num_views == 4


def test_a_capture_within_the_cap_loads(tmp_path: Path) -> None:
    folder = tmp_path / "cap"
    save_captures(analytic_captures("box", views=6, width=32, height=24), folder)
    with memory_capped(512 * MiB, str(folder)):
        got = load_captures(folder)
    assert got.image_size == (24, 32)
    with memory_capped(None, str(folder)):  # no limit: nothing changes
        assert load_captures(folder).num_views == 6
