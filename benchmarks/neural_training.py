"""Held-out PSNR against training seconds: hash_nerf and gaussian_splats beside tiny_nerf
(the baseline), in one run.

Trains each plugin on the default 106-view 100x100 capture (`datasets.cache`) for a
training-time budget, evaluating the mean per-view PSNR (`core.metrics.psnr_per_view`,
nerfstudio's convention) on held-out views every `--eval-every` seconds of training
(evaluation time excluded; the last point is on all 11 test views). Each point records the
training wall seconds, the process CPU seconds spent training (evaluation CPU excluded: on
the shared 2-core machine, with one torch thread, this is what a quiet machine's wall clock
would be) and the load. Writes `neural_training.json` and `neural_training.png` to `--out`
and prints, per plugin, the wall and CPU seconds to 26 and 30 dB and each one's ratio of
wall seconds to 26 dB over tiny_nerf's.

    # the three in one run: 18 minutes of training plus about 6 of evaluations (quiet machine)
    .venv/bin/python benchmarks/neural_training.py --hash-seconds 300 --splat-seconds 300 --tiny-seconds 600
    .venv/bin/python benchmarks/neural_training.py --hash-seconds 60 --splat-seconds 0 --tiny-seconds 0 --set levels=8

`--set field=value` overrides a hash_nerf parameter (to measure one lever at a time);
`--splat-set` a gaussian_splats one. tiny_nerf and hash_nerf run their quick profile,
gaussian_splats its quick profile without its 120 s cap (the budget here is the cap).
(A separate script from nerf_training.py, which compares tiny_nerf's own two trainers.)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np


def evaluate(rep: Any, captures: Any, views: list[int]) -> float:
    """Mean per-view PSNR (dB) of `rep`'s renders over `views`."""
    from repbench.core.metrics import mean_std, psnr_per_view

    preds = np.stack([rep.render(captures.cameras[i])[0] for i in views])
    targets = np.stack([captures.target_rgb(i) for i in views])
    return float(mean_std(psnr_per_view(preds, targets))["mean"])


def make(plugin: str, iterations: int, overrides: dict[str, str]) -> Any:
    """The plugin with its quick-profile params, `iterations` steps and `overrides` applied."""
    from repbench.plugins.gaussian_splats.plugin import GaussianSplatsMap
    from repbench.plugins.hash_nerf.plugin import HashNeRFMap
    from repbench.plugins.tiny_nerf.plugin import TinyNeRFMap

    classes: dict[str, Any] = {
        "hash_nerf": HashNeRFMap,
        "tiny_nerf": TinyNeRFMap,
        "gaussian_splats": GaussianSplatsMap,
    }
    cls = classes[plugin]
    given = cls.Params.from_strings(overrides)
    params = cls.profile_params("quick").replace(iterations=iterations)
    if plugin == "gaussian_splats":  # the seconds budget is this script's; log often
        params = params.replace(time_budget=0.0, log_every=5)
    return cls(params.replace(**{k: getattr(given, k) for k in overrides}))


def run(
    plugin: str, captures: Any, seconds: float, args: argparse.Namespace, overrides: dict[str, str]
) -> dict[str, Any]:
    """Train `plugin` for `seconds` of training time; the PSNR-vs-seconds curve and the final scores."""
    test = [int(i) for i in captures.test]
    views = test[: args.eval_views]
    iters = {
        "hash_nerf": args.iterations,
        "tiny_nerf": args.tiny_iterations,
        "gaussian_splats": args.splat_iterations,
    }
    rep = make(plugin, iters[plugin], overrides)
    curve: list[dict[str, float]] = []
    state = {"next": 0.0, "eval_cpu": 0.0, "eval_s": 0.0}
    cpu0 = time.process_time()

    def point(step: int, train_s: float, p: float) -> dict[str, float]:
        cpu = time.process_time() - cpu0 - state["eval_cpu"]
        return {"seconds": train_s, "cpu_seconds": cpu, "step": step, "psnr": p, "load1": os.getloadavg()[0]}

    def callback(step: int, train_s: float, model: Any) -> bool:
        if train_s >= state["next"]:
            t0, c0 = time.perf_counter(), time.process_time()
            if plugin == "gaussian_splats":
                rep.gaussians = model  # the trainer's live Gaussians (a detached copy)
            p = evaluate(rep, captures, views)
            state["eval_s"] += time.perf_counter() - t0
            curve.append(point(step, train_s, p))
            state["eval_cpu"] += time.process_time() - c0
            print(
                f"[{plugin}] {train_s:7.1f} s  cpu {curve[-1]['cpu_seconds']:7.1f} s  step {step:6d}  "
                f"PSNR {p:6.2f} dB  load {curve[-1]['load1']:.1f}",
                file=sys.stderr,
                flush=True,
            )
            state["next"] = train_s + args.eval_every
        return False

    t0 = time.perf_counter()
    rep.build(captures, callback=callback, max_seconds=seconds)
    wall = time.perf_counter() - t0
    info = rep.build_info()
    final_point = point(info["steps"], info["train_seconds"], 0.0)
    final_point["psnr"] = evaluate(rep, captures, test)
    curve.append(final_point)
    return {
        "plugin": plugin,
        "params": rep.params.to_dict(),
        "curve": curve,
        "final_test_psnr": final_point["psnr"],
        "status": info["status"],
        "train_seconds": info["train_seconds"],
        "wall_seconds": wall,
        "eval_seconds": state["eval_s"],
        "size_bytes": rep.size(),
    }


