#!/usr/bin/env bash
# mypy on the installed names (repbench.core, ...), so that imports between the parts are
# checked. The folders are mapped by package-dir, which mypy cannot follow, and the editable
# install's import hook is invisible to it: `mypy core plugins` alone would see every
# `repbench.*` import as Any. A tree of symlinks named as the package gives mypy the real layout.
set -euo pipefail
cd "$(dirname "$0")/.."
root="$PWD"
tree="$(mktemp -d)"
trap 'rm -rf "$tree"' EXIT
mkdir "$tree/repbench"
parts=()
for part in core datasets bench cli plugins; do
  ln -s "$root/$part" "$tree/repbench/$part"
  parts+=(-p "repbench.$part")
done
cd "$tree"
MYPYPATH="$tree" "$root/.venv/bin/mypy" --config-file "$root/pyproject.toml" --cache-dir "$root/.mypy_cache" "${parts[@]}"
