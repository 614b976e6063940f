"""The NeRF benchmarks' shared timings (tiny_nerf, hash_nerf): 1M-point query and one render."""

from __future__ import annotations

from typing import Any

import numpy as np

from repbench.core.captures import CaptureSet
from repbench.core.representation import Representation


def time_query_1m(benchmark: Any, rep: Representation[Any], captures: CaptureSet) -> None:
    """Time `rep.query` on 1M uniform points of the capture's bounds (3 rounds)."""
    lo, hi = captures.bounds
    n = 1_000_000
    pts = np.random.default_rng(0).uniform(lo, hi, size=(n, 3))
    occ = benchmark.pedantic(rep.query, args=(pts,), rounds=3, iterations=1)
    assert occ.shape == (n,)
    benchmark.extra_info.update(points=n, points_per_s=n / benchmark.stats.stats.median)


def time_render(benchmark: Any, rep: Representation[Any], captures: CaptureSet) -> None:
    """Time `rep.render` of the first test camera (3 rounds)."""
    cam = captures.cameras[int(captures.test[0])]
    rgb, _ = benchmark.pedantic(rep.render, args=(cam,), rounds=3, iterations=1)
    assert rgb.shape == (cam.height, cam.width, 3)
    pixels = cam.width * cam.height
    benchmark.extra_info.update(pixels=pixels, pixels_per_s=pixels / benchmark.stats.stats.median)
