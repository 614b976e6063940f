"""The `gpu` marker's guard: it must skip without a CUDA device and run with one."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import conftest  # tests/conftest.py, on sys.path as pytest imports it
import pytest
import torch


class FakeItem:
    def __init__(self, *marks: str) -> None:
        self.keywords = {m: True for m in marks}
        self.added: list[Any] = []

    def add_marker(self, marker: Any) -> None:
        self.added.append(marker)


def test_guard_calls_the_cuda_check(monkeypatch: pytest.MonkeyPatch) -> None:
    # the nerfacc mistake: `torch.cuda.is_available` without the call is always truthy
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert conftest.cuda_available() is False
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert conftest.cuda_available() is True


@pytest.mark.parametrize("has_cuda", [False, True])
def test_gpu_tests_skip_only_without_cuda(monkeypatch: pytest.MonkeyPatch, has_cuda: bool) -> None:
    monkeypatch.setattr(conftest, "cuda_available", lambda: has_cuda)
    gpu, cpu = FakeItem("gpu"), FakeItem("slow")
    conftest.pytest_collection_modifyitems(SimpleNamespace(), [gpu, cpu])  # type: ignore[arg-type]
    assert cpu.added == []
    if has_cuda:
        assert gpu.added == []
    else:
        [mark] = gpu.added
        assert mark.mark.name == "skip" and "CUDA" in mark.mark.kwargs["reason"]


@pytest.mark.gpu
def test_tiny_nerf_trains_on_cuda(sphere_captures) -> None:  # type: ignore[no-untyped-def]
    from repbench.plugins.tiny_nerf.plugin import TinyNeRFMap

    rep = TinyNeRFMap(TinyNeRFMap.profile_params("smoke").replace(device="cuda"))
    rep.build(sphere_captures)
    assert rep.build_info()["status"] in ("ok", "collapsed")
