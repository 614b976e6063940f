"""tiny_nerf speed on the default 106-view 100x100 capture: one training step per mode,
query of 1M points and a full render. Compare the groups' medians in the same run:

    .venv/bin/pytest benchmarks/test_tiny_nerf_bench.py --benchmark-group-by=group
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from repbench.core.captures import CaptureSet
from repbench.plugins.tiny_nerf.plugin import TinyNeRFMap


def _stepper(captures: CaptureSet, mode: str) -> tuple[TinyNeRFMap, Any]:
    """A model built with one step, and a function running one more training step."""
    from repbench.plugins.tiny_nerf import train as T

    base = TinyNeRFMap.profile_params("paper")
    params = base.replace(
        mode=mode,
        iterations=1,
        **({"samples_per_ray": 64, "precision": "fp32", "threads": 0} if mode == "reference" else {}),
    )
    rep = TinyNeRFMap(params)
    rep.build(captures)
    assert rep.model is not None and rep.scene is not None
    train = captures.train_set()
    cfg = T.TrainConfig(
        mode=mode,
        lr=params.lr,
        seed=0,
        iterations=1,
        rays_per_batch=params.rays_per_batch,
        samples_per_ray=params.samples_per_ray,
        bf16=rep.bf16,
        progress=False,
        chunk_points=params.chunk_points if mode == "fast" else 1 << 62,
    )
    model, scene = rep.model, rep.scene
    return rep, lambda: T.train(model, train, scene, cfg)


@pytest.mark.benchmark(group="tiny_nerf-train-step")
@pytest.mark.parametrize("mode", ["fast", "reference"])
def test_train_step(benchmark: Any, default_captures: CaptureSet, mode: str) -> None:
    # each call includes the trainer's per-run setup (rays, hull intervals): a few steps' worth
    _, step = _stepper(default_captures, mode)
    benchmark.pedantic(step, rounds=3, iterations=1)


@pytest.fixture(scope="module")
def fast_model(default_captures: CaptureSet) -> TinyNeRFMap:
    return _stepper(default_captures, "fast")[0]


@pytest.mark.benchmark(group="tiny_nerf-query")
def test_query_1m(benchmark: Any, fast_model: TinyNeRFMap, default_captures: CaptureSet) -> None:
    lo, hi = default_captures.bounds
    pts = np.random.default_rng(0).uniform(lo, hi, size=(1_000_000, 3))
    occ = benchmark.pedantic(fast_model.query, args=(pts,), rounds=3, iterations=1)
    assert occ.shape == (1_000_000,)


@pytest.mark.benchmark(group="tiny_nerf-render")
def test_render(benchmark: Any, fast_model: TinyNeRFMap, default_captures: CaptureSet) -> None:
    cam = default_captures.cameras[int(default_captures.test[0])]
    rgb, _ = benchmark.pedantic(fast_model.render, args=(cam,), rounds=3, iterations=1)
    assert rgb.shape == (cam.height, cam.width, 3)
