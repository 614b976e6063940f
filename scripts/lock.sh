#!/usr/bin/env bash
# Refresh constraints.txt on purpose: install the newest release of every dependency (runtime,
# dev tools and the ray extra) into a fresh virtual environment and record what was installed.
# Then run `bash scripts/test.sh` and commit constraints.txt if it passes: the file is the set
# of versions that CI tested, which `scripts/setup.sh` and `scripts/wheel_smoke.sh` install.
# Usage: bash scripts/lock.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3}"
WORK="$(mktemp -d)"; trap 'rm -rf "$WORK"' EXIT
"$PY" -m venv "$WORK/venv"
VPY="$WORK/venv/bin/python"
"$VPY" -m pip install -q --upgrade pip setuptools wheel
TORCH_PIN="${REPBENCH_TORCH-2.13.0}"  # the CPU build (see scripts/setup.sh); not pinned below
if [ -n "$TORCH_PIN" ]; then "$VPY" -m pip install -q "torch==$TORCH_PIN"; fi
"$VPY" -m pip install -q ".[dev,ray]"
{
  echo "# The versions CI tested: every package of \`pip install -e .[dev,ray]\` (runtime and dev tools),"
  echo "# written by scripts/lock.sh on $(date -u +%Y-%m-%d) with $("$VPY" -c 'import platform; print("Python", platform.python_version(), "on", platform.system(), platform.machine())')."
  echo "# scripts/setup.sh and scripts/wheel_smoke.sh install with -c this file; \`bash scripts/test.sh --latest\`"
  echo "# ignores it (the newest releases). pyproject.toml keeps ranges. torch is pinned by setup.sh"
  echo "# (REPBENCH_TORCH), not here, so that another build of it can be chosen."
  "$VPY" -m pip freeze --all --exclude-editable | grep -viE '^(repbench|torch)( @|==)' | LC_ALL=C sort -f
} > constraints.txt.tmp
mv constraints.txt.tmp constraints.txt
echo "lock: wrote constraints.txt ($(grep -vc '^#' constraints.txt) packages); now run bash scripts/test.sh" >&2
