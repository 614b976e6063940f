"""Write the Middlebury 2014 "motorcycle" stereo pair (scikit-image's copy) as a capture folder.

    python scripts/motorcycle_capture.py OUT [--stride N]
    repbench run --captures OUT

The left view and its depth (from the ground-truth disparity) are the train view, the right
view is held out for the image metrics (`repbench.datasets.stereo_pair`). There is no ground-
truth mesh, so the run's geometry columns are empty; no masks, so voxel carving is not
applicable. Needs scikit-image (a development dependency), which ships the pair.
"""

from __future__ import annotations

import argparse
import sys

from repbench.core.errors import InputError
from repbench.datasets.formats import save_captures
from repbench.datasets.stereo_pair import motorcycle_captures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", help="the capture folder to write (replaced if it exists)")
    parser.add_argument(
        "--stride", type=int, default=1, help="down-sample by this factor (default 1: 741 x 500)"
    )
    args = parser.parse_args(argv)
    try:
        captures = motorcycle_captures(args.stride)
        save_captures(captures, args.out)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    h, w = captures.image_size
    print(f"{args.out}: 2 views of {w}x{h} (left trains, right held out), no masks, no ground truth")
    return 0


if __name__ == "__main__":
    sys.exit(main())
