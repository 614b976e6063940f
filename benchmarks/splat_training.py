"""Held-out PSNR against training seconds: gaussian_splats, with tiny_nerf as the baseline.

Trains `gaussian_splats` (and, unless `--nerf-seconds 0`, tiny_nerf's fast mode) on the
default 106-view 100x100 capture and writes `splat_training.json` to `--out`: each run's
curve (training wall seconds, training CPU seconds of this process with the evaluations'
excluded, step, mean of per-view test PSNR over the 11 test views, load), the wall and CPU
seconds to 26 and 30 dB, the PSNR reached by 15, 60 and 180 s (wall and CPU), the CPU model
and torch's threads. Training time excludes the evaluations (the callback's time is not
counted by either trainer). With one torch thread the CPU seconds are what a quiet machine's
wall clock would show; on the shared machine quote both.

    .venv/bin/python benchmarks/splat_training.py --seconds 180 --nerf-seconds 0
    .venv/bin/python benchmarks/splat_training.py --cpu-seconds 180 --eval-every 10 --nerf-seconds 0
    .venv/bin/python benchmarks/splat_training.py --seconds 120 --nerf-seconds 0 --set iterations=1000

gaussian_splats runs its quick profile with `FAST` applied (then `--set field=value`
overrides): the 3DGS schedule (densify from 500 to 15 000 of 30 000 steps, every 100,
gradient threshold 2e-4, opacity reset every 3000) scaled to a 2000-step run, with

- 20 000 Gaussians from the depth points at the start instead of 10 000: on 100x100 views
  the depth initialisation already covers the object, and each refine round's growth only
  reaches the budget after about 60 steps; measured 26.4 dB at 8.5 CPU s against 25.8 dB
  (1000-step schedule, budget 20 000 against 30 000);
- no opacity reset: a reset on this capture drops the held-out PSNR to 15 dB and takes
  about 100 steps (15 CPU s) to come back (27.2 dB at 105 steps, 15.3 at 200, 27.7 at 300),
  a loss a time-bounded run does not earn back; the depth initialisation leaves few floaters
  for it to remove. The densification window (1/60 to 1/2 of the run), its period (1/300)
  and threshold are the scaled paper values.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

TARGET_DB = 26.0
#: the held-out PSNR targets whose wall and CPU seconds are reported
TARGETS_DB = (26.0, 30.0)
#: training seconds at which the PSNR reached is reported
MARKS_S = (15.0, 60.0, 180.0)
#: gaussian_splats' settings here (on its quick profile; see the module doc)
FAST = {"iterations": "2000", "init_points": "20000", "opacity_reset": "false"}


def cpu_model() -> str:
    """The CPU model name (lscpu, else the platform's processor string)."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            if line.startswith("Model name"):
                return line.split(":", 1)[1].strip()
    except (OSError, subprocess.CalledProcessError):
        pass
    return platform.processor() or "unknown"


def evaluate(rep: Any, captures: Any, views: list[int]) -> float:
    """Mean of per-view PSNR (dB, data range 1) of `rep`'s renders over `views`."""
    from repbench.core.metrics import mean_std, psnr_per_view

    preds = np.stack([rep.render(captures.cameras[i])[0] for i in views])
    targets = np.stack([captures.target_rgb(i) for i in views])
    return float(mean_std(psnr_per_view(preds, targets))["mean"])


def time_to(curve: list[dict[str, float]], target: float, key: str = "seconds") -> float | None:
    """First training time (`key`: wall "seconds" or "cpu_seconds") at which the curve reaches
    `target` dB (None if never)."""
    return next((c[key] for c in curve if c["psnr"] >= target), None)


def psnr_by(curve: list[dict[str, float]], mark: float, key: str = "seconds") -> float | None:
    """The PSNR of the last curve point at or before `mark` training seconds (None if the
    run had not been evaluated by then, or stopped before it)."""
    if not curve or curve[-1][key] < mark * 0.98:
        return None
    return next((c["psnr"] for c in reversed(curve) if c[key] <= mark), None)


def run_splats(
    captures: Any, seconds: float, eval_every: float, overrides: dict[str, str], cpu_seconds: float = 0.0
) -> dict[str, Any]:
    """Train gaussian_splats for `seconds` of training wall time, or, when `cpu_seconds` > 0,
    until its training CPU seconds reach that (evaluations, every `eval_every` seconds of the
    same clock, excluded)."""
    from repbench.plugins.gaussian_splats.plugin import GaussianSplatsMap

    settings = FAST | overrides
    given = GaussianSplatsMap.Params.from_strings(settings)
    # --seconds is the budget here (the profiles have none; an explicit time_budget is lifted)
    quick = GaussianSplatsMap.profile_params("quick").replace(time_budget=0.0, log_every=5)
    params = quick.replace(**{k: getattr(given, k) for k in settings})
    rep = GaussianSplatsMap(params)
    test = [int(i) for i in captures.test]
    curve: list[dict[str, float]] = []
    state = {"next": 0.0, "eval_cpu": 0.0}
    cpu0 = time.process_time()

    def point(step: int, train_s: float, p: float, n: int) -> dict[str, float]:
        cpu = time.process_time() - cpu0 - state["eval_cpu"]
        return {
            "seconds": train_s,
            "cpu_seconds": cpu,
            "step": step,
            "psnr": p,
            "gaussians": n,
            "load1": os.getloadavg()[0],
        }

    clock = "cpu_seconds" if cpu_seconds > 0 else "seconds"

    def callback(step: int, train_s: float, g: Any) -> bool:
        now = {"seconds": train_s, "cpu_seconds": time.process_time() - cpu0 - state["eval_cpu"]}
        if now[clock] >= state["next"]:
            c0 = time.process_time()
            rep.gaussians = g  # the trainer's live Gaussians (a detached copy)
            p = evaluate(rep, captures, test)
            state["eval_cpu"] += time.process_time() - c0
            curve.append(point(step, train_s, p, len(g)))
            print(
                f"[splats] {train_s:7.1f} s  cpu {curve[-1]['cpu_seconds']:7.1f} s  step {step:6d}  "
                f"n {len(g):6d}  test PSNR {p:6.2f} dB  load {curve[-1]['load1']:.1f}",
                file=sys.stderr,
                flush=True,
            )
            state["next"] = now[clock] + eval_every
        return cpu_seconds > 0 and now["cpu_seconds"] >= cpu_seconds

    t0 = time.perf_counter()
    rep.build(captures, callback=callback, max_seconds=None if cpu_seconds > 0 else seconds)
    wall = time.perf_counter() - t0
    h = rep.history
    last = point(h.step[-1], h.seconds[-1], 0.0, len(rep.gaussians or []))
    last["psnr"] = final = evaluate(rep, captures, test)
    curve.append(last)
    out: dict[str, Any] = {
        "plugin": "gaussian_splats",
        "settings": settings,
        "params": params.to_dict(),
        "curve": curve,
        "final_test_psnr": final,
        "status": rep.build_info()["status"],
        "train_seconds": h.seconds[-1],
        "train_cpu_seconds": last["cpu_seconds"],
        "wall_seconds": wall,
        "size_bytes": rep.size(),
        "time_to_26db": time_to(curve, TARGET_DB),
    }
    for db in TARGETS_DB:
        out[f"wall_to_{db:.0f}db_s"] = time_to(curve, db)
        out[f"cpu_to_{db:.0f}db_s"] = time_to(curve, db, "cpu_seconds")
    for m in MARKS_S:
        out[f"psnr_by_{m:.0f}s_wall"] = psnr_by(curve, m)
        out[f"psnr_by_{m:.0f}s_cpu"] = psnr_by(curve, m, "cpu_seconds")
    return out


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
    ap.add_argument("--seconds", type=float, default=180.0, help="gaussian_splats training-time budget")
    ap.add_argument(
        "--cpu-seconds",
        type=float,
        default=0.0,
        help="gaussian_splats: stop at this many training CPU seconds instead (the quiet-machine "
        "clock on a shared one; evaluations every --eval-every CPU seconds)",
    )
    ap.add_argument("--nerf-seconds", type=float, default=600.0, help="tiny_nerf budget (0 skips it)")
    ap.add_argument("--eval-every", type=float, default=5.0, help="training seconds between evaluations")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args = ap.parse_args(argv)
    from repbench.datasets.cache import default_captures

    overrides = dict(s.split("=", 1) for s in args.set)
    captures = default_captures()
    load = {"before": subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()}
    runs = [run_splats(captures, args.seconds, args.eval_every, overrides, args.cpu_seconds)]
    if args.nerf_seconds > 0:
        runs.append(run_nerf(captures, args.nerf_seconds, args.eval_every))
    load["after"] = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    t_gs, t_nerf = runs[0]["time_to_26db"], runs[-1]["time_to_26db"] if len(runs) > 1 else None
    import torch

    result = {
        "capture": "pybullet:r2d2.urdf (default CaptureOptions), 11 test views",
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "load": load,
        "runs": runs,
        "ratio_time_to_26db_splats_over_nerf": (t_gs / t_nerf) if t_gs and t_nerf else None,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "splat_training.json").write_text(json.dumps(result, indent=1))
    summary = {k: result[k] for k in ("load", "ratio_time_to_26db_splats_over_nerf")}
    for r in runs:
        keys = [k for k in r if k.startswith(("wall_to", "cpu_to", "psnr_by", "train_"))]
        summary[r["plugin"]] = {k: r[k] for k in ["time_to_26db", *keys]} | {"final": r["curve"][-1]}
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
