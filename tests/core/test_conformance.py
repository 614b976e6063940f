"""Every registered plugin, built-in or third-party, runs the conformance suite."""

from __future__ import annotations

import pytest

from repbench.core.conformance import ConformanceSuite
from repbench.core.registry import load_registry
from repbench.core.representation import Representation

_REGISTRY = load_registry()


@pytest.mark.parametrize(
    "name",
    _REGISTRY.names() or [pytest.param("none", marks=pytest.mark.skip(reason="no plugins registered"))],
)
class TestRegisteredPlugins(ConformanceSuite):
    @pytest.fixture
    def rep_cls(self, name: str) -> type[Representation]:
        return _REGISTRY.get(name)


def test_builtin_plugins_all_load() -> None:
    # a built-in plugin that fails to import is a bug here, not a third-party problem
    assert [e.error for e in _REGISTRY.errors] == []
