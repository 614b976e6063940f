#!/usr/bin/env bash
# On a CUDA machine, in under 8 minutes: the gpu-marked tests, hash_nerf and gaussian_splats
# (gsplat) to 26 and 30 dB, tiny_nerf to 26 dB and as much of the paper's 36-run grid at 5000
# steps as the time leaves; one JSON, OUT/gpu_check.json (scripts/gpu_check.py says what is in it).
# Usage: bash scripts/gpu_check.sh [OUT]   (default .benchmarks/gpu_check)
# Without a CUDA device it stops at once with "no CUDA device" and exit 2, writing nothing.
# The venv must have a CUDA build of torch (scripts/setup.sh installs the CPU build): install
# one first, e.g. `.venv/bin/pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cu126`,
# and `.venv/bin/pip install 'repbench[gsplat]'` for the gsplat rasterizer.
set -euo pipefail
cd "$(dirname "$0")/.."
[ -x .venv/bin/python ] || bash scripts/setup.sh
exec .venv/bin/python scripts/gpu_check.py --out "${1:-.benchmarks/gpu_check}"
