"""Render an HTML report in headless Chromium and fail on a missing image or a console error.

    python -m radiant.experiments.browser_check OUT/report.html [--screenshot PNG] [--chromium PATH]

Chromium (the Debian package ``chromium``) is driven over its DevTools protocol (a websocket;
the ``websockets`` package). Everything the page logs as an error, every exception, every failed
load, and every ``<img>`` that did not decode is a problem; the exit status is 1 when there is any.
The page is opened with the network switched off for anything but ``file:`` URLs, so a report that
needs a CDN fails here too. ``--screenshot`` writes a full-page PNG.
"""

from __future__ import annotations

import argparse
import base64
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

IMAGES_JS = ("JSON.stringify(Array.from(document.images).filter(i => !(i.complete && i.naturalWidth > 0))"
             ".map(i => i.getAttribute('src')))")
SHOT_WIDTH = 1200
SIZE_JS = "JSON.stringify([document.documentElement.scrollWidth, document.documentElement.scrollHeight])"


class Browser:
    """One headless Chromium with one page, spoken to over the DevTools websocket."""

    def __init__(self, chromium: str, timeout: float = 30.0) -> None:
        self.profile = tempfile.mkdtemp(prefix="radiant-chromium-")
        self.proc = subprocess.Popen([chromium, "--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run",
                                      "--remote-debugging-port=0", f"--user-data-dir={self.profile}", "about:blank"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        port_file = Path(self.profile) / "DevToolsActivePort"
        deadline = time.monotonic() + timeout
        while not port_file.is_file() or len(port_file.read_text().splitlines()) < 2:
            if time.monotonic() > deadline or self.proc.poll() is not None:
                self.close()
                raise RuntimeError(f"{chromium} did not start its DevTools endpoint")
            time.sleep(0.1)
        port = int(port_file.read_text().splitlines()[0])
        self.timeout = timeout
        self.events: list[dict] = []
        self._id = 0
        from urllib.request import urlopen

        with urlopen(f"http://127.0.0.1:{port}/json/list", timeout=timeout) as r:
            pages = [t for t in json.load(r) if t.get("type") == "page"]
        from websockets.sync.client import connect

        self.ws = connect(pages[0]["webSocketDebuggerUrl"], max_size=None, open_timeout=timeout)

    def call(self, method: str, **params: Any) -> dict:
        self._id += 1
        me = self._id
        self.ws.send(json.dumps({"id": me, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv(timeout=self.timeout))
            if msg.get("id") == me:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            if "method" in msg:
                self.events.append(msg)

    def drain(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                msg = json.loads(self.ws.recv(timeout=left))
            except TimeoutError:
                return
            if "method" in msg:
                self.events.append(msg)

    def evaluate(self, expr: str) -> Any:
        return json.loads(self.call("Runtime.evaluate", expression=expr, returnByValue=True)["result"]["value"])

    def close(self) -> None:
        if getattr(self, "ws", None) is not None:
            self.ws.close()
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        shutil.rmtree(self.profile, ignore_errors=True)


def problems_of(events: list[dict]) -> list[str]:
    out = []
    for e in events:
        m, p = e["method"], e.get("params", {})
        if m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            out.append("console error: " + " ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", [])))
        elif m == "Runtime.exceptionThrown":
            out.append(f"exception: {p.get('exceptionDetails', {}).get('text')}")
        elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
            out.append(f"log error: {p['entry'].get('text')} {p['entry'].get('url', '')}".strip())
        elif m == "Network.loadingFailed" and not p.get("canceled"):
            out.append(f"failed load: {p.get('errorText')} (request {p.get('requestId')})")
    return out


def check_page(path: Path, screenshot: Path | None = None, chromium: str = "chromium") -> list[str]:
    """Problems found rendering ``path`` (empty: it rendered whole)."""
    exe = shutil.which(chromium) or chromium
    b = Browser(exe)
    try:
        for domain in ("Page", "Runtime", "Log", "Network"):
            b.call(f"{domain}.enable")
        # only file: URLs may load: a report that reaches for the network fails the check
        b.call("Network.setBlockedURLs", urls=["http://*", "https://*"])
        b.call("Page.navigate", url=path.resolve().as_uri())
        deadline = time.monotonic() + b.timeout
        while not any(e["method"] == "Page.loadEventFired" for e in b.events) and time.monotonic() < deadline:
            b.drain(0.2)
        b.drain(0.5)
        problems = problems_of(b.events)
        if not any(e["method"] == "Page.loadEventFired" for e in b.events):
            problems.append("the page did not finish loading")
        problems += [f"image did not load: {src}" for src in b.evaluate(IMAGES_JS)]
        if screenshot is not None:  # a desktop-wide page first, then as tall as its content
            b.call("Emulation.setDeviceMetricsOverride", width=SHOT_WIDTH, height=900, deviceScaleFactor=1, mobile=False)
            _w, h = b.evaluate(SIZE_JS)
            b.call("Emulation.setDeviceMetricsOverride", width=SHOT_WIDTH, height=int(min(h, 16000)),
                   deviceScaleFactor=1, mobile=False)
            shot = b.call("Page.captureScreenshot", format="png", captureBeyondViewport=True)
            screenshot.parent.mkdir(parents=True, exist_ok=True)
            screenshot.write_bytes(base64.b64decode(shot["data"]))
        return problems
    finally:
        b.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m radiant.experiments.browser_check", description=__doc__.split("\n")[0])
    p.add_argument("page", type=Path)
    p.add_argument("--screenshot", type=Path, default=None, help="write a full-page PNG here")
    p.add_argument("--chromium", default="chromium", help="the browser executable (default: chromium)")
    args = p.parse_args(argv)
    if not args.page.is_file():
        print(f"{args.page}: no such file", file=sys.stderr)
        return 2
    problems = check_page(args.page, args.screenshot, args.chromium)
    for msg in problems:
        print(f"{args.page}: {msg}", file=sys.stderr)
    print(f"{args.page}: {'FAILED, ' + str(len(problems)) + ' problem(s)' if problems else 'rendered with no problem'}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
