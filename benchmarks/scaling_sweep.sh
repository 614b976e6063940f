#!/usr/bin/env bash
# The scaling sweep of the classical plugins (docs/sweeps.md, "How the cost grows with the capture"): build time, CPU time,
# build memory, size and query rate against the train pixels, one factor at a time around
# 100 views of 128x128 of R2D2. Resumable: run it again to finish or extend (more --scaling-views
# or --scaling-sizes keep the finished runs). Then copy the figure: cp OUT/scaling.png docs/.
#
#   bash benchmarks/scaling_sweep.sh [OUT] [extra repbench sweep options...]
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-sweeps/scaling-classical}"
shift || true
.venv/bin/repbench sweep --scaling point_cloud voxel_carving poisson_mesh octree tsdf \
    --scaling-views 25,50,100,200,400 --scaling-sizes 64,128,256,512 --scaling-base 100x128 \
    --out "$out" "$@"
