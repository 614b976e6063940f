#!/usr/bin/env bash
# The package as a user gets it: build the wheel, install it (not editable) into a fresh
# virtual environment, and from there list the plugins and run a smoke benchmark on a tiny
# capture. Catches what an editable install hides: a subpackage missing from the wheel, a
# file not packaged, an import of the source tree. Fails (non-zero) on the first error.
# Usage: bash scripts/wheel_smoke.sh [WORK_DIR]   (default: a temporary folder, removed after)
set -euo pipefail
cd "$(dirname "$0")/.."
SRC="$PWD"
PY="${PYTHON:-python3}"
if [ $# -ge 1 ]; then
  WORK="$1"; mkdir -p "$WORK"
else
  WORK="$(mktemp -d)"; trap 'rm -rf "$WORK"' EXIT
fi
WORK="$(cd "$WORK" && pwd)"
step() { echo "wheel_smoke: [${SECONDS}s] $*" >&2; }

# the tested versions (constraints.txt), as scripts/setup.sh installs them; REPBENCH_LATEST=1:
# the newest releases, but torch stays the CPU build pinned below (not a CUDA build of several GB)
TORCH_PIN="${REPBENCH_TORCH-2.13.0}"
if [ "${REPBENCH_LATEST:-0}" = 1 ]; then
  keep_torch="$WORK/keep-torch.txt"
  if [ -n "$TORCH_PIN" ]; then echo "torch==$TORCH_PIN" > "$keep_torch"; else : > "$keep_torch"; fi
  PINS=(--upgrade --upgrade-strategy eager -c "$keep_torch")
else
  PINS=(-c "$SRC/constraints.txt" --build-constraint "$SRC/constraints.txt")
fi

step "creating a fresh venv"
rm -rf "$WORK/dist" "$WORK/venv"
"$PY" -m venv "$WORK/venv"
VPY="$WORK/venv/bin/python"
# pip first, at its pinned version (a new venv's pip may predate --build-constraint)
if [ "${REPBENCH_LATEST:-0}" = 1 ]; then
  "$VPY" -m pip install -q --upgrade pip
else
  "$VPY" -m pip install -q --upgrade -c "$SRC/constraints.txt" pip
fi

step "building the wheel"
# with the venv's pip: the one that knows --build-constraint (pinned setuptools and wheel)
"$VPY" -m pip wheel -q --no-deps "${PINS[@]}" "$SRC" -w "$WORK/dist"
WHEEL="$(ls "$WORK"/dist/repbench-*.whl)"

step "installing $(basename "$WHEEL") into the venv"
# the CPU build of torch first, as scripts/setup.sh does (a range alone would pull CUDA's)
if [ -n "$TORCH_PIN" ]; then
  "$VPY" -m pip install -q "torch==$TORCH_PIN"
fi
"$VPY" -m pip install -q "${PINS[@]}" "$WHEEL"

# run from outside the source tree, so nothing imports the checkout's folders by accident
cd "$WORK"
RB="$WORK/venv/bin/repbench"
step "repbench list"
"$RB" list > list.txt
for name in point_cloud voxel_carving poisson_mesh octree tiny_nerf; do
  grep -q "^$name " list.txt || { cat list.txt >&2; step "FAILED: $name is not listed"; exit 1; }
done
if grep -q "^plugins that failed to load:" list.txt; then
  cat list.txt >&2; step "FAILED: a plugin did not load"; exit 1
fi

step "repbench capture (8 views of 32x32) and a smoke run"
rm -rf capture run
"$RB" capture capture --views 8 --size 32 > /dev/null
rc=0
"$RB" run --profile smoke --captures capture --out run --timeout 300 --json > run.json || rc=$?
if [ "$rc" != 0 ]; then
  cat run.json >&2; step "FAILED: repbench run exited with $rc"; exit 1
fi
"$VPY" - run.json <<'EOF'
import json, sys
rows = json.load(open(sys.argv[1]))["results"]
names = sorted(r["name"] for r in rows)
bad = [f"{r['name']}: {r['error']}" for r in rows if r["status"] != "ok"]
assert "tiny_nerf" in names, names
assert not bad, bad
print("wheel_smoke: ok:", ", ".join(names), file=sys.stderr)
EOF
test -f run/report.html
step "passed"
