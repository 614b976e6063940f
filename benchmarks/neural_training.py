"""Held-out PSNR against training seconds: hash_nerf beside tiny_nerf (the baseline) in one run.

Trains each plugin on the default 106-view 100x100 capture (`datasets.cache`) for a
training-time budget, evaluating the mean per-view PSNR (`core.metrics.psnr_per_view`,
nerfstudio's convention) on held-out views every `--eval-every` seconds of training
(evaluation time excluded; the last point is on all 11 test views). Writes
`neural_training.json` and `neural_training.png` to `--out` and prints the times to 26 and
30 dB and hash_nerf's ratio to tiny_nerf's time to 26 dB. The load of the machine
(`os.getloadavg`) is recorded beside the numbers: this 2-core CPU is shared.

    .venv/bin/python benchmarks/neural_training.py --hash-seconds 300 --tiny-seconds 600
    .venv/bin/python benchmarks/neural_training.py --hash-seconds 60 --tiny-seconds 0 --set levels=8

`--set field=value` overrides a hash_nerf parameter (to measure one lever at a time).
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
    from repbench.plugins.hash_nerf.plugin import HashNeRFMap
    from repbench.plugins.tiny_nerf.plugin import TinyNeRFMap

    cls: Any = HashNeRFMap if plugin == "hash_nerf" else TinyNeRFMap
    given = cls.Params.from_strings(overrides)
    params = cls.profile_params("quick").replace(
        iterations=iterations, **{k: getattr(given, k) for k in overrides}
    )
    return cls(params)


def run(
    plugin: str, captures: Any, seconds: float, args: argparse.Namespace, overrides: dict[str, str]
) -> dict[str, Any]:
    """Train `plugin` for `seconds` of training time; the PSNR-vs-seconds curve and the final scores."""
    test = [int(i) for i in captures.test]
    views = test[: args.eval_views]
    rep = make(plugin, args.iterations if plugin == "hash_nerf" else args.tiny_iterations, overrides)
    curve: list[dict[str, float]] = []
    state = {"next": 0.0, "eval_s": 0.0}

    def callback(step: int, train_s: float, model: Any) -> bool:
        if train_s >= state["next"]:
            t0 = time.perf_counter()
            p = evaluate(rep, captures, views)
            state["eval_s"] += time.perf_counter() - t0
            curve.append({"seconds": train_s, "step": step, "psnr": p, "load1": os.getloadavg()[0]})
            print(
                f"[{plugin}] {train_s:7.1f} s  step {step:6d}  PSNR {p:6.2f} dB", file=sys.stderr, flush=True
            )
            state["next"] = train_s + args.eval_every
        return False

    t0 = time.perf_counter()
    rep.build(captures, callback=callback, max_seconds=seconds)
    wall = time.perf_counter() - t0
    final = evaluate(rep, captures, test)
    info = rep.build_info()
    curve.append(
        {"seconds": info["train_seconds"], "step": info["steps"], "psnr": final, "load1": os.getloadavg()[0]}
    )
    return {
        "plugin": plugin,
        "params": rep.params.to_dict(),
        "curve": curve,
        "final_test_psnr": final,
        "status": info["status"],
        "train_seconds": info["train_seconds"],
        "wall_seconds": wall,
        "eval_seconds": state["eval_s"],
        "size_bytes": rep.size(),
    }


def time_to(curve: list[dict[str, float]], target: float) -> float | None:
    """First training time at which the curve reaches `target` dB (None if never)."""
    return next((c["seconds"] for c in curve if c["psnr"] >= target), None)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hash-seconds", type=float, default=300.0, help="hash_nerf training-time budget")
    ap.add_argument("--tiny-seconds", type=float, default=600.0, help="tiny_nerf budget (0 skips it)")
    ap.add_argument("--iterations", type=int, default=4000, help="hash_nerf steps (its lr schedule's length)")
    ap.add_argument("--tiny-iterations", type=int, default=5000, help="tiny_nerf steps (its schedule)")
    ap.add_argument("--eval-every", type=float, default=10.0, help="training seconds between evaluations")
    ap.add_argument("--eval-views", type=int, default=11, help="test views per intermediate evaluation")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--out", type=Path, default=Path(".benchmarks/neural_training"))
    args = ap.parse_args(argv)

    from repbench.core.atomic import write_json
    from repbench.datasets.cache import default_captures

    captures = default_captures()
    overrides = dict(kv.split("=", 1) for kv in args.overrides)
    results: dict[str, Any] = {
        "capture": "pybullet:r2d2.urdf (default)",
        "load_before": os.getloadavg(),
        "runs": {},
    }
    if args.hash_seconds > 0:
        results["runs"]["hash_nerf"] = run("hash_nerf", captures, args.hash_seconds, args, overrides)
    if args.tiny_seconds > 0:
        results["runs"]["tiny_nerf"] = run("tiny_nerf", captures, args.tiny_seconds, args, {})
    results["load_after"] = os.getloadavg()
    for r in results["runs"].values():
        r["time_to_26db_s"] = time_to(r["curve"], 26.0)
        r["time_to_30db_s"] = time_to(r["curve"], 30.0)
    h, t = (results["runs"].get(k, {}).get("time_to_26db_s") for k in ("hash_nerf", "tiny_nerf"))
    results["ratio_26db_hash_over_tiny"] = h / t if h and t else None
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "neural_training.json", results)
    plot(results, args.out / "neural_training.png")
    summary = {k: v for k, v in results.items() if k != "runs"}
    for name, r in results["runs"].items():
        summary[name] = {
            k: r[k]
            for k in (
                "final_test_psnr",
                "status",
                "train_seconds",
                "time_to_26db_s",
                "time_to_30db_s",
                "size_bytes",
            )
        }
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
