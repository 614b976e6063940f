"""`repbench.core` is the plugin author's one import: complete, cheap, and what the example uses."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import repbench.core as api
from repbench.core import atomic, captures, errors, hookspecs, params, registry, representation

HULL = Path(__file__).parents[1] / "thirdparty" / "repbench_hull" / "src" / "repbench_hull.py"

#: libraries a plugin may use but `import repbench.core` must not pull in
HEAVY = ("torch", "open3d", "scipy", "matplotlib", "trimesh", "pybullet", "pytest", "click")


def test_import_is_cheap() -> None:
    code = (
        f"import sys, repbench.core; print(sorted(set({HEAVY!r}) & {{m.split('.')[0] for m in sys.modules}}))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_all_names_exist_and_are_the_modules_objects() -> None:
    assert len(set(api.__all__)) == len(api.__all__)
    for name in api.__all__:
        assert hasattr(api, name), name
    # re-exports, not copies: isinstance and identity agree across both import paths
    assert api.Representation is representation.Representation
    assert api.RepParams is params.RepParams and api.param is params.param
    assert api.Registry is registry.Registry and api.hookimpl is hookspecs.hookimpl
    assert api.CaptureSet is captures.CaptureSet and api.GroundTruth is captures.GroundTruth
    assert api.InputError is errors.InputError and api.ParamError is errors.ParamError
    assert api.atomic_path is atomic.atomic_path


#: what a plugin author imports from `repbench.core`; the harness's own names live in their modules
PLUGIN_SURFACE = {
    *("Representation", "RepParams", "param", "Profiles", "RateDistortion", "Resources"),
    *("Renderable", "HasSurface", "Distance", "HasStats", "HasQueryReference"),
    *("Incremental", "Frame", "FrameGate", "integrate_all", "stream_frames", "stream_header", "stream_order"),
    *("hookimpl", "Registry", "CaptureSet", "GroundTruth", "Camera", "InputError", "ParamError"),
    *("check_points", "check_render", "check_saved", "atomic_path", "progress"),
    *("DepthPoints", "ray_box", "sample_surface", "slab_intervals", "unproject_views"),
}


def test_all_is_the_plugin_authors_surface_and_no_harness_internal() -> None:
    assert set(api.__all__) == PLUGIN_SURFACE
    for internal in ("load_registry", "contract_problems", "LoadError", "analytic_captures", "write_json"):
        assert not hasattr(api, internal), internal


def test_star_import_gives_the_contract() -> None:
    namespace: dict[str, object] = {}
    exec("from repbench.core import *", namespace)
    wanted = {"Representation", "RepParams", "param", "hookimpl", "Registry", "CaptureSet", "Camera"}
    wanted |= {"GroundTruth", "Renderable", "HasSurface", "Distance", "check_points", "InputError"}
    wanted |= {"ParamError", "atomic_path", "progress", "RateDistortion", "Profiles"}
    assert wanted <= set(namespace)


def _repbench_imports(path: Path) -> list[ast.stmt]:
    tree = ast.parse(path.read_text())
    out: list[ast.stmt] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            names = [node.module or ""]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        if any(n.split(".")[0] == "repbench" for n in names):
            out.append(node)
    return out


def test_the_example_plugin_needs_one_import_line() -> None:
    imports = _repbench_imports(HULL)
    assert len(imports) == 1, [ast.unparse(n) for n in imports]
    [node] = imports
    assert isinstance(node, ast.ImportFrom) and node.module == "repbench.core"
    assert {a.name for a in node.names} <= set(api.__all__)
