"""Validation of OctoMap files (`.bt` binary, `.ot` ColorOcTree) before OctoMap's reader sees them.

OctoMap's `OcTree::readBinary` trusts its input: its node reader recurses once per inner-node
flag, so a valid header followed by 0xFF bytes (every child "has children") recurses until the
C++ stack overflows and the interpreter dies with SIGSEGV. This module parses the same format
in Python, bounded and iteratively, and refuses anything OctoMap would not read back as a
well-formed tree, so that `octomap.OcTree.readBinary` only ever sees a stream it can read.

The format (OctoMap's `AbstractOcTree::readHeader` and `OccupancyOcTreeBase::readBinaryNode`):

    # Octomap OcTree binary file         first line, exactly this prefix
    # ... more comment lines ...
    id OcTree
    size <number of nodes, root included>
    res <leaf edge in metres>
    data
    <tree bytes>

The tree is written depth first, pre-order: each inner node is 2 bytes holding 2 bits per
child (children 0-3 in the first byte, 4-7 in the second, child i at bits 2i and 2i+1 of the
16-bit little-endian word): 00 no child (unknown), 01 (bit 2i set) free leaf, 10 occupied
leaf, 11 inner node, whose own 2 bytes follow after its earlier siblings' subtrees. The root
is depth 0 and leaves are at most depth 16 (OctoMap's fixed tree depth), so an inner node
never sits deeper than 15.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from repbench.core.errors import InputError

BT_MAGIC = b"# Octomap OcTree binary file"
#: OctoMap's fixed tree depth: leaves at depth <= 16, inner nodes at depth <= 15
TREE_DEPTH = 16
#: the header is a few short lines; more than this is not a .bt header
MAX_HEADER_BYTES = 4096
#: the smallest and largest leaf edge accepted, metres (a micrometre to a kilometre)
MIN_RES, MAX_RES = 1e-6, 1e3


@dataclass(frozen=True)
class BtHeader:
    """The parsed header of a `.bt` file.

    Attributes:
        tree_id: the `id` field (always "OcTree" here). size: node count, root included.
        resolution: leaf edge in metres. data_offset: where the tree bytes start.
    """

    tree_id: str
    size: int
    resolution: float
    data_offset: int


def _lut() -> tuple[np.ndarray, np.ndarray]:
    """Per 16-bit flag word: (children present, inner children), for the walk."""
    word = np.arange(1 << 16, dtype=np.int64)
    pairs = (word[:, None] >> (2 * np.arange(8))) & 3  # (65536, 8) child codes
    return (pairs != 0).sum(1), (pairs == 3).sum(1)


_PRESENT, _INNER = _lut()


def parse_header(data: bytes, name: str, tree_id: str = "OcTree") -> BtHeader:
    """Read the header fields as OctoMap's `readHeader` does, with bounds.

    Args:
        data: the whole file. name: the file name for messages.

    Raises:
        InputError: no magic line, no `data` line within MAX_HEADER_BYTES, a missing or
            malformed `id`, `size` or `res`, a tree type other than OcTree, or a value out
            of range.
    """
    if not data.startswith(BT_MAGIC):
        raise InputError(f"{name}: not an OctoMap binary (.bt) file (no '{BT_MAGIC.decode()}' line)")
    fields: dict[str, str] = {}
    pos = 0
    while True:
        end = data.find(b"\n", pos, MAX_HEADER_BYTES)
        if end < 0:
            raise InputError(f"{name}: .bt header has no 'data' line in its first {MAX_HEADER_BYTES} bytes")
        line = data[pos:end].decode("ascii", "replace").strip()
        pos = end + 1
        if line == "data":
            break
        if not line or line.startswith("#"):
            continue
        key, _, value = line.partition(" ")
        fields[key] = value.strip()
    for key in ("id", "size", "res"):
        if key not in fields:
            raise InputError(f"{name}: .bt header has no '{key}' line")
    if fields["id"] != tree_id:
        raise InputError(f"{name}: OctoMap header id is {fields['id']!r}; only {tree_id!r} is read here")
    size = _int_field(fields["size"], name)
    res = _res_field(fields["res"], name)
    return BtHeader(fields["id"], size, res, pos)


def _int_field(text: str, name: str) -> int:
    if not text.isdigit():
        raise InputError(f"{name}: .bt header size {text!r} is not a non-negative integer")
    return int(text)


def _res_field(text: str, name: str) -> float:
    try:
        res = float(text)
    except ValueError:
        raise InputError(f"{name}: .bt header res {text!r} is not a number") from None
    if not (math.isfinite(res) and MIN_RES <= res <= MAX_RES):
        raise InputError(f"{name}: .bt header res {text!r} must be in [{MIN_RES:g}, {MAX_RES:g}] metres")
    return res


def check_tree(data: bytes, header: BtHeader, name: str) -> None:
    """Walk the tree bytes iteratively and check them against the header and the file length.

    Each inner node costs 2 bytes, so the walk visits at most len(data) / 2 nodes and never
    recurses. It stops at the first problem.

    Raises:
        InputError: the tree is truncated, has an inner node below depth 15, has a node
            count other than the header's `size`, or is followed by trailing bytes.
    """
    body = memoryview(data)[header.data_offset :]
    if header.size == 0:
        if len(body):
            raise InputError(f"{name}: .bt header says size 0 but {len(body)} tree bytes follow")
        return
    # each inner node holds at least one child, so the header's size bounds the node count:
    # a tree of `size` nodes has at most size - 1 inner nodes below the root, 2 bytes each
    if len(body) > 2 * header.size:
        raise InputError(f"{name}: .bt has {len(body)} tree bytes, more than its size {header.size} allows")
    pos, count = 0, 1
    stack = [0]  # depths of the inner nodes whose flag bytes are still to come, in file order
    while stack:
        depth = stack.pop()
        if pos + 2 > len(body):
            raise InputError(f"{name}: .bt tree is truncated at byte {header.data_offset + pos}")
        word = body[pos] | (body[pos + 1] << 8)
        pos += 2
        inner = int(_INNER[word])
        if inner and depth + 1 >= TREE_DEPTH:
            raise InputError(f"{name}: .bt tree has an inner node deeper than OctoMap's {TREE_DEPTH} levels")
        count += int(_PRESENT[word])
        if count > header.size:
            raise InputError(f"{name}: .bt tree has more nodes than its header's size {header.size}")
        stack.extend([depth + 1] * inner)
    if count != header.size:
        raise InputError(f"{name}: .bt tree has {count} nodes, its header says {header.size}")
    if pos != len(body):
        raise InputError(f"{name}: .bt has {len(body) - pos} bytes after its tree")


def validate_bt(data: bytes, name: str) -> BtHeader:
    """`parse_header` then `check_tree`: a file that passes is safe for `OcTree.readBinary`."""
    header = parse_header(data, name)
    check_tree(data, header, name)
    return header


# ---------------------------------------------------------------------------------- .ot files
OT_MAGIC = b"# Octomap OcTree file"
#: bytes per node of a ColorOcTree `.ot` stream: float log-odds, 3 colour bytes, child bits
OT_NODE_BYTES = 8


def validate_ot(data: bytes, name: str) -> BtHeader:
    """Check a ColorOcTree `.ot` file before `octomap.ColorOcTree.read` sees it.

    The full format (`AbstractOcTree::write`, `ColorOcTreeNode::writeData`) has the same
    header lines as `.bt` under its own first line, id `ColorOcTree`, then every node depth
    first, pre-order: float32 log-odds, uchar r, g, b, and one byte with bit i set when child
    i follows. So the body is exactly OT_NODE_BYTES x size, and an iterative walk checks the
    child bits against the size and OctoMap's depth (OctoMap's reader recurses on them).

    Raises:
        InputError: wrong magic or id, a body length other than 8 x size, a node deeper than
            16 levels, or a node count other than the header's.
    """
    if not data.startswith(OT_MAGIC) or data.startswith(BT_MAGIC):
        raise InputError(f"{name}: not an OctoMap .ot file (no '{OT_MAGIC.decode()}' line)")
    header = parse_header(BT_MAGIC + data[len(OT_MAGIC) :], name, tree_id="ColorOcTree")
    offset = header.data_offset - len(BT_MAGIC) + len(OT_MAGIC)
    body = memoryview(data)[offset:]
    if len(body) != OT_NODE_BYTES * header.size:
        raise InputError(
            f"{name}: .ot header says {header.size} nodes ({OT_NODE_BYTES * header.size} bytes), "
            f"the file has {len(body)} tree bytes"
        )
    if header.size:
        _walk_ot(body, header.size, name)
    return BtHeader(header.tree_id, header.size, header.resolution, offset)


def _walk_ot(body: memoryview, size: int, name: str) -> None:
    children = np.frombuffer(body, np.uint8)[OT_NODE_BYTES - 1 :: OT_NODE_BYTES]
    counts = np.unpackbits(children[:, None], axis=1).sum(1)
    stack = [0]  # depths of the nodes still to read, in file order
    node = 0
    while stack:
        depth = stack.pop()
        if node >= size:
            raise InputError(f"{name}: .ot tree has more nodes than its header's size {size}")
        n = int(counts[node])
        if n and depth >= TREE_DEPTH:
            raise InputError(f"{name}: .ot tree has a node deeper than OctoMap's {TREE_DEPTH} levels")
        node += 1
        stack.extend([depth + 1] * n)
    if node != size:
        raise InputError(f"{name}: .ot tree has {node} nodes, its header says {size}")
