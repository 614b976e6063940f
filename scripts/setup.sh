#!/usr/bin/env bash
# Set up repbench from a fresh clone: system libraries, a virtual environment in .venv,
# PyTorch, and the package with its dev tools. Safe to run again; it only adds what is missing.
#
# Versions: every Python package is installed at the version in constraints.txt (what CI
# tested; refreshed on purpose by scripts/lock.sh), so a clone gives the same tools next month.
# REPBENCH_LATEST=1 (what `scripts/test.sh --latest` sets) ignores the file and upgrades
# everything to the newest release instead, to see upstream breakage on purpose.
#
# The package is installed editable in setuptools' strict mode: a tree of links under
# build/__editable__.* that mypy, an IDE and an outside plugin's type checker follow like an
# installed package (the default mode's import hook is invisible to them). A new module in the
# checkout appears there when this script runs again (scripts/test.sh always runs it).
set -euo pipefail
cd "$(dirname "$0")/.."

# Open3D needs libusb, libGL/libEGL and libX11 even headless; Ray and torch want libgomp.
missing=()
for pair in libusb-1.0.so.0:libusb-1.0-0 libGL.so.1:libgl1 libEGL.so.1:libegl1 \
            libX11.so.6:libx11-6 libgomp.so.1:libgomp1; do
  ldconfig -p | grep -q "${pair%%:*}" || missing+=("${pair##*:}")
done
if [ "${REPBENCH_BROWSER:-0}" = 1 ] && ! command -v chromium >/dev/null; then
  missing+=(chromium)  # only for the report's headless-browser check
fi
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing system packages: ${missing[*]}" >&2
  SUDO=""; [ "$(id -u)" = 0 ] || SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

PY="${PYTHON:-python3}"
[ -x .venv/bin/python ] || "$PY" -m venv .venv
if [ "${REPBENCH_LATEST:-0}" = 1 ]; then
  echo "setup: REPBENCH_LATEST=1: the newest release of every package, not constraints.txt" >&2
  PINS=(--upgrade --upgrade-strategy eager)
else
  PINS=(-c constraints.txt --build-constraint constraints.txt)
fi
# pip first, at its pinned version (a new venv's pip may predate --build-constraint)
if [ "${REPBENCH_LATEST:-0}" = 1 ]; then
  .venv/bin/python -m pip install -q --upgrade pip
else
  .venv/bin/python -m pip install -q --upgrade -c constraints.txt pip
fi
# The CPU build of torch. pyproject asks only for torch>=2.2 so that a user elsewhere gets the
# normal (CUDA) build; here 2.13.0 is the CPU wheel on disk, and a range alone would pull a
# CUDA build of several GB. Set REPBENCH_TORCH to choose another pin, or "" to skip.
TORCH_PIN="${REPBENCH_TORCH-2.13.0}"
if [ -n "$TORCH_PIN" ] && ! .venv/bin/python -c "import torch" 2>/dev/null; then
  .venv/bin/python -m pip install -q "torch==$TORCH_PIN"
fi
# the torch that is installed stays (in --latest too: an eager upgrade would swap the CPU build
# for a CUDA one of several GB)
keep_torch="$(mktemp)"; trap 'rm -f "$keep_torch"' EXIT
.venv/bin/python -c 'import torch; print("torch==" + torch.__version__)' > "$keep_torch" 2>/dev/null || true
.venv/bin/python -m pip install -q "${PINS[@]}" -c "$keep_torch" --config-settings editable_mode=strict -e ".[dev,ray]"
echo "setup: done ($(.venv/bin/python -c 'import torch, open3d, pybullet; print("torch", torch.__version__, "open3d", open3d.__version__)' 2>/dev/null | tail -1))" >&2
