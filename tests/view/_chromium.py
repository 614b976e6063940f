"""Drive the system chromium headless over the DevTools protocol (websockets, no Playwright).

`open_page(url)` loads a page, waits until `ready_js` evaluates truthy, and returns what the
page's console reported as errors, the value of `result_js`, and a PNG screenshot.
"""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"


@dataclass
class PageResult:
    value: Any
    errors: list[str] = field(default_factory=list)
    png: bytes = b""


class _Session:
    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.next_id = 0
        self.session: str | None = None
        self.errors: list[str] = []

    def _event(self, msg: dict[str, Any]) -> None:
        method, params = msg.get("method"), msg.get("params", {})
        if method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
            self.errors.append(
                " ".join(str(a.get("value", a.get("description", ""))) for a in params["args"])
            )
        elif method == "Runtime.exceptionThrown":
            details = params.get("exceptionDetails", {})
            self.errors.append(str(details.get("exception", {}).get("description") or details.get("text")))
        elif method == "Log.entryAdded" and params.get("entry", {}).get("level") == "error":
            self.errors.append(str(params["entry"].get("text")))

    def call(self, method: str, timeout_s: float = 30.0, **params: Any) -> dict[str, Any]:
        self.next_id += 1
        msg: dict[str, Any] = {"id": self.next_id, "method": method, "params": params}
        if self.session is not None and not method.startswith("Target."):
            msg["sessionId"] = self.session
        self.ws.send(json.dumps(msg))
        deadline = time.monotonic() + timeout_s
        while True:
            reply = json.loads(self.ws.recv(timeout=max(0.1, deadline - time.monotonic())))
            if reply.get("id") == self.next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return dict(reply.get("result", {}))
            self._event(reply)

    def evaluate(self, js: str) -> Any:
        out = self.call("Runtime.evaluate", expression=js, returnByValue=True)
        return out.get("result", {}).get("value")


def open_page(
    url: str,
    profile: Path,
    ready_js: str,
    result_js: str,
    timeout_s: float = 90.0,
    size: tuple[int, int] = (1000, 700),
    accept: Callable[[bytes], bool] | None = None,
) -> PageResult:
    """Load `url` in a fresh headless chromium; wait for `ready_js`; return `result_js`'s value,
    the console errors and a screenshot. Raises TimeoutError when the page never gets ready."""
    from websockets.sync.client import connect

    cmd = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        # WebGL without a GPU: SwiftShader's software renderer
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        f"--user-data-dir={profile}",
        f"--window-size={size[0]},{size[1]}",
        "--remote-debugging-port=0",
        "about:blank",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None
        endpoint = None
        deadline = time.monotonic() + 60
        while endpoint is None and time.monotonic() < deadline:
            line = proc.stderr.readline()
            if not line and proc.poll() is not None:
                raise RuntimeError(f"chromium exited with {proc.returncode} before DevTools started")
            m = re.search(r"DevTools listening on (ws://\S+)", line)
            endpoint = m.group(1) if m else None
        if endpoint is None:
            raise TimeoutError("chromium's DevTools endpoint never appeared")
        with connect(endpoint, max_size=None, open_timeout=30) as ws:
            s = _Session(ws)
            target = s.call("Target.createTarget", url="about:blank")["targetId"]
            s.session = s.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
            for domain in ("Runtime", "Log", "Page"):
                s.call(f"{domain}.enable")
            s.call(
                "Emulation.setDeviceMetricsOverride",
                width=size[0],
                height=size[1],
                deviceScaleFactor=1,
                mobile=False,
            )
            s.call("Page.navigate", url=url)
            deadline = time.monotonic() + timeout_s
            while not s.evaluate(ready_js):
                if time.monotonic() > deadline:
                    raise TimeoutError(
                        f"{url}: not ready within {timeout_s} s ({ready_js}); errors: {s.errors}"
                    )
                time.sleep(0.5)
            value = s.evaluate(result_js)
            # a software renderer on a loaded machine takes a while to draw the scene it received:
            # shoot until `accept` likes the picture or the time is up (the last shot is returned)
            while True:
                time.sleep(2.0)
                shot = s.call("Page.captureScreenshot", timeout_s=timeout_s, format="png")
                png = base64.b64decode(shot["data"])
                if accept is None or accept(png) or time.monotonic() > deadline:
                    break
            s.evaluate("1")  # drain events that arrived meanwhile
            return PageResult(value, list(s.errors), png)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
