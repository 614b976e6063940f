"""A minimal viser websocket client: the scene node names a freshly connected browser receives."""

from __future__ import annotations

import base64
import re
import time

import msgspec
import zstandard


def scene_names(url: str, timeout_s: float = 60.0) -> set[str]:
    """Names of the scene nodes the server at `url` (http://host:port) sends a new client,
    read until viser's end-of-replay marker.

    Wire format (viser's `_message_producer`): 8 bytes msgpack length, 8 bytes compressed
    length, zstd-compressed msgpack {"messages": [...]}, then raw binary buffers.
    """
    import viser
    from websockets.sync.client import connect

    names: set[str] = set()
    deadline = time.monotonic() + timeout_s
    ws_url = "ws://" + url.split("://", 1)[1]
    with connect(
        ws_url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None, open_timeout=timeout_s
    ) as ws:  # type: ignore[list-item]
        while time.monotonic() < deadline:
            raw = ws.recv(timeout=max(0.1, deadline - time.monotonic()))
            assert isinstance(raw, bytes)
            size = int.from_bytes(raw[:8], "little")
            packed = int.from_bytes(raw[8:16], "little")
            doc = msgspec.msgpack.decode(
                zstandard.ZstdDecompressor().decompress(raw[16 : 16 + packed], max_output_size=size)
            )
            for message in doc["messages"]:
                if message.get("type") == "ReplayDoneMessage":
                    return names
                name = message.get("name")
                if isinstance(name, str) and name.startswith("/"):
                    names.add(name)
    raise TimeoutError(f"{url}: no end of the scene replay within {timeout_s} s")


def embedded_names(html: str) -> set[str]:
    """Scene node names in a page's embedded scene (viser's serialised recording)."""
    data = re.search(r'window.__VISER_EMBED_DATA__="([^"]+)"', html)
    assert data is not None, "no embedded scene"
    raw = base64.b64decode(data.group(1))
    size = int.from_bytes(raw[:8], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[8:], max_output_size=size)
    head = int.from_bytes(inner[:8], "little")
    doc = msgspec.msgpack.decode(inner[8 : 8 + head])
    return {m["name"] for _, m in doc["messages"] if isinstance(m.get("name"), str)}
