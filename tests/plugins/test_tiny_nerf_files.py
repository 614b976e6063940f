"""tiny_nerf files that declare huge sizes are refused before anything is allocated (issue 10)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch
from neural_files import first_camera_width, rewrite, set_json

from repbench.core.captures import CaptureSet
from repbench.core.errors import InputError
from repbench.plugins.tiny_nerf.plugin import TinyNeRFMap


@pytest.fixture(scope="module")
def saved(sphere_captures: CaptureSet, tmp_path_factory: pytest.TempPathFactory) -> Path:
    rep = TinyNeRFMap(TinyNeRFMap.profile_params("smoke").replace(iterations=2))
    rep.build(sphere_captures)
    return rep.save(tmp_path_factory.mktemp("nerf") / "map.safetensors")


def _widen_first_layer(tensors: dict[str, torch.Tensor]) -> None:
    k = next(k for k in tensors if k.endswith("weight"))
    tensors[k] = torch.zeros(tensors[k].shape[0], tensors[k].shape[1] + 6)


@pytest.mark.parametrize(
    ("meta_edit", "tensor_edit", "match"),
    [
        (set_json("params", "num_freqs", 300_000), None, "num_freqs"),
        (set_json("params", "samples_per_ray", 10**9), None, "samples_per_ray"),
        (set_json("params", "hull_resolution", 10**6), None, "hull_resolution"),
        (lambda m: m.update(num_freqs="300000"), None, "num_freqs"),
        (set_json("scene", "grid_shape", [100_000, 100_000, 100_000]), None, "grid_shape"),
        (set_json("scene", "lo", [0, 0, "x"]), None, "tiny_nerf|lo"),
        (first_camera_width, None, "100000"),
        (None, _widen_first_layer, "do not match the params"),
        (None, lambda t: t.pop("hull_grid_bits"), "do not match the params"),
    ],
)
def test_declared_sizes_refused(
    saved: Path, tmp_path: Path, meta_edit: Any, tensor_edit: Any, match: str
) -> None:
    bad = rewrite(saved, tmp_path / "bad.safetensors", meta_edit, tensor_edit)
    with pytest.raises(InputError, match=match) as err:
        TinyNeRFMap.load(bad)
    assert "bad.safetensors" in str(err.value)


def test_untouched_rewrite_loads(saved: Path, tmp_path: Path) -> None:
    same = rewrite(saved, tmp_path / "same.safetensors")
    assert TinyNeRFMap.load(same).params == TinyNeRFMap.load(saved).params


def test_bf16_metadata_is_json(saved: Path, tmp_path: Path) -> None:
    """The "bf16" entry is JSON like its siblings; the "True" / "False" of earlier files still read."""
    from safetensors import safe_open

    with safe_open(str(saved), framework="pt") as f:
        written = f.metadata()["bf16"]
    assert written in ("true", "false")
    for old, want in (("True", True), ("False", False), ("true", True), ("false", False)):
        path = rewrite(saved, tmp_path / f"{old}.safetensors", lambda m, v=old: m.update(bf16=v))
        assert TinyNeRFMap.load(path).bf16 is want
    bad = rewrite(saved, tmp_path / "bad.safetensors", lambda m: m.update(bf16="yes"))
    with pytest.raises(InputError, match="bf16 'yes'"):
        TinyNeRFMap.load(bad)
