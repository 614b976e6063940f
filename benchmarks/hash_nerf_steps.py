"""hash_nerf's held-out PSNR at fixed steps, for one or more parameter sets (sample efficiency).

Steps, unlike seconds, do not depend on the machine's load: this is how the learning rate,
the batch and the early-stop threshold were chosen. Each argument is a JSON object of
HashNeRFParams overrides on the quick profile (`iterations` sets the schedule's length,
400 by default); the mean per-view PSNR of the 11 test views is taken at steps 100, 150,
200, 250, 300, 400, ... (evaluation CPU excluded from the CPU seconds printed beside it),
beside the same on 11 train views spread over the train list: their gap tells overfitting
(train going up, held out flat) from underfitting.

    .venv/bin/python benchmarks/hash_nerf_steps.py '{}' '{"lr": 0.01}' '{"rays_per_batch": 2048}'
    .venv/bin/python benchmarks/hash_nerf_steps.py '{"iterations": 3000}' '{"iterations": 3000, "finest_resolution": 256}'
"""

from __future__ import annotations

import json
import os
import sys
import time
from typing import Any

import numpy as np

MARKS = (100, 150, 200, 250, 300, 400, 600, 800, 1000, 1500, 2000, 2500, 3000, 3500, 4000)


def run(captures: Any, overrides: dict[str, Any]) -> list[tuple[int, float, float, float, float]]:
    """(step, CPU seconds, wall seconds, held-out PSNR dB, train-view PSNR dB) at each of MARKS
    the run reaches."""
    from repbench.core.metrics import psnr_per_view
    from repbench.plugins.hash_nerf.plugin import HashNeRFMap

    test = [int(i) for i in captures.test]
    train = [int(i) for i in np.asarray(captures.train)[:: max(1, len(captures.train) // 11)][:11]]

    def psnr(views: list[int]) -> float:
        preds = np.stack([rep.render(captures.cameras[i])[0] for i in views])
        return float(np.mean(psnr_per_view(preds, np.stack([captures.target_rgb(i) for i in views]))))

    iters = int(overrides.pop("iterations", 400))
    rep = HashNeRFMap(
        HashNeRFMap.profile_params("quick").replace(iterations=iters, log_every=25, **overrides)
    )
    out: list[tuple[int, float, float, float, float]] = []
    cpu0, eval_cpu = time.process_time(), [0.0]

    def callback(step: int, seconds: float, _: Any) -> bool:
        if step in MARKS:
            c = time.process_time()
            p, q = psnr(test), psnr(train)
            out.append((step, round(c - cpu0 - eval_cpu[0], 1), round(seconds, 1), round(p, 2), round(q, 2)))
            eval_cpu[0] += time.process_time() - c
        return False

    rep.build(captures, callback=callback)
    return out


def main(argv: list[str]) -> int:
    from repbench.datasets.cache import default_captures

    captures = default_captures()
    for arg in argv or ["{}"]:
        points = run(captures, json.loads(arg))
        print(arg, "(step, cpu_s, wall_s, psnr, train_psnr):", points, "load", os.getloadavg()[0], flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
