"""The ground truth's winding-number inside test: the direct sum against the crossing-based one.

For each mesh (default: pybullet_data's soccer ball, 9,048 faces, not watertight but closed as a
chain, and the mug, 864 faces with 24 boundary edges), the query points are the centres of a
cubic grid over the mesh's box padded by 5% (as a capture's occupancy grid), kept inside the
box (as `mesh_inside` does). Both functions run on the same `--grid`^3 centres, alternating,
`--repeats` times; the fast one also runs on the capture's 64^3 grid. Reports the median wall
and CPU seconds of each, their ratio, and that the labels are equal. Writes
`ground_truth_winding.json` to `--out`.

    .venv/bin/python benchmarks/ground_truth_winding.py
    .venv/bin/python benchmarks/ground_truth_winding.py --grid 24 --repeats 5

Timings on a shared machine are noisy: quote the ratio of the same run, and the load.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from repbench.bench.environment import cpu_model

MESHES = ["soccerball.obj", "objects/mug.obj"]


def _points(mesh: Any, grid: int) -> NDArray[np.float64]:
    """(P, 3) centres of a grid^3 grid over the padded box, those inside the mesh's box."""
    lo, hi = np.asarray(mesh.bounds, np.float64)
    pad = 0.05 * float((hi - lo).max())
    voxel = float((hi - lo).max() + 2 * pad) / grid
    idx = np.stack(np.meshgrid(*[np.arange(grid)] * 3, indexing="ij"), -1).reshape(-1, 3)
    centres = lo - pad + (idx + 0.5) * voxel
    return centres[((centres >= lo) & (centres <= hi)).all(axis=1)]


def _timed(fn: Callable[[], Any]) -> tuple[Any, float, float]:
    """(result, wall s, CPU s of this process) of one call."""
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def _bench_mesh(name: str, grid: int, repeats: int) -> dict[str, Any]:
    import pybullet_data
    import trimesh

    from repbench.datasets.winding import boundary_edges, winding_inside, winding_number

    mesh = trimesh.load(f"{pybullet_data.getDataPath()}/{name}", force="mesh")
    tris = np.asarray(mesh.triangles, np.float64)
    pts = _points(mesh, grid)
    old: list[tuple[float, float]] = []
    new: list[tuple[float, float]] = []
    equal = True
    for _ in range(repeats):
        ref, wall, cpu = _timed(lambda: winding_number(pts, tris) > 0.5)
        old.append((wall, cpu))
        got, wall, cpu = _timed(lambda: winding_inside(pts, tris))
        new.append((wall, cpu))
        equal &= bool(np.array_equal(ref, got))
    full = _points(mesh, 64)
    at64 = [_timed(lambda: winding_inside(full, tris))[1:] for _ in range(repeats)]
    med = {k: [statistics.median(x[i] for x in v) for i in (0, 1)] for k, v in (("old", old), ("new", new))}
    return {
        "mesh": name,
        "faces": len(tris),
        "watertight": bool(mesh.is_watertight),
        "boundary_edges": len(boundary_edges(tris)),
        "grid": grid,
        "points": len(pts),
        "labels_equal": equal,
        "direct_sum_wall_s": med["old"][0],
        "direct_sum_cpu_s": med["old"][1],
        "crossings_wall_s": med["new"][0],
        "crossings_cpu_s": med["new"][1],
        "speedup_wall": med["old"][0] / med["new"][0],
        "grid64_points": len(full),
        "grid64_crossings_wall_s": statistics.median(x[0] for x in at64),
        "grid64_crossings_cpu_s": statistics.median(x[1] for x in at64),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", type=int, default=20, help="grid of the head-to-head (the direct sum is slow)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--meshes", default=",".join(MESHES), help="pybullet_data mesh files, comma-separated")
    ap.add_argument("--out", type=Path, default=Path("."))
    args = ap.parse_args()
    rows = [_bench_mesh(m, args.grid, args.repeats) for m in args.meshes.split(",")]
    report = {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "load_average": os.getloadavg(),
        "repeats": args.repeats,
        "meshes": rows,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ground_truth_winding.json").write_text(json.dumps(report, indent=2))
    for r in rows:
        print(
            f"{r['mesh']}: {r['points']} points x {r['faces']} faces ({r['boundary_edges']} boundary "
            f"edges): direct sum {r['direct_sum_wall_s']:.3f} s wall / {r['direct_sum_cpu_s']:.3f} s CPU, "
            f"crossings {r['crossings_wall_s']:.3f} s / {r['crossings_cpu_s']:.3f} s, "
            f"x{r['speedup_wall']:.0f}, labels equal: {r['labels_equal']}; 64^3 grid "
            f"({r['grid64_points']} points): {r['grid64_crossings_wall_s']:.3f} s / "
            f"{r['grid64_crossings_cpu_s']:.3f} s CPU"
        )
    print(f"{report['cpu']}, {report['cores']} cores, load {report['load_average']}")


if __name__ == "__main__":
    main()
