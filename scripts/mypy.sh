#!/usr/bin/env bash
# mypy on the installed names (repbench.core, ...), so that imports between the parts are
# checked. scripts/setup.sh installs the package editable in setuptools' strict mode, a tree of
# links under build/__editable__.* that mypy follows like any installed package; its paths are
# printed here as the checkout's (build/__editable__.../repbench/core/x.py -> core/x.py).
set -euo pipefail
cd "$(dirname "$0")/.."
tree="$(ls -d build/__editable__.repbench-*/repbench 2>/dev/null | head -1)"
[ -n "$tree" ] || { echo "mypy.sh: no editable install; run bash scripts/setup.sh" >&2; exit 2; }
# a module added since the last setup has no link yet: mypy would not see it
for f in $(git ls-files --cached --others --exclude-standard -- 'core/*.py' 'datasets/*.py' \
           'bench/*.py' 'cli/*.py' 'plugins/*.py'); do
  [ -e "$tree/$f" ] || { echo "mypy.sh: $f is not in the editable install yet; run bash scripts/setup.sh" >&2; exit 2; }
done
parts=()
for part in core datasets bench cli plugins; do parts+=(-p "repbench.$part"); done
.venv/bin/mypy --config-file pyproject.toml "${parts[@]}" | sed -E 's#^build/__editable__[^/]*/repbench/##'
