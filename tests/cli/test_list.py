"""`repbench list`: exit 1 when a plugin failed to load, with its error; --allow-errors; --json."""

from __future__ import annotations

import importlib.metadata
import json
from collections.abc import Callable

import pytest
from click.testing import CliRunner

from repbench.cli.main import main
from repbench.core.registry import ENTRY_POINT_GROUP

BROKEN = "repbench_no_such_module_xyz"


@pytest.fixture
def broken_entry_point(monkeypatch: pytest.MonkeyPatch) -> None:
    """An installed entry point `broken` whose module does not exist (an import error)."""
    real: Callable[..., importlib.metadata.EntryPoints] = importlib.metadata.entry_points
    extra = importlib.metadata.EntryPoint(name="broken", value=BROKEN, group=ENTRY_POINT_GROUP)

    def entry_points(**kw: str) -> importlib.metadata.EntryPoints:
        eps = real(**kw)
        if kw.get("group") == ENTRY_POINT_GROUP:
            return importlib.metadata.EntryPoints([*eps, extra])
        return eps

    monkeypatch.setattr(importlib.metadata, "entry_points", entry_points)


def test_list_exits_0_when_every_plugin_loads() -> None:
    out = CliRunner().invoke(main, ["list"])
    assert out.exit_code == 0, out.output
    assert "point_cloud  (point_cloud" in out.output
    assert "failed to load" not in out.output


@pytest.mark.usefixtures("broken_entry_point")
def test_list_exits_1_and_prints_the_load_error() -> None:
    out = CliRunner().invoke(main, ["list"])
    assert out.exit_code == 1
    assert "point_cloud  (point_cloud" in out.stdout  # the others are still listed
    assert f"broken ({BROKEN}): ModuleNotFoundError" in out.stdout
    assert out.stderr.startswith("error: 1 plugin failed to load (exit 1; --allow-errors to exit 0):")
    assert f"broken ({BROKEN}): ModuleNotFoundError" in out.stderr


@pytest.mark.usefixtures("broken_entry_point")
def test_list_no_errors_still_exits_1_with_the_reason_on_stderr() -> None:
    out = CliRunner().invoke(main, ["list", "--no-errors"])
    assert out.exit_code == 1
    assert BROKEN not in out.stdout
    assert f"broken ({BROKEN})" in out.stderr


@pytest.mark.usefixtures("broken_entry_point")
def test_allow_errors_lists_the_error_and_exits_0() -> None:
    out = CliRunner().invoke(main, ["list", "--allow-errors"])
    assert out.exit_code == 0, out.output
    assert f"broken ({BROKEN}): ModuleNotFoundError" in out.stdout
    assert out.stderr == ""


@pytest.mark.usefixtures("broken_entry_point")
def test_list_json_holds_the_errors_and_the_exit_status_is_1() -> None:
    out = CliRunner().invoke(main, ["list", "--json"])
    assert out.exit_code == 1
    data = json.loads(out.stdout)  # stdout stays pure JSON: the message goes to stderr
    [err] = data["errors"]
    assert err["entry_point"] == "broken" and err["value"] == BROKEN
    assert err["error"].startswith("ModuleNotFoundError")
    assert "point_cloud" in [p["name"] for p in data["plugins"]]
    assert (
        json.loads(CliRunner().invoke(main, ["list", "--json", "--allow-errors"]).stdout)["errors"]
        == data["errors"]
    )
