"""A real browser for the tests: Debian's headless Chromium driven over the DevTools protocol on a
pipe (``--remote-debugging-pipe``: JSON messages ending in NUL, commands on the browser's fd 3,
answers and events on its fd 4), so that a test loads a page, clicks its controls, reads its state
and takes screenshots in one browser, and sees every script error the page raises."""

from __future__ import annotations

import base64
import fcntl
import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import cv2
import numpy as np

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


class Browser:
    """One headless Chromium with one tab; ``close()`` ends it."""

    def __init__(self, profile: Path, size: tuple[int, int] = (800, 600), timeout: float = 60.0):
        if CHROMIUM is None:
            raise RuntimeError("no Chromium on this machine")
        to_browser_r, self._to_browser = os.pipe()
        self._from_browser, from_browser_w = os.pipe()
        # The browser's ends above 9, so that putting them at 3 and 4 never overwrites one of them.
        to_browser_r, from_browser_w = (_above_nine(fd) for fd in (to_browser_r, from_browser_w))

        # The browser reads commands on fd 3 and answers on fd 4: bash puts the pipes there.
        args = ["--headless", "--no-sandbox", "--disable-dev-shm-usage", "--enable-unsafe-swiftshader",
                "--use-angle=swiftshader", "--remote-debugging-pipe", f"--user-data-dir={profile}", "about:blank"]
        r, w = to_browser_r, from_browser_w
        self.proc = subprocess.Popen(["bash", "-c", f'exec "$0" "$@" 3<&{r} 4>&{w} {r}<&- {w}>&-', CHROMIUM, *args],
                                     pass_fds=(r, w), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(to_browser_r)
        os.close(from_browser_w)
        self.timeout = timeout
        self._id = 0
        self._buffer = b""
        self.errors: list[str] = []
        self.requests: list[str] = []  # every address the tab asked for since the last open()
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        for method in ("Page.enable", "Runtime.enable", "Network.enable"):
            self.call(method, session=True)
        self.call("Emulation.setDeviceMetricsOverride", session=True, width=size[0], height=size[1],
                  deviceScaleFactor=1, mobile=False)

    def _read(self, deadline: float) -> dict:
        while b"\0" not in self._buffer:
            if time.monotonic() > deadline:
                raise TimeoutError("the browser did not answer")
            chunk = os.read(self._from_browser, 1 << 20)
            if not chunk:
                raise RuntimeError("the browser closed its pipe")
            self._buffer += chunk
        message, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(message)

    def _event(self, message: dict) -> None:
        method, params = message.get("method"), message.get("params", {})
        if method == "Runtime.exceptionThrown":
            d = params["exceptionDetails"]
            self.errors.append(d.get("exception", {}).get("description") or d.get("text", "exception"))
        elif method == "Network.requestWillBeSent":
            self.requests.append(params["request"]["url"])
        elif method == "Runtime.consoleAPICalled" and params.get("type") == "error":
            self.errors.append(" ".join(str(a.get("value", a.get("description", ""))) for a in params["args"]))

    def call(self, method: str, session: bool = False, **params) -> dict:
        self._id += 1
        message = {"id": self._id, "method": method, "params": params}
        if session:
            message["sessionId"] = self.session
        os.write(self._to_browser, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + self.timeout
        while True:
            answer = self._read(deadline)
            if answer.get("id") == self._id:
                if "error" in answer:
                    raise RuntimeError(f"{method}: {answer['error']}")
                return answer.get("result", {})
            self._event(answer)

    def evaluate(self, expression: str):
        """The value of a JavaScript expression in the tab (a promise is awaited)."""
        result = self.call("Runtime.evaluate", session=True, expression=expression, returnByValue=True,
                           awaitPromise=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def open(self, url: str, ready: str = "true", wait: float = 30.0) -> None:
        """Load ``url`` and wait until the JavaScript expression ``ready`` is true."""
        # Through a blank page: a new address that differs only after "#" would not reload the page.
        self.call("Page.navigate", session=True, url="about:blank")
        self.errors.clear()
        self.requests.clear()
        self.call("Page.navigate", session=True, url=url)
        deadline = time.monotonic() + wait
        # Each evaluation also reads the events (script errors) the page sent meanwhile.
        while not self.evaluate(f"document.readyState === 'complete' && location.href === {json.dumps(url)} && !!({ready})"):
            if time.monotonic() > deadline:
                raise TimeoutError(f"{url} was not ready ({ready}) within {wait} s; errors: {self.errors}")
            time.sleep(0.05)

    def screenshot(self) -> np.ndarray:
        """The tab as it is drawn now, (H, W, 3) uint8 RGB."""
        self.evaluate("new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")
        data = base64.b64decode(self.call("Page.captureScreenshot", session=True, format="png")["data"])
        return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)[..., ::-1].copy()

    def close(self) -> None:
        try:
            self.call("Browser.close")
        except (RuntimeError, TimeoutError, OSError):
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        for fd in (self._to_browser, self._from_browser):
            os.close(fd)


def _above_nine(fd: int) -> int:
    high = fcntl.fcntl(fd, fcntl.F_DUPFD, 10)
    os.close(fd)
    return high
