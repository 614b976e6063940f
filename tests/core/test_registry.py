"""The registry: entry points, the registrar hook, load errors, and a real third-party plugin."""

from __future__ import annotations

import importlib.metadata
import json
import sys
import types
from pathlib import Path

import pytest
from _mistake_plugins import BadDefault, GoodBall, UnboundedParam
from click.testing import CliRunner

from repbench.cli.main import main
from repbench.core.conformance import ConformanceSuite
from repbench.core.errors import InputError
from repbench.core.hookspecs import hookimpl
from repbench.core.registry import ENTRY_POINT_GROUP, Registry, load_registry, misspelled_groups

THIRDPARTY = Path(__file__).parents[1] / "thirdparty" / "repbench_hull" / "src"


@pytest.fixture
def fake_entry_points(monkeypatch: pytest.MonkeyPatch):
    """Add entry points (to the `repbench` group unless told), as an installed distribution would."""
    monkeypatch.syspath_prepend(str(THIRDPARTY))
    extra: list[importlib.metadata.EntryPoint] = []
    real = importlib.metadata.entry_points

    def entry_points(**kw):  # type: ignore[no-untyped-def]
        # with no selection Python 3.11 returns its deprecated dict of groups: flatten it
        eps = real(**kw) if kw else [e for d in importlib.metadata.distributions() for e in d.entry_points]
        mine = [e for e in extra if "group" not in kw or e.group == kw["group"]]
        return importlib.metadata.EntryPoints([*eps, *mine])

    monkeypatch.setattr(importlib.metadata, "entry_points", entry_points)

    def add(name: str, value: str, group: str = ENTRY_POINT_GROUP) -> None:
        extra.append(importlib.metadata.EntryPoint(name=name, value=value, group=group))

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
    assert err.error.startswith("PluginValidationError: unknown hook 'repbench_register_representation'")
    assert err.error.endswith("; did you mean 'repbench_register_representations'?")


@pytest.mark.parametrize("group", ["repbnech", "Repbench", "repbench_"])
def test_a_group_spelt_like_repbench_is_a_load_error(fake_entry_points, group: str) -> None:
    fake_entry_points("convex_hull", "repbench_hull", group=group)
    fake_entry_points("far", "repbench_hull", group="repository")  # not close: not ours to judge
    registry = load_registry()
    assert "convex_hull" not in registry.names()  # never loaded from the wrong group
    [err] = [e for e in registry.errors if e.group != ENTRY_POINT_GROUP]
    assert (err.entry_point, err.value, err.group) == ("convex_hull", "repbench_hull", group)
    assert err.error == (
        f"MisspelledGroup: entry-point group {group!r} is not 'repbench', so this plugin is not "
        f"loaded; rename [project.entry-points.{group}] to [project.entry-points.repbench] and reinstall"
    )
    out = CliRunner().invoke(main, ["list"])
    assert out.exit_code == 1
    assert f"convex_hull (repbench_hull, group {group!r}): MisspelledGroup: " in out.output
    data = json.loads(CliRunner().invoke(main, ["list", "--json", "--allow-errors"]).output)
    assert [e["group"] for e in data["errors"]] == [group]


def test_no_installed_group_is_taken_for_a_misspelling() -> None:
    # this environment's own groups (pytest11, console_scripts, ...) are all unlike repbench
    assert misspelled_groups() == []


@pytest.mark.parametrize(
    ("source", "hint"),
    [
        (
            "def repbench_register_representations(registry):\n    registry.add(object)\n",
            "repbench_register_representations is not decorated with @hookimpl "
            "(from repbench.core import hookimpl)",
        ),
        (
            "from repbench.core import hookimpl\n\n"
            "def repbench_register_representation(registry):\n    pass\n",
            "it defines 'repbench_register_representation': is that meant to be the hook "
            "'repbench_register_representations', with @hookimpl?",
        ),
        (
            "from repbench.core import hookimpl\n\n"
            "@hookimpl\ndef repbench_register_representations(registry):\n    pass\n",
            "its repbench_register_representations ran but called registry.add for nothing",
        ),
    ],
    ids=["no_hookimpl", "unmarked_typo", "adds_nothing"],
)
def test_a_plugin_that_registers_nothing_is_told_why(
    fake_entry_points, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, source: str, hint: str
) -> None:
    (tmp_path / "repbench_silent.py").write_text(source)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "repbench_silent", raising=False)
    fake_entry_points("silent", "repbench_silent")
    [err] = [e for e in load_registry().errors if e.entry_point == "silent"]
    assert err.error.startswith(
        "EmptyPluginError: repbench_silent registered no representation (imported from "
    )
    assert err.error.endswith(f"): {hint}")


def test_unbounded_numbers_and_bad_defaults_are_load_errors_naming_the_field() -> None:
    plugin = types.SimpleNamespace(
        repbench_register_representations=hookimpl(
            lambda registry: [registry.add(cls) for cls in (GoodBall, UnboundedParam, BadDefault)]
        )
    )
    registry = load_registry([plugin], entry_points=False)
    assert registry.names() == ["good_ball"]  # add stops at the first bad class
    [err] = registry.errors
    assert err.error.startswith("TypeError: UnboundedParam.Params.neighbours: an int parameter needs bounds")
    with pytest.raises(TypeError) as info:
        Registry().add(BadDefault)
    # said once: before, each of 3 profiles and 4 preset values repeated it
    assert (
        str(info.value)
        == "BadDefault.Params.neighbours: the default 0 is outside its own bounds (must be >= 1)"
    )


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
