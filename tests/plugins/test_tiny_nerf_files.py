"""tiny_nerf files that declare huge sizes are refused before anything is allocated (issue 10)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
import torch

from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.plugins.tiny_nerf.plugin import TinyNeRFMap


@pytest.fixture(scope="module")
def saved(sphere_captures: CaptureSet, tmp_path_factory: pytest.TempPathFactory) -> Path:
    rep = TinyNeRFMap(TinyNeRFMap.profile_params("smoke").replace(iterations=2))
    rep.build(sphere_captures)
    return rep.save(tmp_path_factory.mktemp("nerf") / "map.safetensors")


def _rewrite(src: Path, dst: Path, meta_edit: Any = None, tensor_edit: Any = None) -> Path:
    from safetensors import safe_open
    from safetensors.torch import save_file

    with safe_open(str(src), framework="pt") as f:
        meta = dict(f.metadata())
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118
    if meta_edit:
        meta_edit(meta)
    if tensor_edit:
        tensor_edit(tensors)
    save_file(tensors, str(dst), metadata=meta)
    return dst


def _set_param(name: str, value: Any) -> Any:
    def edit(meta: dict[str, str]) -> None:
        params = json.loads(meta["params"])
        params[name] = value
        meta["params"] = json.dumps(params)

    return edit


def _set_scene(name: str, value: Any) -> Any:
    def edit(meta: dict[str, str]) -> None:
        scene = json.loads(meta["scene"])
        scene[name] = value
        meta["scene"] = json.dumps(scene)

    return edit


def _set_camera_width(meta: dict[str, str]) -> None:
    cams = json.loads(meta["cameras"])
    cams[0]["width"] = 100_000
    meta["cameras"] = json.dumps(cams)


def _widen_first_layer(tensors: dict[str, torch.Tensor]) -> None:
    k = next(k for k in tensors if k.endswith("weight"))
    tensors[k] = torch.zeros(tensors[k].shape[0], tensors[k].shape[1] + 6)


@pytest.mark.parametrize(
    ("meta_edit", "tensor_edit", "match"),
    [
        (_set_param("num_freqs", 300_000), None, "num_freqs"),
        (_set_param("samples_per_ray", 10**9), None, "samples_per_ray"),
        (_set_param("hull_resolution", 10**6), None, "hull_resolution"),
        (lambda m: m.update(num_freqs="300000"), None, "num_freqs"),
        (_set_scene("grid_shape", [100_000, 100_000, 100_000]), None, "grid_shape"),
        (_set_scene("lo", [0, 0, "x"]), None, "tiny_nerf|lo"),
        (_set_camera_width, None, "100000"),
        (None, _widen_first_layer, "do not match the config"),
        (None, lambda t: t.pop("hull_grid_bits"), "do not match the config"),
    ],
)
def test_declared_sizes_refused(
    saved: Path, tmp_path: Path, meta_edit: Any, tensor_edit: Any, match: str
) -> None:
    bad = _rewrite(saved, tmp_path / "bad.safetensors", meta_edit, tensor_edit)
    with pytest.raises(InputError, match=match) as err:
        TinyNeRFMap.load(bad)
    assert "bad.safetensors" in str(err.value)


def test_untouched_rewrite_loads(saved: Path, tmp_path: Path) -> None:
    same = _rewrite(saved, tmp_path / "same.safetensors")
    assert TinyNeRFMap.load(same).p == TinyNeRFMap.load(saved).p
