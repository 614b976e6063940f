"""Build memory of point_cloud and poisson_mesh against their input, as the harness measures it.

Run: .venv/bin/python benchmarks/cloud_memory.py [CAPTURE_DIR] [--plugins point_cloud,poisson_mesh]

Each plugin is built in its own fresh process, as the harness child does it
(`bench.harness.child.build`): the captures are loaded, the train views taken, then
`BuildMemory.start()` resets the kernel's peak RSS (VmHWM) and `peak()` reads it after
`build`. Printed per plugin (one JSON line): the input (the train views' rgb, depth and mask
arrays as loaded: 8 bytes a pixel, the scaling sweep's `input_bytes`), the build memory
(peak less baseline RSS) and their ratio. Default capture: 100 views of 512 x 512 px of R2D2
(the scaling sweep's largest views setting), generated and cached if absent.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

PLUGINS = ("point_cloud", "poisson_mesh")


def measure(folder: Path, plugin: str) -> dict[str, object]:
    """One build of `plugin` on the capture in `folder`, in this process."""
    from repbench.bench.harness.child import BuildMemory
    from repbench.datasets.formats import load_captures
    from repbench.plugins.point_cloud import PointCloud
    from repbench.plugins.poisson_mesh import PoissonMesh

    train = load_captures(folder).train_set()
    input_bytes = train.rgb.nbytes + train.depth.nbytes + train.mask.nbytes
    rep = {"point_cloud": PointCloud, "poisson_mesh": PoissonMesh}[plugin]()
    memory = BuildMemory()
    baseline = memory.start()
    rep.build(train)
    build = memory.peak() - baseline
    return {
        "plugin": plugin,
        "views": train.num_views,
        "image": list(train.image_size),
        "input_bytes": input_bytes,
        "baseline_rss_bytes": baseline,
        "build_memory_bytes": build,
        "ratio": round(build / input_bytes, 3),
        "rss_method": memory.method,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", nargs="?", type=Path, default=None)
    ap.add_argument("--plugins", default=",".join(PLUGINS))
    ap.add_argument("--one", help=argparse.SUPPRESS)  # the child's plugin
    args = ap.parse_args()
    if args.folder is None:
        from repbench.datasets.cache import cached_capture_dir

        args.folder = cached_capture_dir("r2d2.urdf", views=100, width=512, height=512)
    if args.one:
        print(json.dumps(measure(args.folder, args.one)))
        return
    for plugin in args.plugins.split(","):
        # a fresh process per plugin: one build's freed pages do not hide the next one's
        cmd = [sys.executable, __file__, str(args.folder), "--one", plugin]
        print(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip(), flush=True)


if __name__ == "__main__":
    main()
