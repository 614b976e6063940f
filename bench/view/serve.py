"""The local viser server of `repbench view`: a free port, the URL, a clean stop on Ctrl-C."""

from __future__ import annotations

import contextlib
import errno
import io
import socket
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from repbench.bench.view.scene import Drawn, add_gui, draw
from repbench.bench.view.sources import ViewSource
from repbench.core.errors import InputError

#: ports tried after a busy one before giving up
PORT_TRIES = 100


def port_is_free(host: str, port: int) -> bool:
    """Whether a TCP server could listen on (host, port) now."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        try:
            sock.bind((host, port))
        except OSError as exc:
            if exc.errno in (errno.EADDRNOTAVAIL, errno.EAFNOSUPPORT):
                raise InputError(f"--host {host}: not an address of this machine ({exc.strerror})") from None
            return False
    return True


def free_port(host: str, port: int) -> int:
    """`port` if it is free, else the next free one above it.

    Raises:
        InputError: a port outside 1..65535, or none free among `PORT_TRIES` after it.
    """
    if not 1 <= port <= 65535:
        raise InputError(f"--port {port}: choose a TCP port in 1..65535")
    for candidate in range(port, min(port + PORT_TRIES, 65536)):
        if port_is_free(host, candidate):
            return candidate
    raise InputError(f"--port {port}: it and the {PORT_TRIES - 1} ports after it are all in use")


def _new_server(host: str, port: int) -> Any:
    import viser

    # viser prints a banner with its own URL even when not verbose: the command prints its own
    # line (and an export's private server has no URL worth printing)
    with contextlib.redirect_stdout(io.StringIO()):
        return viser.ViserServer(host=host, port=port, verbose=False)


def _quiet_stop(server: Any) -> None:
    # viser prints "Server stopped" on stdout: keep stdout for the command's own output
    with contextlib.redirect_stdout(io.StringIO()):
        server.stop()


@contextlib.contextmanager
def local_server(host: str = "127.0.0.1", port: int = 0) -> Iterator[Any]:
    """A viser server (port 0: one the OS picks), stopped on leaving the block."""
    server = _new_server(host, port)
    try:
        yield server
    finally:
        _quiet_stop(server)


@dataclass
class Served:
    """A running view: the server, its URL, what was drawn and the port first asked for."""

    server: Any
    url: str
    drawn: Drawn
    asked_port: int

    @property
    def port(self) -> int:
        return int(self.server.get_port())

    def stop(self) -> None:
        _quiet_stop(self.server)


def start(source: ViewSource, host: str = "127.0.0.1", port: int = 8080) -> Served:
    """Serve `source` on `port`, or on the next free port when it is taken.

    Raises:
        InputError: a bad host or port, or no free port near it.
    """
    chosen = free_port(host, port)
    server = _new_server(host, chosen)
    try:
        drawn = draw(server, source)
        add_gui(server, source, drawn)
    except BaseException:
        _quiet_stop(server)
        raise
    shown_host = "localhost" if host in ("0.0.0.0", "127.0.0.1", "::") else host
    url = f"http://{shown_host}:{server.get_port()}"
    return Served(server, url, drawn, port)


def serve_until_interrupted(served: Served, wait: Callable[[], None] | None = None) -> None:
    """Block until Ctrl-C (SIGINT) or `wait` returns, then stop the server."""
    try:
        if wait is not None:
            wait()
        else:
            threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        served.stop()