def time_to(curve: list[dict[str, float]], target: float, key: str = "seconds") -> float | None:
    """First training time (`key`: wall "seconds" or "cpu_seconds") at which the curve
    reaches `target` dB (None if never)."""
    return next((c[key] for c in curve if c["psnr"] >= target), None)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--hash-seconds", type=float, default=300.0, help="hash_nerf training-time budget (0 skips)"
    )
    ap.add_argument("--splat-seconds", type=float, default=300.0, help="gaussian_splats budget (0 skips it)")
    ap.add_argument("--tiny-seconds", type=float, default=300.0, help="tiny_nerf budget (0 skips it)")
    ap.add_argument("--iterations", type=int, default=3000, help="hash_nerf steps (its lr schedule's length)")
    ap.add_argument("--tiny-iterations", type=int, default=5000, help="tiny_nerf steps (its schedule)")
    ap.add_argument("--splat-iterations", type=int, default=1000, help="gaussian_splats steps (its schedule)")
    ap.add_argument("--eval-every", type=float, default=10.0, help="training seconds between evaluations")
    ap.add_argument("--eval-views", type=int, default=11, help="test views per intermediate evaluation")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--splat-set", dest="splat_overrides", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--out", type=Path, default=Path(".benchmarks/neural_training"))
    args = ap.parse_args(argv)

    from repbench.core.atomic import write_json
    from repbench.datasets.cache import default_captures

    captures = default_captures()
    results: dict[str, Any] = {
        "capture": "pybullet:r2d2.urdf (default)",
        "cpu_count": os.cpu_count(),
        "load_before": os.getloadavg(),
        "runs": {},
    }
    budgets = {
        "hash_nerf": args.hash_seconds,
        "gaussian_splats": args.splat_seconds,
        "tiny_nerf": args.tiny_seconds,
    }
    sets = {"hash_nerf": args.overrides, "gaussian_splats": args.splat_overrides, "tiny_nerf": []}
    for name, secs in budgets.items():
        if secs > 0:
            overrides = dict(kv.split("=", 1) for kv in sets[name])
            results["runs"][name] = run(name, captures, secs, args, overrides)
    results["load_after"] = os.getloadavg()
    for r in results["runs"].values():
        for db in (26, 30):
            r[f"time_to_{db}db_s"] = time_to(r["curve"], db)
            r[f"cpu_to_{db}db_s"] = time_to(r["curve"], db, "cpu_seconds")
    tiny = results["runs"].get("tiny_nerf", {}).get("time_to_26db_s")
    for name, r in results["runs"].items():
        mine = r["time_to_26db_s"]
        if name != "tiny_nerf":
            results[f"ratio_26db_{name}_over_tiny"] = mine / tiny if mine and tiny else None
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "neural_training.json", results)
    plot(results, args.out / "neural_training.png")
    summary = {k: v for k, v in results.items() if k != "runs"}
    keys = ("final_test_psnr", "status", "train_seconds", "time_to_26db_s", "cpu_to_26db_s")
    keys += ("time_to_30db_s", "cpu_to_30db_s", "size_bytes")
    for name, r in results["runs"].items():
        summary[name] = {k: r[k] for k in keys} | {"steps": r["curve"][-1]["step"]}
    print(json.dumps(summary, indent=1, default=str))
    return 0


def plot(results: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for name, r in results["runs"].items():
        ax.plot(
            [c["seconds"] for c in r["curve"]],
            [c["psnr"] for c in r["curve"]],
            marker=".",
            label=f"{name} ({r['status']})",
        )
    ax.axhline(26.0, ls=":", c="k", lw=0.8, label="paper best 26 dB")
    ax.axhline(30.0, ls="--", c="grey", lw=0.8, label="30 dB")
    ax.set_xscale("log")
    ax.set_xlabel("training time (s)")
    ax.set_ylabel("held-out PSNR (dB)")
    ax.set_title(f"{results['capture']}; load {results['load_before'][0]:.1f}", fontsize=8)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
