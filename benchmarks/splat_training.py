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
    # and one train step with an older revision's rasterizer against this one's, interleaved
    .venv/bin/python benchmarks/splat_training.py --raster-against 77f9a3a --seconds 15 --nerf-seconds 0

gaussian_splats runs its quick profile with `FAST` applied (then `--set field=value`
overrides): 2000 steps of the scaled 3DGS schedule, 20 000 initial Gaussians, no opacity
reset; benchmarks/README.md ("gaussian_splats on the CPU") says what that changes from the
paper's schedule, why, and what it measured.

Measured 2026-12-21 on the shared 2-core AMD EPYC (load 4.7-6.1), `--cpu-seconds 180
--eval-every 5 --nerf-seconds 0`: 26 dB at 12.3 training CPU s (20.2 wall); 26.91 dB by 15
CPU s, 28.24 by 60, 28.66 by 180 (815 steps, 30 000 Gaussians); 30 dB not reached.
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

from repbench.bench.environment import cpu_model

TARGET_DB = 26.0
#: the held-out PSNR targets whose wall and CPU seconds are reported
TARGETS_DB = (26.0, 30.0)
#: training seconds at which the PSNR reached is reported
MARKS_S = (15.0, 60.0, 180.0)
#: gaussian_splats' settings here (on its quick profile; see the module doc)
FAST = {"iterations": "2000", "init_points": "20000", "opacity_reset": "false"}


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


def _module_at(rev: str, path: str, name: str, replace: dict[str, str], tmp: Path) -> Any:
    """The file `path` of git revision `rev` imported as module `name` (text replaced first)."""
    import importlib.util

    src = subprocess.run(["git", "show", f"{rev}:{path}"], capture_output=True, text=True, check=True).stdout
    for old, new in replace.items():
        src = src.replace(old, new)
    (tmp / f"{name}.py").write_text(src)
    spec = importlib.util.spec_from_file_location(name, tmp / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def raster_against(
    rev: str, captures: Any, sizes: tuple[int, ...] = (10000, 30000), rounds: int = 12
) -> dict:
    """Median wall and CPU ms of one train step (projection, compositing, loss, backward; one
    thread) with `rev`'s rasterizer and this checkout's, interleaved in this process, from the
    depth initialisation (degree 3) on the train views in turn; and their ratios."""
    import statistics
    import tempfile

    import torch

    from repbench.plugins.gaussian_splats import gaussians as G
    from repbench.plugins.gaussian_splats import raster
    from repbench.plugins.gaussian_splats import train as T

    torch.set_num_threads(1)
    pkg = "plugins/gaussian_splats"
    with tempfile.TemporaryDirectory() as d:
        old_g = _module_at(rev, f"{pkg}/gaussians.py", "_old_gaussians", {}, Path(d))
        imp = "from repbench.plugins.gaussian_splats.gaussians import"
        old_r = _module_at(
            rev, f"{pkg}/raster.py", "_old_raster", {imp: "from _old_gaussians import"}, Path(d)
        )
    train = captures.train_set()
    targets = [torch.from_numpy(train.target_rgb(i)) for i in range(train.num_views)]
    out: dict[str, Any] = {"rev": rev}
    for n in sizes:
        g = T.make_params(G.init_from_depth(train, n, 3, 0.1, 0))
        impls = {
            "old": (old_r, old_g.Gaussians(**g.tensors()), [old_r.View.of(c) for c in train.cameras]),
            "new": (raster, g, [raster.View.of(c) for c in train.cameras]),
        }
        times: dict[str, tuple[list[float], list[float]]] = {k: ([], []) for k in impls}
        for r in range(rounds + 1):
            i = r % train.num_views
            for name, (mod, gs, views) in impls.items():
                t, c = time.perf_counter(), time.process_time()
                rendered = mod.render(gs, views[i], 3, torch.ones(3))
                T.photometric_loss(rendered.rgb, targets[i], 0.2).backward()
                if r:  # the first round warms up
                    times[name][0].append(1000 * (time.perf_counter() - t))
                    times[name][1].append(1000 * (time.process_time() - c))
                for t_ in g.tensors().values():
                    t_.grad = None
        med = {k: (statistics.median(w), statistics.median(c)) for k, (w, c) in times.items()}
        out[str(n)] = {
            "old_wall_ms": med["old"][0],
            "old_cpu_ms": med["old"][1],
            "new_wall_ms": med["new"][0],
            "new_cpu_ms": med["new"][1],
            "ratio_wall": med["old"][0] / med["new"][0],
            "ratio_cpu": med["old"][1] / med["new"][1],
        }
        print(f"[raster] {n} Gaussians: {out[str(n)]}", file=sys.stderr, flush=True)
    return out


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
    ap.add_argument(
        "--raster-against",
        metavar="REV",
        help="also time one train step with git revision REV's rasterizer and this checkout's "
        "(interleaved; 10 000 and 30 000 Gaussians) and record the ratio",
    )
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results"))
    args = ap.parse_args(argv)
    from repbench.datasets.cache import default_captures

    overrides = dict(s.split("=", 1) for s in args.set)
    captures = default_captures()
    load = {"before": subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()}
    raster = raster_against(args.raster_against, captures) if args.raster_against else None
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
        "raster_step_against": raster,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "splat_training.json").write_text(json.dumps(result, indent=1))
    summary = {k: result[k] for k in ("load", "ratio_time_to_26db_splats_over_nerf", "raster_step_against")}
    for r in runs:
        keys = [k for k in r if k.startswith(("wall_to", "cpu_to", "psnr_by", "train_"))]
        summary[r["plugin"]] = {k: r[k] for k in ["time_to_26db", *keys]} | {"final": r["curve"][-1]}
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
