"""The shipped benchmarks: a pytest plugin (entry point `pytest11`) that times any registered plugins.

    pytest --repbench-plugins mine,point_cloud --benchmark-json out.json
    pytest-benchmark compare out.json

adds, for each named plugin (built-ins and third-party ones alike), pytest-benchmark tests in
three groups of like work, so the table sets the plugins side by side:

- `build`: `build(captures)` on the same capture (`--repbench-captures PATH`, default: the
  cached default R2D2 capture) with the `--repbench-profile` parameters (default quick);
- `query`: `query` of the same N points uniform in the capture bounds (`--repbench-query-points`);
- `render`: `render` of the same held-out views (Renderable plugins only; others are skipped
  with the reason).

pytest loads this module in every run of anyone who installs repbench, so it imports only
pytest and the standard library, and does nothing unless `--repbench-plugins` is given; the
tests themselves live in `repbench.bench.pytest_benchmarks`, imported only then. Without
pytest-benchmark the options still parse, and giving `--repbench-plugins` is a usage error
that says what to install.
"""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest

PROFILE_CHOICES = ("smoke", "quick", "paper")
DEFAULT_QUERY_POINTS = 100_000
BENCHMARKS_MODULE = "repbench.bench.pytest_benchmarks"


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("repbench", "repbench benchmarks of registered representations")
    group.addoption(
        "--repbench-plugins",
        default=None,
        metavar="A,B",
        help="Benchmark these registered plugins (comma-separated) side by side: build, query, render.",
    )
    group.addoption(
        "--repbench-captures",
        default=None,
        metavar="PATH",
        help="Capture folder (or tiny_nerf .npz) to build on (default: the cached default capture).",
    )
    group.addoption(
        "--repbench-profile",
        default="quick",
        choices=PROFILE_CHOICES,
        help="Plugin parameter profile for the benchmarks (default: quick).",
    )
    group.addoption(
        "--repbench-query-points",
        type=int,
        default=DEFAULT_QUERY_POINTS,
        metavar="N",
        help=f"Points of the query benchmark, uniform in the capture bounds (default: {DEFAULT_QUERY_POINTS}).",
    )


def requested_plugins(config: pytest.Config) -> list[str] | None:
    """The plugin names of `--repbench-plugins`, in order, without repeats; None when not given."""
    text = config.getoption("--repbench-plugins", default=None)
    if text is None:
        return None
    names = list(dict.fromkeys(n.strip() for n in str(text).split(",") if n.strip()))
    if not names:
        raise pytest.UsageError("--repbench-plugins: name at least one plugin (e.g. point_cloud)")
    return names


def pytest_configure(config: pytest.Config) -> None:
    names = requested_plugins(config)
    if names is None:
        return  # inert: nothing imported, nothing collected
    if not config.pluginmanager.hasplugin("benchmark"):
        raise pytest.UsageError(
            "--repbench-plugins needs pytest-benchmark, which is not installed (or disabled with "
            "-p no:benchmark): pip install pytest-benchmark (or repbench[dev])"
        )
    if config.getoption("--repbench-query-points") < 1:
        raise pytest.UsageError("--repbench-query-points: must be at least 1")
    bench = importlib.import_module(BENCHMARKS_MODULE)
    config.stash[bench.SETUP] = bench.prepare(config, names)


# first, so that -k, -m and the other selections see the generated tests too
@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(
    session: pytest.Session, config: pytest.Config, items: list[pytest.Item]
) -> None:
    """Append the generated benchmarks (when asked for) to whatever else was collected."""
    if requested_plugins(config) is None:
        return
    bench = importlib.import_module(BENCHMARKS_MODULE)
    path = Path(str(bench.__file__))  # a module imported from a file always has one
    module = pytest.Module.from_parent(session, path=path, nodeid=BENCHMARKS_MODULE)
    # the module object as imported: importing it again by path would make a second copy
    module.obj = bench
    items.extend(item for item in module.collect() if isinstance(item, pytest.Item))
