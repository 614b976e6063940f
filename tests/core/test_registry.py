"""The registry: entry points, the registrar hook, load errors, and a real third-party plugin."""

from __future__ import annotations

import importlib.metadata
import json
import sys
import types
from pathlib import Path

import pytest
from click.testing import CliRunner

from repbench.cli.main import main
from repbench.core.conformance import ConformanceSuite
from repbench.core.errors import InputError
from repbench.core.hookspecs import hookimpl
from repbench.core.registry import ENTRY_POINT_GROUP, Registry, load_registry

THIRDPARTY = Path(__file__).parents[1] / "thirdparty" / "repbench_hull" / "src"


@pytest.fixture
def fake_entry_points(monkeypatch: pytest.MonkeyPatch):
    """Add entry points to the `repbench` group, as an installed distribution would."""
    monkeypatch.syspath_prepend(str(THIRDPARTY))
    extra: list[importlib.metadata.EntryPoint] = []
    real = importlib.metadata.entry_points

    def entry_points(**kw):  # type: ignore[no-untyped-def]
        eps = real(**kw)
        if kw.get("group") == ENTRY_POINT_GROUP:
            return importlib.metadata.EntryPoints([*eps, *extra])
        return eps

    monkeypatch.setattr(importlib.metadata, "entry_points", entry_points)

    def add(name: str, value: str) -> None:
        extra.append(importlib.metadata.EntryPoint(name=name, value=value, group=ENTRY_POINT_GROUP))

    return add


def test_third_party_plugin_is_registered_and_listed(fake_entry_points) -> None:
    fake_entry_points("convex_hull", "repbench_hull")
    registry = load_registry()
    assert registry.get("convex_hull").__module__ == "repbench_hull"
    assert registry.sources["convex_hull"] == "convex_hull"
    out = CliRunner().invoke(main, ["list"])
    assert out.exit_code == 0, out.output
    assert "convex_hull  (convex_hull)" in out.output
    assert "max_points: int = 20000  [>= 4]" in out.output
    data = json.loads(CliRunner().invoke(main, ["list", "--json"]).output)
    hull = next(p for p in data["plugins"] if p["name"] == "convex_hull")
    assert hull["params"] == [
        {
            "name": "max_points",
            "type": "int",
            "default": 20000,
            "doc": "Depth points kept (evenly strided) before the hull.",
            "constraint": ">= 4",
        }
    ]
    assert {"query", "render", "surface_points"} <= set(hull["capabilities"])
    assert "distance" not in hull["capabilities"]


def test_broken_plugin_is_listed_with_its_error_and_others_load(fake_entry_points) -> None:
    fake_entry_points("convex_hull", "repbench_hull")
    fake_entry_points("broken", "repbench_no_such_module_xyz")
    registry = load_registry()
    assert "convex_hull" in registry.names()
    [err] = [e for e in registry.errors if e.entry_point == "broken"]
    assert err.error.startswith("ModuleNotFoundError") and "repbench_no_such_module_xyz" in err.error
    out = CliRunner().invoke(main, ["list"])
    assert out.exit_code == 1  # a plugin failed to load (--allow-errors exits 0)
    assert (
        "plugins that failed to load:" in out.output and "broken (repbench_no_such_module_xyz)" in out.output
    )


def test_entry_point_that_registers_nothing_is_a_load_error(
    fake_entry_points, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # the trap of a source folder named like the package: imported as an empty namespace package
    (tmp_path / "repbench_ghost").mkdir()
    monkeypatch.syspath_prepend(str(tmp_path))
    fake_entry_points("ghost", "repbench_ghost")
    fake_entry_points("convex_hull", "repbench_hull")
    registry = load_registry()
    assert "convex_hull" in registry.names()
    [err] = [e for e in registry.errors if e.entry_point == "ghost"]
    assert err.error.startswith("EmptyPluginError: repbench_ghost registered no representation")
    assert "namespace package" in err.error and str(tmp_path / "repbench_ghost") in err.error


def test_misspelled_hook_is_rejected() -> None:
    typo = types.ModuleType("typo_plugin")

    @hookimpl
    def repbench_register_representation(registry):  # type: ignore[no-untyped-def]  # missing "s"
        raise AssertionError("must not be called")

    typo.repbench_register_representation = repbench_register_representation  # type: ignore[attr-defined]
    registry = load_registry([typo], entry_points=False)
    [err] = registry.errors
    assert "repbench_register_representation" in err.error and err.error.startswith("PluginValidationError")


def test_duplicate_names_and_bad_classes_are_errors(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(THIRDPARTY))
    import repbench_hull

    class Twin(repbench_hull.ConvexHull):
        pass

    dup = types.SimpleNamespace(
        repbench_register_representations=hookimpl(lambda registry: registry.add(Twin))
    )
    bad = types.SimpleNamespace(
        repbench_register_representations=hookimpl(lambda registry: registry.add(int))
    )
    registry = load_registry([repbench_hull, dup, bad], entry_points=False)
    assert registry.names() == ["convex_hull"]
    assert len(registry.errors) == 2
    assert "already registered" in registry.errors[0].error
    assert "is not a Representation subclass" in registry.errors[1].error


def test_unknown_name_lists_the_available_ones() -> None:
    registry = Registry()
    with pytest.raises(InputError, match=r"unknown plugin 'nope'; available: \(none\)"):
        registry.get("nope")


def test_no_plugin_manager_at_import_time() -> None:
    # importing the package must not load entry points (datasette's mistake)
    code = "import repbench.core.registry, repbench.cli.main, sys; print('repbench_hull' in sys.modules)"
    import subprocess

    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


sys.path.insert(0, str(THIRDPARTY))
from repbench_hull import ConvexHull  # noqa: E402

sys.path.remove(str(THIRDPARTY))


class TestThirdPartyConformance(ConformanceSuite):
    """The suite an outside author runs on their own plugin."""

    representation = ConvexHull
