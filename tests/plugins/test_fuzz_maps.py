"""Fuzzing every plugin's map file (issue 10): each mutation loads (and then answers a query and
a render) or is refused with InputError; never another exception, a crash, or an allocation
above `loadcheck.MEMORY_LIMIT` (1 GiB over the libraries' footprint, an RLIMIT_DATA in the
child process that runs the loads).

Mutations, all deterministic (seeded): truncations at a spread of lengths, single and multiple
bit flips in the header and in the body, and the format's size fields set far beyond the file
(PLY element counts, the voxel grid's dims, the .bt size and res, the safetensors header
length and the NeRF's metadata sizes). Every plugin's files go through one child process, so
the suite costs five interpreter starts.
"""

from __future__ import annotations

import json
import re
import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from loadcheck import load_in_child

from repbench.core.captures import CaptureSet
from repbench.core.registry import load_registry

PLUGINS = ("point_cloud", "poisson_mesh", "voxel_carving", "octree", "tiny_nerf")
TRUNCATIONS = 8
FLIPS = 16
SEED = 0

Mutation = Callable[[bytes], bytes]


def _header_end(data: bytes) -> int:
    for marker in (b"end_header\n", b"\ndata\n"):
        i = data.find(marker)
        if i >= 0:
            return i + len(marker)
    return 8 + struct.unpack("<Q", data[:8])[0] if len(data) >= 8 else 0  # safetensors


