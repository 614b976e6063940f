"""Shared benchmark fixtures: the default R2D2 capture set and the parameter profile."""

from __future__ import annotations

import pytest

from repbench.core.captures import CaptureSet


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--bench-profile",
        default="quick",
        choices=("smoke", "quick", "paper"),
        help="Plugin parameter profile for the benchmarks (default: quick).",
    )


@pytest.fixture(scope="session")
def default_captures() -> CaptureSet:
    """The default R2D2 capture (106 views of 100x100), generated once and cached."""
    from repbench.datasets.cache import default_captures as load

    return load()


@pytest.fixture(scope="session")
def bench_profile(request: pytest.FixtureRequest) -> str:
    """The profile given with --bench-profile."""
    return str(request.config.getoption("--bench-profile"))
