#!/usr/bin/env bash
# Set up (scripts/setup.sh), then the one check: ruff, mypy, the import layers and the test suite.
# Extra arguments go to pytest, e.g. `bash scripts/test.sh -k conformance`.
# `bash scripts/test.sh --latest [pytest args]`: the same check on the newest release of every
# package instead of the tested versions in constraints.txt (the venv keeps them: run
# scripts/setup.sh afterwards to go back to the pinned set).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${1:-}" = --latest ]; then
  shift
  export REPBENCH_LATEST=1
fi
bash scripts/setup.sh
.venv/bin/python -m pip list --format=freeze 2>/dev/null \
  | grep -iE '^(mypy|ruff|pytest|numpy|torch|open3d-cpu|import-linter)==' | tr '\n' ' ' >&2 && echo >&2
.venv/bin/ruff check .
.venv/bin/ruff format --check .
bash scripts/mypy.sh
# the layers cli -> bench -> datasets -> core, plugins -> core ([tool.importlinter] in pyproject.toml)
.venv/bin/lint-imports --no-cache
.venv/bin/python -m pytest "$@"
