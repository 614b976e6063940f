"""The benchmarks that `repbench.bench.pytest_plugin` generates for `--repbench-plugins a,b`.

Imported only when that option is given (torch and the plugins load here, not at pytest
start). Each test is parametrized by plugin name, and each sets the same group for like work
(`build`, `query`, `render`), so pytest-benchmark prints the plugins side by side and writes
JSON that `pytest-benchmark compare` reads.

Rounds: a step is timed with `benchmark.pedantic` after one warm-up call (imports, lazy
structures, allocator). Builds are timed in `BUILD_ROUNDS` rounds, or in one round when the
warm-up build took more than `ONE_ROUND_ABOVE_S` seconds (then `extra_info["rounds_note"]`
says so); queries and renders always in several rounds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from repbench.bench.harness.job import MeasureOptions
from repbench.bench.harness.measurements import geometry_metrics, psnr_summary
from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.core.registry import Registry, load_registry
from repbench.core.representation import HasSurface, Renderable, Representation

BUILD_ROUNDS = 3
ONE_ROUND_ABOVE_S = 3.0
QUERY_ROUNDS = 5
RENDER_ROUNDS = 3
# views of the render group: the first held-out views, the same for every plugin
RENDER_VIEWS = 3
QUERY_SEED = 0


@dataclass
class Setup:
    """What the benchmarks share: the registry, the capture, the options, and built maps.

    Attributes:
        registry: the loaded registry; every name in `plugins` is registered.
        plugins: the names of `--repbench-plugins`, in order.
        captures: the capture every build uses.
        captures_label: where it came from (a path, or "default capture").
        profile: the parameter profile.
        query_points: (N, 3) float64 points uniform in the capture bounds, metres.
        built: plugin name -> its map built by the build benchmark's warm-up (or on demand).
    """

    registry: Registry
    plugins: list[str]
    captures: CaptureSet
    captures_label: str
    profile: str
    query_points: NDArray[np.float64]
    built: dict[str, Representation[Any]] = field(default_factory=dict)


SETUP = pytest.StashKey[Setup]()


def prepare(config: pytest.Config, names: list[str]) -> Setup:
    """Load the registry and the capture; a name not registered or a bad capture is a usage error."""
    registry = load_registry()
    unknown = [n for n in names if n not in registry.representations]
    if unknown:
        errors = "".join(f"\n  {e.entry_point}: {e.error}" for e in registry.errors)
        raise pytest.UsageError(
            f"--repbench-plugins: unknown plugin {unknown[0]!r}; available: "
            f"{', '.join(registry.names())}" + (f"\nplugins that failed to load:{errors}" if errors else "")
        )
    path = config.getoption("--repbench-captures")
    try:
        captures, label = _load_captures(path)
    except InputError as exc:
        raise pytest.UsageError(f"--repbench-captures: {exc}") from exc
    n = int(config.getoption("--repbench-query-points"))
    lo, hi = np.asarray(captures.bounds[0], np.float64), np.asarray(captures.bounds[1], np.float64)
    points = np.random.default_rng(QUERY_SEED).uniform(lo, hi, size=(n, 3))
    profile = str(config.getoption("--repbench-profile"))
    return Setup(registry, names, captures, label, profile, points)


def _load_captures(path: str | None) -> tuple[CaptureSet, str]:
    """The capture at `path`, or the cached default capture when None."""
    if path is None:
        from repbench.datasets.cache import default_captures

        return default_captures(), "default capture"
    from repbench.datasets.formats import load_captures

    return load_captures(path), str(path)


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "plugin" in metafunc.fixturenames:
        metafunc.parametrize("plugin", metafunc.config.stash[SETUP].plugins)


@pytest.fixture(scope="session")
def bench_setup(request: pytest.FixtureRequest) -> Setup:
    return request.config.stash[SETUP]


def _new(bench_setup: Setup, plugin: str) -> Representation[Any]:
    cls = bench_setup.registry.get(plugin)
    return cls(cls.profile_params(bench_setup.profile))


def _built(bench_setup: Setup, plugin: str) -> Representation[Any]:
    """The plugin's map on the shared capture: the build benchmark's, or built now (untimed)."""
    if plugin not in bench_setup.built:
        rep = _new(bench_setup, plugin)
        rep.build(bench_setup.captures)
        bench_setup.built[plugin] = rep
    return bench_setup.built[plugin]


def _common_info(bench_setup: Setup) -> dict[str, Any]:
    return {
        "captures": bench_setup.captures_label,
        "views": bench_setup.captures.num_views,
        "profile": bench_setup.profile,
    }


def test_build(benchmark: Any, bench_setup: Setup, plugin: str) -> None:
    """`build` on the shared capture; extra_info: size, build_info and surface quality (with the
    point counts it was measured from, see `_quality`)."""
    benchmark.group = "build"
    t0 = time.perf_counter()
    warm = _new(bench_setup, plugin)
    warm.build(bench_setup.captures)
    warm_s = time.perf_counter() - t0
    bench_setup.built[plugin] = warm

    def build() -> Representation[Any]:
        rep = _new(bench_setup, plugin)
        rep.build(bench_setup.captures)
        return rep

    rounds = 1 if warm_s > ONE_ROUND_ABOVE_S else BUILD_ROUNDS
    rep = benchmark.pedantic(build, rounds=rounds, iterations=1, warmup_rounds=0)
    info = {
        **_common_info(bench_setup),
        "size_bytes": rep.size(),
        "warmup_s": warm_s,
        **_quality(rep, bench_setup),
    }
    if rounds == 1:
        info["rounds_note"] = f"one round: the warm-up build took {warm_s:.1f} s (> {ONE_ROUND_ABOVE_S:g} s)"
    benchmark.extra_info.update(info)


def _quality(rep: Representation[Any], bench_setup: Setup) -> dict[str, Any]:
    """Chamfer-L1 (m) and F-score of a `HasSurface` map against the capture's ground truth,
    from as many points as `repbench run` takes in the same profile (`MeasureOptions`'
    `surface_points` of the map, at most `gt_points` of the ground truth), so a map's Chamfer
    here is its Chamfer in the run; both counts go into extra_info beside it."""
    gt = bench_setup.captures.ground_truth
    if gt is None or not isinstance(rep, HasSurface):
        return {}
    options = MeasureOptions.for_profile(bench_setup.profile)
    scores = geometry_metrics(rep, gt, options)
    return {
        **{k: scores[k] for k in ("chamfer_l1", "fscore", "fscore_threshold", "geometry_reference")},
        "surface_points": options.surface_points,
        "gt_points": options.gt_points,
    }


def test_query(benchmark: Any, bench_setup: Setup, plugin: str) -> None:
    """`query` of the shared N points; extra_info: points per second, occupied fraction, IoU."""
    n = len(bench_setup.query_points)
    benchmark.group = f"query ({n} points)"
    rep = _built(bench_setup, plugin)
    occ = benchmark.pedantic(
        rep.query, args=(bench_setup.query_points,), rounds=QUERY_ROUNDS, warmup_rounds=1
    )
    occ = np.asarray(occ)
    info = {
        **_common_info(bench_setup),
        "points": n,
        "points_per_s": n / benchmark.stats.stats.median,
        "occupied_fraction": float((occ > 0.5).mean()),
        "size_bytes": rep.size(),
    }
    benchmark.extra_info.update(info | _iou(rep, bench_setup))


def _iou(rep: Representation[Any], bench_setup: Setup) -> dict[str, Any]:
    """Occupancy IoU (query > 0.5 against the ground-truth voxels), untimed."""
    gt = bench_setup.captures.ground_truth
    if gt is None:
        return {}
    from repbench.core.metrics import occupancy_iou

    pred = np.asarray(rep.query(gt.occupancy_centres())).reshape(gt.occupancy.shape) > 0.5
    return {"iou": occupancy_iou(pred, gt.occupancy)}


def test_render(benchmark: Any, bench_setup: Setup, plugin: str) -> None:
    """`render` of the first held-out views (the same for every plugin); extra_info: PSNR."""
    views = [int(i) for i in bench_setup.captures.test[:RENDER_VIEWS]] or [0]  # no held-out view: the first
    benchmark.group = f"render ({len(views)} views)"
    rep = _built(bench_setup, plugin)
    if not isinstance(rep, Renderable):
        pytest.skip(f"{plugin} does not render (no render method)")
    cameras = [bench_setup.captures.cameras[i] for i in views]

    def render_all() -> list[NDArray[np.float32]]:
        return [np.asarray(rep.render(c)[0], np.float32) for c in cameras]

    rgbs = benchmark.pedantic(render_all, rounds=RENDER_ROUNDS, warmup_rounds=1)
    pred = np.clip(np.stack(rgbs), 0, 1)
    target = np.stack([bench_setup.captures.target_rgb(i) for i in views])
    mask = np.stack([bench_setup.captures.mask[i] for i in views])
    summary = psnr_summary(pred, target, mask)
    benchmark.extra_info.update(
        {
            **_common_info(bench_setup),
            "render_views": views,
            "psnr": summary["psnr"],
            "size_bytes": rep.size(),
        }
    )
