"""gaussian_splats' surface F-score: depth-rendered points against the Gaussians' centres.

Builds gaussian_splats once (quick profile by default) on the default 106-view capture and
scores two point sets of the same map with the harness's own geometry metrics
(`repbench.bench.harness.measurements.geometry_metrics`: Chamfer-L1, F-score at 1 % of the ground truth's
diagonal, against the visible ground-truth surface, and the whole surface beside it):
`surface_points` (the expected depth of the stored train cameras, unprojected) and the
centres of the Gaussians that are not near-transparent (what `surface_points` gave before).
Writes `splat_surface.json` to `--out` and prints it.

    .venv/bin/python benchmarks/splat_surface.py                      # about 3 minutes
    .venv/bin/python benchmarks/splat_surface.py --set iterations=200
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", default="quick", choices=("smoke", "quick", "paper"))
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--out", type=Path, default=Path(".benchmarks/splat_surface"))
    args = ap.parse_args(argv)

    from repbench.bench.harness.job import MeasureOptions
    from repbench.bench.harness.measurements import geometry_metrics
    from repbench.core.atomic import write_json
    from repbench.datasets.cache import default_captures
    from repbench.plugins.gaussian_splats.plugin import GaussianSplatsMap

    captures = default_captures()
    gt = captures.ground_truth
    assert gt is not None, "the default capture carries its ground truth"
    overrides = dict(kv.split("=", 1) for kv in args.overrides)
    given = GaussianSplatsMap.Params.from_strings(overrides)
    base = GaussianSplatsMap.profile_params(args.profile)
    rep = GaussianSplatsMap(base.replace(**{k: getattr(given, k) for k in overrides}))
    load = os.getloadavg()
    t0 = time.perf_counter()
    rep.build(captures.train_set())
    build_s = time.perf_counter() - t0
    options = MeasureOptions()
    scores: dict[str, Any] = {"depth_rendered": geometry_metrics(rep, gt, options)}
    cameras, rep.cameras = rep.cameras, []  # no camera: surface_points falls back to the centres
    scores["centres"] = geometry_metrics(rep, gt, options)
    rep.cameras = cameras
    keys = ("fscore", "precision", "recall", "chamfer_l1", "fscore_whole")
    results = {
        "capture": "pybullet:r2d2.urdf (default)",
        "params": rep.params.to_dict(),
        "build_info": rep.build_info(),
        "build_s": build_s,
        "load_before": load,
        "load_after": os.getloadavg(),
        "surface_cameras": len(cameras),
        "scores": {k: {m: float(np.round(v[m], 5)) for m in keys} for k, v in scores.items()},
    }
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "splat_surface.json", results)
    print(json.dumps({k: results[k] for k in ("build_s", "load_before", "load_after", "scores")}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
