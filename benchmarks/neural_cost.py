"""CPU seconds of a neural plugin's build and of the harness's evaluation of it, and its PSNR.

Builds one plugin at one profile (plus `--set` overrides) on the default 106-view capture
and times, as the harness does, the 1M-point occupancy query, the query of the ground
truth's occupancy centres, the renders of the test and extrapolation views and
`surface_points(100_000)`. Every stage reports wall and CPU seconds (this process, all
threads: on a shared machine the CPU seconds are what compares); PSNR is the mean over the
test views of per-view PSNR (dB), as in the run's row.

    python benchmarks/neural_cost.py tiny_nerf --profile quick
    python benchmarks/neural_cost.py tiny_nerf --profile quick --set precision=fp32
    python benchmarks/neural_cost.py gaussian_splats --profile smoke --json out.json
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np


def cpu_seconds() -> float:
    """User + system CPU seconds of this process, all its threads."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


@contextmanager
def stage(out: dict[str, Any], name: str) -> Iterator[None]:
    """Record the block's wall and CPU seconds as out[name + "_s"] and out[name + "_cpu_s"]."""
    w, c = time.perf_counter(), cpu_seconds()
    yield
    out[f"{name}_s"] = round(time.perf_counter() - w, 2)
    out[f"{name}_cpu_s"] = round(cpu_seconds() - c, 2)


def measure(plugin: str, profile: str, overrides: dict[str, str]) -> dict[str, Any]:
    """One build and the harness's evaluation of it; a flat dict of seconds and scores."""
    from repbench.core.metrics import mean_std, psnr_per_view
    from repbench.core.registry import load_registry
    from repbench.datasets.cache import default_captures

    captures = default_captures()
    train = captures.train_set()
    cls = load_registry().get(plugin)
    base = cls.profile_params(profile)
    typed = cls.Params.from_strings(overrides)  # parsed and bounds-checked as --set does
    params = base.replace(**{k: getattr(typed, k) for k in overrides})
    rep = cls(params)
    out: dict[str, Any] = {"plugin": plugin, "profile": profile, "set": overrides}
    with stage(out, "build"):
        rep.build(train)
    info = rep.build_info()
    out.update({k: info.get(k) for k in ("steps", "train_seconds", "bf16", "status") if k in info})
    rng = np.random.default_rng(0)
    lo, hi = captures.bounds
    with stage(out, "query_1m"):
        rep.query(rng.uniform(lo, hi, size=(1_000_000, 3)))
    gt = captures.ground_truth
    if gt is not None:
        with stage(out, "query_occupancy"):
            rep.query(gt.occupancy_centres())

    def render_views(views: np.ndarray) -> list[float]:
        preds = np.stack([rep.render(captures.cameras[int(i)])[0] for i in views])
        targets = np.stack([captures.target_rgb(int(i)) for i in views])
        return psnr_per_view(np.clip(preds, 0, 1), targets)

    with stage(out, "render_test"):
        out["psnr"] = round(mean_std(render_views(captures.test))["mean"], 3)
    if captures.extrapolation.size:
        with stage(out, "render_extrap"):
            out["psnr_extrap"] = round(mean_std(render_views(captures.extrapolation))["mean"], 3)
    with stage(out, "surface"):
        rep.surface_points(100_000)
    evals = [k for k in out if k.endswith("_cpu_s") and k != "build_cpu_s"]
    out["eval_cpu_s"] = round(sum(out[k] for k in evals), 2)
    out["total_cpu_s"] = round(out["build_cpu_s"] + out["eval_cpu_s"], 2)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("plugin")
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--set", action="append", default=[], metavar="PARAM=VALUE")
    ap.add_argument("--json", type=Path, help="append the result as one JSON line to this file")
    args = ap.parse_args(argv)
    overrides = dict(s.split("=", 1) for s in args.set)
    out = measure(args.plugin, args.profile, overrides)
    line = json.dumps(out)
    print(line)
    if args.json is not None:
        with args.json.open("a") as f:
            f.write(line + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
