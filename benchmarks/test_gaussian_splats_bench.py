"""gaussian_splats speed on the default 106-view 100x100 capture, and its rasterizer against
the per-pixel reference.

    .venv/bin/pytest benchmarks/test_gaussian_splats_bench.py --benchmark-columns=median,ops

Groups: `splats-raster-vs-reference` renders the same 300 Gaussians into a 24x24 view with the
sorted-pairs rasterizer and with the plain per-pixel loop (the claim is the ratio of medians);
`splats-train-step` is one forward + backward of a train view from the depth initialisation
(10 000 Gaussians, degree 3), with the (pixel, Gaussian) pair count in extra_info;
`splats-raster-backward` is the same step (projection, compositing, loss, backward) with the
analytic compositing backward and with autograd through the same forward;
`splats-query` is the density query of 1M points in the bounds. Held-out PSNR against
training time is `benchmarks/splat_training.py`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

from repbench.core.camera import Camera
from repbench.core.captures import CaptureSet
from repbench.plugins.gaussian_splats import gaussians as G
from repbench.plugins.gaussian_splats import raster
from repbench.plugins.gaussian_splats import train as T
from repbench.plugins.gaussian_splats.plugin import GaussianSplatsMap


@pytest.fixture(scope="module")
def small_case(default_captures: CaptureSet) -> tuple[raster.Projected, int, int]:
    torch.set_num_threads(1)  # the plugin's default: a second thread is slower on this shared CPU
    train = default_captures.train_set()
    g = G.init_from_depth(train, 300, 3, 0.5, 0)
    cam = train.cameras[0]
    small = Camera(cam.fx * 0.24, cam.fy * 0.24, 12.0, 12.0, 24, 24, cam.c2w)
    return raster.project(g, raster.View.of(small), 3), 24, 24


@pytest.mark.benchmark(group="splats-raster-vs-reference")
def test_raster_sorted_pairs(benchmark: Any, small_case: tuple[raster.Projected, int, int]) -> None:
    proj, w, h = small_case
    with torch.no_grad():
        out = benchmark(raster.rasterize, proj, w, h, torch.ones(3))
    ref = raster.rasterize_reference(proj, w, h, torch.ones(3))
    np.testing.assert_allclose(out.rgb.numpy(), ref[0], atol=2e-6)


@pytest.mark.benchmark(group="splats-raster-vs-reference")
def test_raster_per_pixel_reference(benchmark: Any, small_case: tuple[raster.Projected, int, int]) -> None:
    proj, w, h = small_case
    benchmark.extra_info["visible_gaussians"] = int((proj.radii > 0).sum())
    benchmark.pedantic(raster.rasterize_reference, args=(proj, w, h, torch.ones(3)), rounds=3, iterations=1)


@pytest.mark.benchmark(group="splats-train-step")
def test_train_step(benchmark: Any, default_captures: CaptureSet) -> None:
    torch.set_num_threads(1)
    train = default_captures.train_set()
    g = T.make_params(G.init_from_depth(train, 10000, 3, 0.1, 0))
    view = raster.View.of(train.cameras[0])
    target = torch.from_numpy(train.target_rgb(0))

    def step() -> None:
        out = raster.render(g, view, 3, torch.ones(3))
        T.photometric_loss(out.rgb, target, 0.2).backward()

    benchmark.pedantic(step, rounds=5, iterations=1, warmup_rounds=1)
    proj = raster.project(g.detached(), view, 3)
    benchmark.extra_info["candidate_pairs"] = int(raster._pairs(proj, 100, 100)[0].shape[0])
    benchmark.extra_info["gaussians"] = len(g)


@pytest.fixture(scope="module")
def depth_init_case(default_captures: CaptureSet) -> tuple[G.Gaussians, raster.View, torch.Tensor]:
    train = default_captures.train_set()
    g = T.make_params(G.init_from_depth(train, 10000, 3, 0.1, 0))
    return g, raster.View.of(train.cameras[0]), torch.from_numpy(train.target_rgb(0))


def _raster_step(fn: Any, case: tuple[G.Gaussians, raster.View, torch.Tensor]) -> None:
    g, view, target = case
    torch.set_num_threads(1)
    p = raster.project(g, view, 3)
    T.photometric_loss(fn(p, view.width, view.height, torch.ones(3)).rgb, target, 0.2).backward()


@pytest.mark.benchmark(group="splats-raster-backward")
def test_raster_analytic_backward(benchmark: Any, depth_init_case: Any) -> None:
    benchmark.pedantic(_raster_step, args=(raster.rasterize, depth_init_case), rounds=7, warmup_rounds=1)


@pytest.mark.benchmark(group="splats-raster-backward")
def test_raster_autograd_backward(benchmark: Any, depth_init_case: Any) -> None:
    benchmark.pedantic(
        _raster_step, args=(raster.rasterize_autograd, depth_init_case), rounds=7, warmup_rounds=1
    )


@pytest.mark.benchmark(group="splats-query")
def test_query_1m(benchmark: Any, default_captures: CaptureSet) -> None:
    rep = GaussianSplatsMap(GaussianSplatsMap.Params())
    rep.gaussians = G.init_from_depth(default_captures.train_set(), 10000, 0, 0.5, 0)
    lo, hi = default_captures.bounds
    pts = np.random.default_rng(0).uniform(lo, hi, (1_000_000, 3))
    occ = benchmark.pedantic(rep.query, args=(pts,), rounds=3, iterations=1)
    benchmark.extra_info["occupied_fraction"] = float((occ >= 0.5).mean())
