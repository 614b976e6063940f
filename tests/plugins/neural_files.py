"""Hostile-file helpers of the safetensors plugins' tests (tiny_nerf, hash_nerf): rewrite a
saved file with its metadata or tensors edited."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

MetaEdit = Callable[[dict[str, str]], None]


def rewrite(src: Path, dst: Path, meta_edit: Any = None, tensor_edit: Any = None) -> Path:
    """`src` written to `dst` after `meta_edit(metadata)` and `tensor_edit(tensors)`."""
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


def set_json(key: str, name: str, value: Any) -> MetaEdit:
    """A metadata edit: the JSON object under `key` gets `name` = `value`."""

    def edit(meta: dict[str, str]) -> None:
        d = json.loads(meta[key])
        d[name] = value
        meta[key] = json.dumps(d)

    return edit


def first_camera_width(meta: dict[str, str]) -> None:
    """A metadata edit: the first camera 100 000 pixels wide."""
    cams = json.loads(meta["cameras"])
    cams[0]["width"] = 100_000
    meta["cameras"] = json.dumps(cams)
