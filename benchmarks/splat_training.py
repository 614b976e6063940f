"""Held-out PSNR against training seconds: gaussian_splats, with tiny_nerf as the baseline.

Trains `gaussian_splats` (and, unless `--nerf-seconds 0`, tiny_nerf's fast mode) on the
default 106-view 100x100 capture and writes `splat_training.json` to `--out`: each run's
curve (training seconds, step, mean of per-view test PSNR over the 11 test views), its time
to 26 dB and the ratio of the two times. Training time excludes the evaluations (the callback's
time is not counted by either trainer). `uptime` is recorded: the machine is shared.

    .venv/bin/python benchmarks/splat_training.py --seconds 300 --nerf-seconds 600
    .venv/bin/python benchmarks/splat_training.py --seconds 120 --nerf-seconds 0 --set iterations=2000

`--set field=value` overrides a gaussian_splats parameter.

Measured 2026-12-14 07:02-07:17 UTC on the shared 2-core AMD EPYC (no GPU), load average
8-13 throughout (other processes sharing the two cores), `--seconds 300 --nerf-seconds 300 --eval-every 30`:
gaussian_splats (quick profile, 1000-step schedule, one thread) 23.37 dB at 114 s (step 50),
26.24 dB at 238 s (step 100), 26.70 dB at 302 s (step 127, 30 000 Gaussians, 7.44 MB);
tiny_nerf (fast mode, paper profile) 24.01 dB at 300 s (step 406), not yet at 26 dB, so the
ratio of times to 26 dB is below 238 / 300 = 0.79 and not measured more closely.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

TARGET_DB = 26.0


def evaluate(rep: Any, captures: Any, views: list[int]) -> float:
    """Mean of per-view PSNR (dB, data range 1) of `rep`'s renders over `views`."""
    from repbench.core.metrics import mean_std, psnr_per_view

    preds = np.stack([rep.render(captures.cameras[i])[0] for i in views])
    targets = np.stack([captures.target_rgb(i) for i in views])
    return float(mean_std(psnr_per_view(preds, targets))["mean"])


def time_to(curve: list[dict[str, float]], target: float) -> float | None:
    """First training time at which the curve reaches `target` dB (None if never)."""
    return next((c["seconds"] for c in curve if c["psnr"] >= target), None)


def run_splats(captures: Any, seconds: float, eval_every: float, overrides: dict[str, str]) -> dict[str, Any]:
    from repbench.plugins.gaussian_splats.plugin import GaussianSplatsMap

    given = GaussianSplatsMap.Params.from_strings(overrides)
    # --seconds is the budget here (the profiles have none; an explicit time_budget is lifted)
    quick = GaussianSplatsMap.profile_params("quick").replace(time_budget=0.0)
    params = quick.replace(**{k: getattr(given, k) for k in overrides})
    rep = GaussianSplatsMap(params)
    test = [int(i) for i in captures.test]
    curve: list[dict[str, float]] = []
    next_eval = [0.0]

    def callback(step: int, train_s: float, g: Any) -> bool:
        if train_s >= next_eval[0]:
            rep.gaussians = g  # the trainer's live Gaussians (a detached copy)
            p = evaluate(rep, captures, test)
            curve.append({"seconds": train_s, "step": step, "psnr": p, "gaussians": len(g)})
            print(
                f"[splats] {train_s:7.1f} s  step {step:6d}  n {len(g):6d}  test PSNR {p:6.2f} dB",
                file=sys.stderr,
            )
            next_eval[0] = train_s + eval_every
        return False

    t0 = time.perf_counter()
    rep.build(captures, callback=callback, max_seconds=seconds)
    wall = time.perf_counter() - t0
    h = rep.history
    final = evaluate(rep, captures, test)
    curve.append(
        {"seconds": h.seconds[-1], "step": h.step[-1], "psnr": final, "gaussians": len(rep.gaussians or [])}
    )
    return {
        "plugin": "gaussian_splats",
        "params": params.to_dict(),
        "curve": curve,
        "final_test_psnr": final,
        "status": rep.build_info()["status"],
        "train_seconds": h.seconds[-1],
        "wall_seconds": wall,
        "size_bytes": rep.size(),
        "time_to_26db": time_to(curve, TARGET_DB),
    }


def run_nerf(captures: Any, seconds: float, eval_every: float) -> dict[str, Any]:
    from repbench.plugins.tiny_nerf.plugin import TinyNeRFMap

    params = TinyNeRFMap.profile_params("paper")
    rep = TinyNeRFMap(params)
    test = [int(i) for i in captures.test]
    curve: list[dict[str, float]] = []
    next_eval = [0.0]

    def callback(step: int, train_s: float, model: Any) -> bool:
        if train_s >= next_eval[0]:
            rep.model = model
            p = evaluate(rep, captures, test)
            curve.append({"seconds": train_s, "step": step, "psnr": p})
            print(f"[tiny_nerf] {train_s:7.1f} s  step {step:6d}  test PSNR {p:6.2f} dB", file=sys.stderr)
            next_eval[0] = train_s + eval_every
        return bool(curve) and curve[-1]["psnr"] >= TARGET_DB  # stop once it is there

    rep.build(captures, callback=callback, max_seconds=seconds)
    h = rep.history
    curve.append({"seconds": h.seconds[-1], "step": h.step[-1], "psnr": evaluate(rep, captures, test)})
    return {
        "plugin": "tiny_nerf",
        "params": params.to_dict(),
        "curve": curve,
        "time_to_26db": time_to(curve, TARGET_DB),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=300.0, help="gaussian_splats training-time budget")
    ap.add_argument("--nerf-seconds", type=float, default=600.0, help="tiny_nerf budget (0 skips it)")
    ap.add_argument("--eval-every", type=float, default=20.0, help="training seconds between evaluations")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args = ap.parse_args(argv)
    from repbench.datasets.cache import default_captures

    overrides = dict(s.split("=", 1) for s in args.set)
    captures = default_captures()
    load = {"before": subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()}
    runs = [run_splats(captures, args.seconds, args.eval_every, overrides)]
    if args.nerf_seconds > 0:
        runs.append(run_nerf(captures, args.nerf_seconds, args.eval_every))
    load["after"] = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    t_gs, t_nerf = runs[0]["time_to_26db"], runs[-1]["time_to_26db"] if len(runs) > 1 else None
    result = {
        "capture": "pybullet:r2d2.urdf (default CaptureOptions), 11 test views",
        "cpu_count": os.cpu_count(),
        "load": load,
        "runs": runs,
        "ratio_time_to_26db_splats_over_nerf": (t_gs / t_nerf) if t_gs and t_nerf else None,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "splat_training.json").write_text(json.dumps(result, indent=1))
    summary = {k: result[k] for k in ("load", "ratio_time_to_26db_splats_over_nerf")}
    summary |= {r["plugin"]: {"time_to_26db": r["time_to_26db"], "final": r["curve"][-1]} for r in runs}
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
