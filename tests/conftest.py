"""Shared fixtures: tiny captures made in memory, markers and their guards."""

from __future__ import annotations

import pytest

from repbench.core.analytic import analytic_captures
from repbench.core.captures import CaptureSet


def cuda_available() -> bool:
    """Whether a CUDA device can be used (torch imported lazily)."""
    try:
        import torch
    except ImportError:
        return False
    return bool(torch.cuda.is_available())


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # the guard calls the function: a bare `torch.cuda.is_available` would always be truthy
    if cuda_available():
        return
    skip = pytest.mark.skip(reason="needs a CUDA device; none is present")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def sphere_captures() -> CaptureSet:
    """An analytic sphere of radius 0.5 m: 12 views of 32x32 (9 train, 3 test)."""
    return analytic_captures("sphere", size=0.5, views=12, width=32, height=32)


@pytest.fixture(scope="session")
def box_captures() -> CaptureSet:
    """An analytic cube of half-edge 0.4 m: 16 views of 32x32."""
    return analytic_captures("box", size=0.4, views=16, width=32, height=32)
