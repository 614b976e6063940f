#!/usr/bin/env bash
# Set up (scripts/setup.sh), then the one check: ruff, mypy, the import layers and the test suite.
# Extra arguments go to pytest, e.g. `bash scripts/test.sh -k conformance`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check .
bash scripts/mypy.sh
# the layers cli -> bench -> datasets -> core, plugins -> core ([tool.importlinter] in pyproject.toml)
.venv/bin/lint-imports --no-cache
.venv/bin/python -m pytest "$@"
