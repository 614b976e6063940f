#!/usr/bin/env bash
# Set up (scripts/setup.sh), then the one check: ruff, mypy and the test suite.
# Extra arguments go to pytest, e.g. `bash scripts/test.sh -k conformance`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy core datasets bench cli plugins
.venv/bin/python -m pytest "$@"
