"""A real headless Chromium driven over the DevTools protocol (127.0.0.1 only), for page checks.

``check_page(html_path)`` loads a file, waits for it, collects console errors and uncaught
exceptions, decodes every ``<img>`` and takes a full-page screenshot.
"""

from __future__ import annotations

import base64
import contextlib
import json
import shutil
import subprocess
import tempfile
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-extensions",
    "--remote-debugging-address=127.0.0.1",
    "--remote-debugging-port=0",
)


def chromium_path() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


@dataclass
class PageCheck:
    errors: list[str] = field(default_factory=list)  # console errors, exceptions, failed loads
    images: list = field(default_factory=list)  # [naturalWidth, naturalHeight] or "error: ..." per <img>
    title: str = ""
    screenshot: bytes = b""


class _Client:
    def __init__(self, url: str, timeout: float):
        import websocket

        self.ws = websocket.create_connection(url, timeout=timeout, suppress_origin=True)
        self.next_id = 0
        self.events: list[dict] = []

    def call(self, method: str, **params) -> dict:
        self.next_id += 1
        msg_id = self.next_id
        self.ws.send(json.dumps({"id": msg_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == msg_id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self.events.append(msg)

    def wait_event(self, method: str, deadline: float) -> None:
        while time.monotonic() < deadline:
            if any(e.get("method") == method for e in self.events):
                return
            self.events.append(json.loads(self.ws.recv()))
        raise TimeoutError(f"no {method} before the deadline")


def check_page(html: Path, timeout: float = 60.0, width: int = 1280, height: int = 900) -> PageCheck:
    """Open ``html`` in headless Chromium and report what a reader's browser would show."""
    exe = chromium_path()
    if exe is None:
        raise RuntimeError("no chromium on PATH")
    deadline = time.monotonic() + timeout
    with tempfile.TemporaryDirectory(prefix="harpnext-chromium-") as profile:
        proc = subprocess.Popen(
            [exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "about:blank"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            port_file = Path(profile) / "DevToolsActivePort"
            while not port_file.is_file() or not port_file.read_text().strip():
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError("chromium did not start its DevTools endpoint")
                time.sleep(0.1)
            port = int(port_file.read_text().split()[0])
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
                targets = json.load(r)
            page = next(t for t in targets if t.get("type") == "page")
            client = _Client(page["webSocketDebuggerUrl"], timeout=max(deadline - time.monotonic(), 1.0))
            for domain in ("Page", "Runtime", "Log", "Network"):
                client.call(f"{domain}.enable")
            client.call(
                "Emulation.setDeviceMetricsOverride",
                width=width,
                height=height,
                deviceScaleFactor=1,
                mobile=False,
            )
            client.call("Page.navigate", url=Path(html).resolve().as_uri())
            client.wait_event("Page.loadEventFired", deadline)
            result = client.call(
                "Runtime.evaluate",
                expression=(
                    "Promise.all(Array.from(document.images).map(i => i.decode()"
                    ".then(() => [i.naturalWidth, i.naturalHeight]).catch(e => 'error: ' + e)))"
                    ".then(r => JSON.stringify({images: r, title: document.title}))"
                ),
                awaitPromise=True,
                returnByValue=True,
            )
            data = json.loads(result["result"]["value"])
            shot = client.call("Page.captureScreenshot", format="png", captureBeyondViewport=False)
            out = PageCheck(
                images=data["images"], title=data["title"], screenshot=base64.b64decode(shot["data"])
            )
            for e in client.events:
                m, p = e.get("method"), e.get("params", {})
                if m == "Runtime.exceptionThrown":
                    out.errors.append(json.dumps(p.get("exceptionDetails", {}))[:300])
                elif m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                    out.errors.append(json.dumps(p.get("args", []))[:300])
                elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                    out.errors.append(p["entry"].get("text", "")[:300])
                elif m == "Network.loadingFailed":
                    out.errors.append(f"load failed: {p.get('errorText')}")
                elif m == "Network.requestWillBeSent":
                    url = p.get("request", {}).get("url", "")
                    if not url.startswith(("file:", "data:", "about:")):
                        out.errors.append(f"network request: {url}")
            with contextlib.suppress(Exception):  # the browser may close the socket first
                client.call("Browser.close")
            return out
        finally:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
