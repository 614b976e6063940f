"""Per-frame integration latency of the incremental explicit maps, and its slope over a stream.

Every plugin integrates the same frames: an analytic sphere (radius 0.5 m, bounds 1.25 m)
seen from `--frames` hemisphere views at each frame size (default 320x240 and 640x480), all
views in their stored order, 0.1 s apart. Resolution: 1 % of the bounds' longest side for
every map (`--fraction`; tsdf's `voxel_fraction`, octree's `resolution_fraction`, the cloud's
`voxel_fraction`, voxel_carving's `resolution` = 1 / fraction), the rest the defaults.

Per plugin and frame size it prints the median, p95 and max wall milliseconds of one
`integrate`, the median CPU milliseconds (all threads, `time.process_time`), and the slope of
the wall latency against the frame index (a least-squares line over the frames after the
first `--skip`, ms per frame, with the line's change over the series in %: what "latency does
not grow with the map" means in numbers; the CPU series' slope beside it, less noisy on a
shared machine). poisson_mesh's `integrate` only merges the cloud;
its lazy solve is timed once after the last frame (`solve_ms`), since an online run pays it
at every checkpoint that asks for the mesh.

    .venv/bin/python benchmarks/online_latency.py
    .venv/bin/python benchmarks/online_latency.py --frames 60 --sizes 320x240 --plugins tsdf,octree --json out.json

Timings on a shared machine are noisy: quote the CPU model this prints, the CPU column beside
the wall one, and compare plugins within one run.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from typing import Any

import numpy as np

from repbench.bench.environment import cpu_model

PLUGINS = ("tsdf", "octree", "point_cloud", "voxel_carving", "poisson_mesh")


def params_for(name: str, fraction: float) -> dict[str, Any]:
    """The parameters that put plugin `name` at `fraction` of the bounds' longest side."""
    return {
        "tsdf": {"voxel_fraction": fraction},
        "octree": {"resolution_fraction": fraction},
        "point_cloud": {"voxel_fraction": fraction},
        "poisson_mesh": {"voxel_fraction": fraction},
        "voxel_carving": {"resolution": round(1 / fraction)},
    }[name]


def series(name: str, captures: Any, fraction: float, extra: dict[str, str]) -> dict[str, Any]:
    """Integrate every view of `captures` into a fresh map of plugin `name`, timing each frame.

    `extra`: more parameters as strings (`--set`), parsed by the plugin's `Params`.
    """
    from repbench.core.incremental import stream_frames, stream_header
    from repbench.core.registry import load_registry

    cls = load_registry().get(name)
    given = {k: str(v) for k, v in params_for(name, fraction).items()}
    rep = cls(cls.Params.from_strings({**given, **extra}))
    rep.begin(stream_header(captures))
    wall, cpu = [], []
    for frame in stream_frames(captures, np.arange(captures.num_views)):
        t, c = time.perf_counter(), time.process_time()
        rep.integrate(frame)
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    out: dict[str, Any] = {"wall_s": wall, "cpu_s": cpu}
    t, c = time.perf_counter(), time.process_time()
    rep.query(np.zeros((1, 3)))  # the lazy derivation (tree, mesh, index) of the whole map
    out["derive_wall_s"], out["derive_cpu_s"] = time.perf_counter() - t, time.process_time() - c
    out["size_bytes"] = rep.size()
    return out


def summary(s: dict[str, Any], skip: int) -> dict[str, float]:
    """Medians, p95, max (ms) and the slope of the wall latency against the frame index."""
    wall, cpu = np.array(s["wall_s"]) * 1e3, np.array(s["cpu_s"]) * 1e3
    k = np.arange(len(wall))[skip:]
    slope, icpt = np.polyfit(k, wall[skip:], 1)
    fit0, fit1 = icpt + slope * k[0], icpt + slope * k[-1]
    cpu_slope = float(np.polyfit(k, cpu[skip:], 1)[0])
    return {
        "cpu_slope_ms_per_frame": cpu_slope,
        "median_ms": float(np.median(wall)),
        "p95_ms": float(np.percentile(wall, 95)),
        "max_ms": float(wall.max()),
        "cpu_median_ms": float(np.median(cpu)),
        "slope_ms_per_frame": float(slope),
        "change_over_series_pct": float(100 * (fit1 - fit0) / max(fit0, 1e-9)),
        "derive_ms": 1e3 * s["derive_wall_s"],
        "derive_cpu_ms": 1e3 * s["derive_cpu_s"],
        "size_bytes": s["size_bytes"],
    }


def main() -> None:
    from repbench.core.analytic import analytic_captures

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60, help="frames per stream (default 60)")
    ap.add_argument("--sizes", default="320x240,640x480", help="frame sizes WxH, comma-separated")
    ap.add_argument("--plugins", default=",".join(PLUGINS), help="plugins, comma-separated")
    ap.add_argument("--fraction", type=float, default=0.01, help="cell edge / bounds (default 0.01)")
    ap.add_argument("--skip", type=int, default=2, help="first frames left out of the slope fit")
    ap.add_argument("--json", default="", help="write the per-frame series and summaries here")
    ap.add_argument(
        "--set", action="append", default=[], help="plugin.param=value, e.g. octree.discretize=true"
    )
    args = ap.parse_args()

    print(f"CPU: {cpu_model()}; {os.cpu_count()} cores visible; load average {os.getloadavg()}")
    print(f"frames: {args.frames} per stream, resolution {args.fraction:g} of the bounds; set {args.set}")
    result: dict[str, Any] = {
        "cpu": cpu_model(),
        "frames": args.frames,
        "fraction": args.fraction,
        "runs": {},
    }
    header = (
        f"{'group':>9} {'plugin':>14} {'median':>8} {'p95':>8} {'max':>8} {'cpu med':>8} "
        f"{'slope ms/fr':>11} {'change':>7} {'cpu slope':>9} {'derive':>8}"
    )
    for size in args.sizes.split(","):
        w, h = (int(v) for v in size.split("x"))
        caps = analytic_captures("sphere", size=0.5, views=args.frames, width=w, height=h)
        print(f"\n{header}")
        for name in args.plugins.split(","):
            extra = {
                k.split(".", 1)[1]: v
                for k, v in (item.split("=", 1) for item in args.set)
                if k.split(".", 1)[0] == name
            }
            s = series(name, caps, args.fraction, extra)
            m = summary(s, args.skip)
            result["runs"][f"{size}/{name}"] = {**m, "wall_s": s["wall_s"], "cpu_s": s["cpu_s"]}
            print(
                f"{size:>9} {name:>14} {m['median_ms']:8.1f} {m['p95_ms']:8.1f} {m['max_ms']:8.1f} "
                f"{m['cpu_median_ms']:8.1f} {m['slope_ms_per_frame']:11.3f} "
                f"{m['change_over_series_pct']:6.0f}% {m['cpu_slope_ms_per_frame']:9.3f} {m['derive_ms']:8.0f}",
                flush=True,
            )
    print(
        "\nms of one integrate (wall; cpu: all threads); derive: the lazy tree/mesh/index after the last frame"
    )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=1)


if __name__ == "__main__":
    main()