def generic_mutations(data: bytes, rng: np.random.Generator) -> dict[str, bytes]:
    """Truncations and bit flips anywhere, in the header, and in the body."""
    out: dict[str, bytes] = {"empty": b"", "intact": data}
    for k, n in enumerate(np.unique(np.linspace(1, len(data) - 1, TRUNCATIONS).astype(int))):
        out[f"trunc{k}"] = data[:n]
    head = min(_header_end(data), len(data))
    for k in range(FLIPS):
        buf = bytearray(data)
        where = k % 3  # anywhere, header, body
        lo, hi = [(0, len(data)), (0, max(head, 1)), (min(head, len(data) - 1), len(data))][where]
        for _ in range(1 + k // 4):  # 1 to 4 flipped bits
            i = int(rng.integers(lo, hi))
            buf[i] ^= 1 << int(rng.integers(0, 8))
        out[f"flip{k}"] = bytes(buf)
    return out


def _sub(pattern: bytes, repl: bytes) -> Mutation:
    return lambda d: re.sub(pattern, repl, d, count=1)


PLY_FIELDS: dict[str, Mutation] = {
    "vertex_huge": _sub(rb"element vertex \d+", b"element vertex 1000000000000"),
    "vertex_zero": _sub(rb"element vertex \d+", b"element vertex 0"),
    "vertex_plus1": lambda d: re.sub(
        rb"element vertex (\d+)", lambda m: b"element vertex %d" % (int(m.group(1)) + 1), d, count=1
    ),
    "face_huge": _sub(rb"element face \d+", b"element face 99999999999"),
    "format_ascii": _sub(rb"binary_little_endian", b"ascii"),
    "format_big": _sub(rb"binary_little_endian", b"binary_big_endian"),
    "dims_huge": _sub(rb"comment dims \d+ \d+ \d+", b"comment dims 100000 100000 100000"),
    "dims_1500": _sub(rb"comment dims \d+ \d+ \d+", b"comment dims 1500 1500 1500"),
    # past Python's 4300-digit int-string limit (a ValueError from int(), not an InputError)
    "dims_5000_digits": _sub(rb"comment dims \d+ \d+ \d+", b"comment dims " + b"9" * 5000 + b" 1 1"),
    "face_zero": _sub(rb"element face \d+", b"element face 0"),
    "no_end_header": _sub(rb"end_header", b"end_headex"),
    "list_int_count": _sub(rb"property list uchar int", b"property list int int"),
}
BT_FIELDS: dict[str, Mutation] = {
    "size_huge": _sub(rb"size \d+", b"size 99999999999999999999"),
    "size_zero": _sub(rb"size \d+", b"size 0"),
    "res_tiny": _sub(rb"res [^\n]+", b"res 1e-300"),
    "res_huge": _sub(rb"res [^\n]+", b"res 1e300"),
    "ff_tail": lambda d: d[: d.index(b"\ndata\n") + 6] + b"\xff" * 200_000,
    "id": _sub(rb"id OcTree", b"id ColorOcTree"),
}


def _safetensors_meta(edit: Callable[[dict[str, str]], None]) -> Mutation:
    def mutate(data: bytes) -> bytes:
        n = struct.unpack("<Q", data[:8])[0]
        header = json.loads(data[8 : 8 + n])
        edit(header["__metadata__"])
        raw = json.dumps(header).encode()
        raw += b" " * (-len(raw) % 8)
        return struct.pack("<Q", len(raw)) + raw + data[8 + n :]

    return mutate


def _param(name: str, value: object) -> Callable[[dict[str, str]], None]:
    def edit(meta: dict[str, str]) -> None:
        params = json.loads(meta["params"])
        params[name] = value
        meta["params"] = json.dumps(params)

    return edit


def _scene_grid(meta: dict[str, str]) -> None:
    scene = json.loads(meta["scene"])
    scene["grid_shape"] = [1500, 1500, 1500]
    meta["scene"] = json.dumps(scene)


NERF_FIELDS: dict[str, Mutation] = {
    "header_len_huge": lambda d: struct.pack("<Q", 1 << 60) + d[8:],
    "num_freqs": _safetensors_meta(_param("num_freqs", 1_000_000)),
    "samples": _safetensors_meta(_param("samples_per_ray", 10**8)),
    "hull_res": _safetensors_meta(_param("hull_resolution", 10**5)),
    "grid_shape": _safetensors_meta(_scene_grid),
    "meta_num_freqs": _safetensors_meta(lambda m: m.update(num_freqs="300000")),
    "deep_json": _safetensors_meta(lambda m: m.update(history="[" * 100_000 + "]" * 100_000)),
}
FIELDS = {"octree": BT_FIELDS, "tiny_nerf": NERF_FIELDS}


def mutations(plugin: str, data: bytes) -> dict[str, bytes]:
    """Every mutation of one saved file, by name (field edits that do not apply are skipped)."""
    out = generic_mutations(data, np.random.default_rng(SEED))
    for name, mutate in FIELDS.get(plugin, PLY_FIELDS).items():
        changed = mutate(data)
        if changed != data:
            out[name] = changed
    return out


@pytest.fixture(scope="module")
def saved_maps(sphere_captures: CaptureSet, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    registry = load_registry()
    folder = tmp_path_factory.mktemp("maps")
    out = {}
    for plugin in PLUGINS:
        cls = registry.get(plugin)
        params = cls.profile_params("smoke")
        if plugin == "tiny_nerf":
            params = params.replace(iterations=2)
        rep = cls(params)
        rep.build(sphere_captures)
        out[plugin] = rep.save(folder / f"{plugin}{cls.suffix}")
    return out


@pytest.mark.slow
@pytest.mark.parametrize("plugin", PLUGINS)
def test_mutated_maps_load_or_are_refused(plugin: str, saved_maps: dict[str, Path], tmp_path: Path) -> None:
    src = saved_maps[plugin]
    paths = []
    for name, data in mutations(plugin, src.read_bytes()).items():
        path = tmp_path / f"{name}{src.suffix}"
        path.write_bytes(data)
        paths.append(path)
    outcomes = load_in_child(plugin, paths)
    bad = [
        (o.path.name, o.status, o.message[:300]) for o in outcomes if o.status not in ("ok", "input_error")
    ]
    assert not bad, bad
    by_name = {o.path.stem: o for o in outcomes}
    assert by_name["intact"].status == "ok", by_name["intact"]
    assert by_name["empty"].status == "input_error", by_name["empty"]
    refused = [o for o in outcomes if o.status == "input_error"]
    assert all(o.path.name in o.message for o in refused), [
        o.message for o in refused if o.path.name not in o.message
    ]


def test_mutations_are_deterministic_and_distinct() -> None:
    data = bytes(range(256)) * 8
    a = generic_mutations(data, np.random.default_rng(SEED))
    b = generic_mutations(data, np.random.default_rng(SEED))
    assert a == b
    assert len(set(a.values())) == len(a)
