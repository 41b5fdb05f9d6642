"""One headless Chromium tab, driven over the Chrome DevTools Protocol.

`chromium --dump-dom` and `--screenshot` see a page as it first lays out: they cannot type,
scroll or wait for a text to appear. The MLflow UI draws its charts only once they are scrolled
into view, so a check of a real study's charts has to use the page as a person does: type in
its search box and wait for the chart. The protocol is JSON over a websocket
(https://chromedevtools.github.io/devtools-protocol/); `websockets`' synchronous client speaks
it (the `dev` extra).

    with Tab(width=1600, height=1100) as tab:
        tab.goto(url)
        tab.wait_for(shows("success_rate"))
        tab.screenshot(Path("page.png"))
"""

from __future__ import annotations

import base64
import contextlib
import itertools
import json
import shutil
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

from websockets.sync.client import connect

FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--hide-scrollbars",
    "--remote-debugging-port=0",
)


def browser() -> str:
    """Debian's Chromium, found on PATH (the headless checks' one browser)."""
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found is None:
        raise SystemExit("no chromium on PATH: apt-get install -y chromium")
    return found


def shows(*texts: str) -> str:
    """A JavaScript expression: whether the page's visible text holds all of `texts`."""
    held = " && ".join(f"document.body.innerText.includes({json.dumps(t)})" for t in texts)
    return f"document.body && {held}"


class Tab:
    """A fresh Chromium (its own profile) with one page; `with` closes both."""

    def __init__(self, width: int = 1600, height: int = 1100, timeout: float = 60.0) -> None:
        self.width, self.height, self.timeout = width, height, timeout
        self._ids = itertools.count(1)

    def __enter__(self) -> Tab:
        with contextlib.ExitStack() as stack:  # closes what was opened if the start fails
            self._profile = stack.enter_context(tempfile.TemporaryDirectory())
            flags = [
                *FLAGS,
                f"--user-data-dir={self._profile}",
                f"--window-size={self.width},{self.height}",
                "about:blank",
            ]
            self._proc = subprocess.Popen(
                [browser(), *flags], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
            )
            stack.callback(self._stop)
            self._ws = stack.enter_context(
                connect(self._page_socket(), max_size=None, open_timeout=self.timeout)
            )
            self.call("Page.enable")
            self._stack = stack.pop_all()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stack.close()

    def _stop(self) -> None:
        self._proc.terminate()
        self._proc.wait(timeout=30)

    def _page_socket(self) -> str:
        """The page's websocket: Chromium writes its port to DevToolsActivePort once it listens
        (port 0 lets it pick a free one), and lists its pages at /json/list."""
        port_file = Path(self._profile) / "DevToolsActivePort"
        deadline = time.monotonic() + self.timeout
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                raise SystemExit(f"chromium exited with status {self._proc.returncode}")
            if port_file.is_file() and (lines := port_file.read_text().split()):
                try:
                    with urllib.request.urlopen(f"http://127.0.0.1:{lines[0]}/json/list") as r:
                        pages = [t for t in json.load(r) if t["type"] == "page"]
                    if pages:
                        return pages[0]["webSocketDebuggerUrl"]
                except OSError:
                    pass
            time.sleep(0.2)
        raise SystemExit(f"chromium did not open its DevTools port within {self.timeout:.0f} s")

    def call(self, method: str, **params: Any) -> dict:
        """Send one command and return its result; the events that arrive meanwhile are
        dropped (nothing here waits on one)."""
        msg_id = next(self._ids)
        self._ws.send(json.dumps({"id": msg_id, "method": method, "params": params}))
        while True:
            reply = json.loads(self._ws.recv(timeout=self.timeout))
            if reply.get("id") == msg_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error'].get('message')}")
                return reply.get("result", {})

    def goto(self, url: str) -> None:
        self.call("Page.navigate", url=url)

    def js(self, expression: str) -> Any:
        """The value of a JavaScript expression in the page."""
        result = self.call(
            "Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True
        )
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression[:60]}: {result['exceptionDetails'].get('text')}")
        return result["result"].get("value")

    def wait_for(self, expression: str, timeout: float | None = None) -> bool:
        """Poll a JavaScript expression until it is truthy (True) or `timeout` passes (False)."""
        deadline = time.monotonic() + (timeout or self.timeout)
        while time.monotonic() < deadline:
            if self.js(f"!!({expression})"):  # a boolean: an element has no JSON value
                return True
            time.sleep(0.5)
        return False

    def type_into(self, selector: str, text: str) -> None:
        """Set an input's value as typing does, so that a React page sees it: React keeps its
        own copy of the value and reads it from the native setter's input event."""
        self.js(f"""(() => {{
            const el = document.querySelector({json.dumps(selector)});
            const set = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, 'value').set;
            el.focus(); set.call(el, {json.dumps(text)});
            el.dispatchEvent(new Event('input', {{bubbles: true}}));
        }})()""")

    def text(self) -> str:
        """The page's visible text."""
        return self.js("document.body ? document.body.innerText : ''") or ""

    def screenshot(self, path: Path) -> None:
        shot = self.call("Page.captureScreenshot", format="png")
        path.write_bytes(base64.b64decode(shot["data"]))
