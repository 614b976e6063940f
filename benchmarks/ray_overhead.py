"""The Ray executor's overhead: one 8-run grid with the local executor and on a local Ray cluster.

Runs the same sweep (default: voxel_carving, smoke profile, resolution x keep_outside_image =
8 runs, on the default R2D2 capture) into fresh folders, alternating the executors for
`--rounds` rounds: the local thread pool with `--workers` threads, and Ray on a
`ray.cluster_utils.Cluster` of `--workers` nodes of 1 CPU each on this machine (the cluster's
start is timed apart, once). Reports the median wall time of each and their ratio, and what a
task ships: the capture pack (sent once to the object store, fetched once per node) and each
run's returned files (map and renders). Writes `ray_overhead.json` to `--out`.

    .venv/bin/python benchmarks/ray_overhead.py
    .venv/bin/python benchmarks/ray_overhead.py --rounds 3 --captures captures/r2d2

Timings on a shared machine are noisy: quote the ratio of the same round, and the load.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

GRID = {"resolution": ["16", "24", "32", "48"], "keep_outside_image": ["false", "true"]}


def _sweep(spec: Any, captures: Path, out: Path, options: Any, executor: Any, workers: int) -> float:
    """Wall seconds of one sweep into a fresh folder (every run must end ok)."""
    from repbench.bench.sweeps.grid import run_sweep

    shutil.rmtree(out, ignore_errors=True)
    t = time.perf_counter()
    res = run_sweep(spec, captures, out, options, executor=executor, workers=workers)
    wall = time.perf_counter() - t
    bad = [r["run_id"] for r in res.rows if r["status"] != "ok"]
    if bad or len(res.ran) != len(spec.points()):
        raise SystemExit(f"runs not ok in {out}: {bad or res.ran}")
    return wall


def _returned_bytes(out: Path) -> list[int]:
    """Bytes of each run's files (what a Ray task returns besides its row)."""
    runs = out / "runs"
    return [
        sum(f.stat().st_size for f in d.rglob("*") if f.is_file())
        for d in sorted(runs.iterdir())
        if d.is_dir()
    ]


def _start_cluster(nodes: int) -> tuple[Any, float]:
    import ray
    from ray.cluster_utils import Cluster

    t = time.perf_counter()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    for _ in range(nodes - 1):
        cluster.add_node(num_cpus=1)
    ray.init(address=cluster.address, logging_level="WARNING")
    cluster.wait_for_nodes()
    return cluster, time.perf_counter() - t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--captures", type=Path, default=None, help="capture folder (default: the cached R2D2)")
    ap.add_argument("--plugin", default="voxel_carving")
    ap.add_argument("--profile", default="smoke")
    ap.add_argument("--workers", type=int, default=2, help="local threads = Ray nodes (1 CPU each)")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/out"))
    args = ap.parse_args(argv)

    import ray

    from repbench.bench.harness.job import MeasureOptions
    from repbench.bench.sweeps.capture_pack import pack_folder
    from repbench.bench.sweeps.grid import make_spec
    from repbench.bench.sweeps.ray_executor import make_ray_executor
    from repbench.core.registry import load_registry
    from repbench.datasets.cache import cached_capture_dir

    captures = (args.captures or cached_capture_dir("r2d2.urdf")).resolve()
    spec = make_spec(load_registry().get(args.plugin), GRID, {}, args.profile)
    options = MeasureOptions.for_profile(args.profile, query_points=100_000)
    work = Path(tempfile.mkdtemp(prefix="ray-overhead-"))
    cluster, start_s = _start_cluster(args.workers)
    walls: dict[str, list[float]] = {"local": [], "ray": []}
    try:
        for _ in range(args.rounds):
            walls["local"].append(_sweep(spec, captures, work / "local", options, "local", args.workers))
            walls["ray"].append(
                _sweep(spec, captures, work / "ray", options, make_ray_executor(), args.workers)
            )
        returned = _returned_bytes(work / "ray")
    finally:
        ray.shutdown()
        cluster.shutdown()
    result = _summary(args, captures, pack_folder(captures), walls, start_s, returned)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ray_overhead.json").write_text(json.dumps(result, indent=2))
    shutil.rmtree(work, ignore_errors=True)
    print(json.dumps(result, indent=2))
    return 0


def _summary(
    args: Any,
    captures: Path,
    pack: dict[str, Any],
    walls: dict[str, list[float]],
    start_s: float,
    returned: list[int],
) -> dict[str, Any]:
    local, remote = statistics.median(walls["local"]), statistics.median(walls["ray"])
    return {
        "plugin": args.plugin,
        "profile": args.profile,
        "runs": len(GRID["resolution"]) * len(GRID["keep_outside_image"]),
        "workers": args.workers,
        "captures": str(captures),
        "load_average": os.getloadavg(),
        "cpu_count": os.cpu_count(),
        "cluster_start_s": start_s,
        "local_wall_s": walls["local"],
        "ray_wall_s": walls["ray"],
        "ray_over_local": remote / local,
        "capture_pack_bytes": pack["bytes"],
        "capture_pack_files": len(pack["files"]),
        "returned_bytes_per_task": {
            "median": statistics.median(returned),
            "max": max(returned),
            "total": sum(returned),
        },
    }


if __name__ == "__main__":
    sys.exit(main())
