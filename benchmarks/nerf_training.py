"""Held-out PSNR against training time for tiny_nerf's fast and reference trainers.

Trains both modes on the default 106-view 100x100 capture in one run and writes
`nerf_training.json` and `nerf_training.png` (PSNR-vs-time curves) to `--out`.
Training time excludes the evaluations (their renders are timed apart). PSNR is the mean of
per-view PSNR (`repbench.core.metrics.psnr_per_view`, nerfstudio's convention); the pooled
value is kept beside the final one, and the collapse rule compares it with the (pooled)
constant baselines.

    .venv/bin/python benchmarks/nerf_training.py --fast-seconds 1200 --reference-seconds 3600
    .venv/bin/python benchmarks/nerf_training.py --fast-seconds 300 --reference-seconds 300   # short

`--set field=value` overrides a fast-mode parameter (to measure one lever at a time).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np


def load_default_captures() -> tuple[Any, str]:
    """The default R2D2 capture (generated once and cached) and a label for the report."""
    from repbench.datasets.cache import default_captures

    return default_captures(), "pybullet:r2d2.urdf (default CaptureOptions)"


def evaluate(rep: Any, captures: Any, views: list[int]) -> dict[str, float]:
    """PSNR (dB, data range 1) of `rep`'s renders over the given views.

    Returns:
        {"psnr": mean of per-view PSNR (the headline, as nerfstudio reports it),
         "psnr_pooled": PSNR of the error pooled over the views (what the collapse rule
         compares with the constant baselines, which are pooled too)}.
    """
    from repbench.core.metrics import mean_std, psnr, psnr_per_view

    preds = np.stack([rep.render(captures.cameras[i])[0] for i in views])
    targets = np.stack([captures.target_rgb(i) for i in views])
    return {"psnr": mean_std(psnr_per_view(preds, targets))["mean"], "psnr_pooled": psnr(preds, targets)}


def run_mode(
    mode: str,
    captures: Any,
    seconds: float,
    eval_every: float,
    eval_views: list[int],
    overrides: dict[str, str],
    iterations: int,
) -> dict[str, Any]:
    from repbench.core.metrics import constant_baselines
    from repbench.plugins.tiny_nerf.health import classify_run
    from repbench.plugins.tiny_nerf.plugin import TinyNeRFMap

    base = TinyNeRFMap.profile_params("paper")
    if mode == "reference":
        params = base.replace(
            mode="reference", samples_per_ray=64, iterations=10**7, precision="fp32", threads=0, log_every=1
        )
    else:
        given = TinyNeRFMap.Params.from_strings(overrides)
        params = base.replace(iterations=iterations, **{k: getattr(given, k) for k in overrides})
    rep = TinyNeRFMap(params)
    curve: list[dict[str, float]] = []
    next_eval = [0.0]
    eval_s = [0.0]

    def callback(step: int, train_s: float, model: Any) -> bool:
        if train_s >= next_eval[0]:
            t0 = time.perf_counter()
            rep.model, rep.scene = model, rep.scene  # the trainer's live model
            p = evaluate(rep, captures, eval_views)["psnr"]
            eval_s[0] += time.perf_counter() - t0
            curve.append({"seconds": train_s, "step": step, "psnr": p})
            print(
                f"[{mode}] {train_s:7.1f} s  step {step:6d}  test PSNR {p:6.2f} dB",
                file=sys.stderr,
                flush=True,
            )
            next_eval[0] = train_s + eval_every
        return False

    t0 = time.perf_counter()
    rep.build(captures, callback=callback, max_seconds=seconds)
    wall = time.perf_counter() - t0
    test = [int(i) for i in captures.test]
    scores = evaluate(rep, captures, test)
    final = scores["psnr"]
    hist = rep.history
    curve.append(
        {
            "seconds": hist.seconds[-1] if hist.seconds else 0.0,
            "step": hist.step[-1] if hist.step else 0,
            "psnr": final,
        }
    )
    targets = np.stack([captures.target_rgb(i) for i in test])
    baselines = constant_baselines(targets, captures.background)
    return {
        "mode": mode,
        "params": params.to_dict(),
        "bf16": rep.bf16,
        "curve": curve,
        "final_test_psnr": final,
        "final_test_psnr_pooled": scores["psnr_pooled"],
        "status": classify_run(scores["psnr_pooled"], baselines, hist.loss),
        "baselines": baselines,
        "train_seconds": curve[-1]["seconds"],
        "wall_seconds": wall,
        "eval_seconds": eval_s[0],
        "steps": curve[-1]["step"],
    }


def time_to(curve: list[dict[str, float]], target: float) -> float | None:
    """First training time at which the curve reaches `target` dB (None if never)."""
    for c in curve:
        if c["psnr"] >= target:
            return c["seconds"]
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--fast-seconds", type=float, default=1200.0, help="training-time budget of the fast mode"
    )
    ap.add_argument(
        "--reference-seconds", type=float, default=3600.0, help="budget of the reference mode (0 skips)"
    )
    ap.add_argument(
        "--fast-iterations", type=int, default=5000, help="fast-mode steps (the lr schedule's length)"
    )
    ap.add_argument("--eval-every", type=float, default=30.0, help="seconds of training between evaluations")
    ap.add_argument("--eval-views", type=int, default=4, help="test views per intermediate evaluation")
    ap.add_argument(
        "--target-psnr", type=float, default=20.0, help="common target for the speed-up ratio, dB"
    )
    ap.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a fast-mode parameter",
    )
    ap.add_argument("--out", type=Path, default=Path(".benchmarks/nerf_training"))
    args = ap.parse_args(argv)

    captures, source = load_default_captures()
    test = [int(i) for i in captures.test]
    eval_views = test[: args.eval_views]
    overrides = dict(kv.split("=", 1) for kv in args.overrides)
    results: dict[str, Any] = {"capture": source, "target_psnr": args.target_psnr, "modes": {}}
    budgets = {"fast": args.fast_seconds, "reference": args.reference_seconds}
    for mode, secs in budgets.items():
        if secs > 0:
            results["modes"][mode] = run_mode(
                mode,
                captures,
                secs,
                args.eval_every,
                eval_views,
                overrides if mode == "fast" else {},
                args.fast_iterations,
            )
    tt = {m: time_to(r["curve"], args.target_psnr) for m, r in results["modes"].items()}
    results["time_to_target_s"] = tt
    fast_t, ref_t = tt.get("fast"), tt.get("reference")
    if fast_t and ref_t:
        results["speedup"] = ref_t / fast_t
    results["fast_time_to_26db_s"] = time_to(results["modes"].get("fast", {}).get("curve", []), 26.0)
    args.out.mkdir(parents=True, exist_ok=True)
    from repbench.core.atomic import write_json

    write_json(args.out / "nerf_training.json", results)
    plot(results, args.out / "nerf_training.png")
    print(
        json.dumps(
            {k: v for k, v in results.items() if k != "modes"}
            | {
                m: {"final": r["final_test_psnr"], "status": r["status"], "steps": r["steps"]}
                for m, r in results["modes"].items()
            },
            indent=1,
            default=str,
        )
    )
    return 0


def plot(results: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for mode, r in results["modes"].items():
        xs = [max(c["seconds"], 1e-1) / 60 for c in r["curve"]]
        ax.plot(xs, [c["psnr"] for c in r["curve"]], marker=".", label=f"{mode} ({r['status']})")
    ax.axhline(results["target_psnr"], ls="--", c="grey", lw=0.8, label=f"target {results['target_psnr']} dB")
    ax.axhline(26.0, ls=":", c="k", lw=0.8, label="paper best 26 dB")
    ax.set_xlabel("training time (min)")
    ax.set_ylabel("held-out PSNR (dB)")
    ax.set_title(f"tiny_nerf on {results['capture']}", fontsize=8)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
