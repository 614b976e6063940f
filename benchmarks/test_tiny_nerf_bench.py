"""tiny_nerf speed on the default 106-view 100x100 capture: training steps per mode, query
of 1M points and a full render.

    .venv/bin/pytest benchmarks/test_tiny_nerf_bench.py --benchmark-columns=median,ops

The two trainers' steps do different work (reference: one whole image, H*W rays at 64
samples near..far, fp32; fast: `rays_per_batch` rays at `samples_per_ray` samples inside
the hull, bf16 where supported), so each mode has its own group and a ratio of their
medians would mean nothing. A timed call is the trainer's setup plus a few steps;
extra_info holds the step time on the trainer's own clock (`step_s`, setup excluded), the
setup time, rays and samples per step, and `rays_per_s` / `samples_per_s`. Which trainer
learns faster is measured like for like, as held-out PSNR against training time, by
`benchmarks/nerf_training.py`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from neural_bench import time_query_1m, time_render

from repbench.core.captures import CaptureSet
from repbench.plugins.tiny_nerf.plugin import TinyNeRFMap

STEPS = 4  # training steps per timed call; the first also pays the trainer's setup


def _stepper(captures: CaptureSet, mode: str, steps: int = 1) -> tuple[TinyNeRFMap, Any]:
    """A model built with one step, and a function running `steps` more training steps.

    The function returns the trainer's `History`; with `log_every=1` its `seconds` are the
    cumulative training time after each step (the first step includes the setup).
    """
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
        iterations=steps,
        rays_per_batch=params.rays_per_batch,
        samples_per_ray=params.samples_per_ray,
        bf16=rep.bf16,
        progress=False,
        log_every=1,
        chunk_points=params.chunk_points if mode == "fast" else 1 << 62,
    )
    model, scene = rep.model, rep.scene
    return rep, lambda: T.train(model, train, scene, cfg)


@pytest.mark.parametrize("mode", ["fast", "reference"])
def test_train_step(benchmark: Any, default_captures: CaptureSet, mode: str) -> None:
    benchmark.group = f"tiny_nerf-train-{mode}"
    # a timed call is the trainer's per-run setup plus STEPS steps; the setup (rays, hull
    # intervals) runs lazily inside the first step and can dominate, so the per-step time is
    # read from the trainer's own per-step clock over steps 2..STEPS
    rep, run = _stepper(default_captures, mode, STEPS)
    step_s: list[float] = []
    first_s: list[float] = []

    def timed() -> None:
        seconds = run().seconds  # cumulative training time after each step
        first_s.append(seconds[0])
        step_s.append((seconds[-1] - seconds[0]) / (STEPS - 1))

    benchmark.pedantic(timed, rounds=3, iterations=1)
    h, w = default_captures.image_size
    rays = h * w if mode == "reference" else rep.params.rays_per_batch
    step = float(np.median(step_s))
    benchmark.extra_info.update(
        mode=mode,
        steps_per_call=STEPS,
        step_s=step,
        setup_s=float(np.median(first_s)) - step,
        rays_per_step=rays,
        samples_per_ray=rep.params.samples_per_ray,
        bf16=rep.bf16,
        rays_per_s=rays / step,
        samples_per_s=rays * rep.params.samples_per_ray / step,
    )


@pytest.fixture(scope="module")
def fast_model(default_captures: CaptureSet) -> TinyNeRFMap:
    return _stepper(default_captures, "fast")[0]


@pytest.mark.benchmark(group="tiny_nerf-query-1M")
def test_query_1m(benchmark: Any, fast_model: TinyNeRFMap, default_captures: CaptureSet) -> None:
    time_query_1m(benchmark, fast_model, default_captures)


@pytest.mark.benchmark(group="tiny_nerf-render")
def test_render(benchmark: Any, fast_model: TinyNeRFMap, default_captures: CaptureSet) -> None:
    time_render(benchmark, fast_model, default_captures)
