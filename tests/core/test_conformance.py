"""Every registered plugin, built-in or third-party, runs the conformance suite."""

from __future__ import annotations

from pathlib import Path

import pytest

from repbench.core.conformance import ConformanceSuite
from repbench.core.registry import load_registry
from repbench.core.representation import Representation

_REGISTRY = load_registry()

#: built-in plugins whose saved file loses the capture's background colour (a loaded map then
#: renders white where nothing is hit); a known defect, reported, not a rule
KNOWN_BACKGROUND_LOSS = {
    "octree": "the .ot file has no field for the background; a loaded octree renders white",
}


@pytest.mark.parametrize(
    "name",
    _REGISTRY.names() or [pytest.param("none", marks=pytest.mark.skip(reason="no plugins registered"))],
)
class TestRegisteredPlugins(ConformanceSuite):
    @pytest.fixture
    def rep_cls(self, name: str) -> type[Representation]:
        return _REGISTRY.get(name)

    def test_loaded_render_keeps_background(
        self, grey_built: Representation, tmp_path: Path, request: pytest.FixtureRequest
    ) -> None:
        if grey_built.name in KNOWN_BACKGROUND_LOSS:
            # strict: once the plugin keeps its background this XPASSes and fails, so the entry goes
            request.applymarker(pytest.mark.xfail(strict=True, reason=KNOWN_BACKGROUND_LOSS[grey_built.name]))
        super().test_loaded_render_keeps_background(grey_built, tmp_path)


def test_builtin_plugins_all_load() -> None:
    # a built-in plugin that fails to import is a bug here, not a third-party problem
    assert [e.error for e in _REGISTRY.errors] == []
