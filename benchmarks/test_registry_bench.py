"""Build and query benchmarks for every registered plugin, third-party ones included.

Each plugin gets a build benchmark (one round: builds take seconds to minutes) and a query
benchmark (1M points uniform in the bounds, several rounds), on the default R2D2 capture.
Size, build parameters and quality (PSNR/SSIM on the held-out views, Chamfer-L1, F-score,
IoU) go into `benchmark.extra_info`, so saved runs can be compared between commits. Each
group holds the same work for every plugin (the build from the same capture; the query of
the same 1M points, its rate in `query_rate`), so the ratios compare plugins like for like::

    pytest benchmarks/test_registry_bench.py --benchmark-autosave
    pytest benchmarks/test_registry_bench.py --benchmark-compare      # against the last save
    pytest benchmarks/test_registry_bench.py --bench-profile smoke -k point_cloud
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from repbench.bench.harness.job import MeasureOptions
from repbench.bench.harness.measurements import geometry_metrics, image_metrics
from repbench.core.captures import CaptureSet
from repbench.core.registry import load_registry
from repbench.core.representation import HasSurface, Renderable, Representation

_REGISTRY = load_registry()
_NAMES = _REGISTRY.names() or [pytest.param("none", marks=pytest.mark.skip(reason="no plugins registered"))]
QUERY_POINTS = 1_000_000

# built representations, shared by the build and the query benchmark of a plugin
_BUILT: dict[tuple[str, str], Representation] = {}


def _build(name: str, captures: CaptureSet, profile: str) -> Representation:
    cls = _REGISTRY.get(name)
    rep = cls(cls.profile_params(profile))
    rep.build(captures.train_set())
    return rep


def _built(name: str, captures: CaptureSet, profile: str) -> Representation:
    key = (name, profile)
    if key not in _BUILT:
        _BUILT[key] = _build(name, captures, profile)
    return _BUILT[key]


def _finite(v: Any) -> Any:
    # pytest-benchmark writes strict JSON: no inf/NaN
    return v if not isinstance(v, float) or math.isfinite(v) else None


def _quality(rep: Representation, captures: CaptureSet, tmp: Path) -> dict[str, Any]:
    opts = MeasureOptions(saved_renders=0)
    out: dict[str, Any] = {"size_bytes": int(rep.size())}
    if isinstance(rep, Renderable) and captures.test.size:
        m = image_metrics(rep, captures, tmp, rep.name, opts)
        out.update({k: m[k] for k in ("psnr", "psnr_object", "ssim", "collapsed")})
    gt = captures.ground_truth
    if gt is not None:
        occ = rep.query(gt.occupancy_centres()).reshape(gt.occupancy.shape) >= 0.5
        from repbench.core.metrics import occupancy_iou

        out["iou"] = occupancy_iou(occ, gt.occupancy)
        if isinstance(rep, HasSurface):
            g = geometry_metrics(rep, gt, opts)
            out.update({k: g[k] for k in ("chamfer_l1", "fscore", "precision", "recall")})
            out.update(surface_points=opts.surface_points, gt_points=opts.gt_points)  # the run's counts
    return {k: _finite(v) for k, v in out.items()}


@pytest.mark.parametrize("name", _NAMES)
def test_build(
    benchmark: Any, name: str, default_captures: CaptureSet, bench_profile: str, tmp_path: Path
) -> None:
    benchmark.group = "build"
    cls = _REGISTRY.get(name)
    benchmark.extra_info.update(
        plugin=name, profile=bench_profile, params=cls.profile_params(bench_profile).to_dict()
    )
    rep = benchmark.pedantic(_build, args=(name, default_captures, bench_profile), rounds=1, iterations=1)
    _BUILT[(name, bench_profile)] = rep
    benchmark.extra_info.update(_quality(rep, default_captures, tmp_path))


@pytest.mark.parametrize("name", _NAMES)
def test_query(benchmark: Any, name: str, default_captures: CaptureSet, bench_profile: str) -> None:
    benchmark.group = "query 1M points"
    rep = _built(name, default_captures, bench_profile)
    lo, hi = default_captures.bounds
    pts = np.random.default_rng(0).uniform(lo, hi, size=(QUERY_POINTS, 3))
    occ = benchmark.pedantic(rep.query, args=(pts,), rounds=3, iterations=1, warmup_rounds=1)
    assert occ.shape == (QUERY_POINTS,)
    median = benchmark.stats.stats.median if benchmark.stats else None
    benchmark.extra_info.update(
        plugin=name,
        profile=bench_profile,
        size_bytes=int(rep.size()),
        query_points=QUERY_POINTS,
        query_rate=_finite(QUERY_POINTS / median) if median else None,
    )
