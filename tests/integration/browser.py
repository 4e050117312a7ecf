"""A real browser for the tests: headless Chromium (Debian's ``chromium``) driven over the DevTools protocol.

The protocol runs over a pipe (``--remote-debugging-pipe``: Chromium reads
NUL-terminated JSON commands on fd 3 and writes replies and events on fd 4), so
no WebSocket library and no debugging port are needed. WebGL2 comes from
SwiftShader, Chromium's software renderer (there is no GPU here).
:class:`HeadlessChromium` is a context manager: leaving it ends the browser's
whole process group and removes nothing but its own profile directory.
"""

from __future__ import annotations

import base64
import contextlib
import fcntl
import json
import os
import select
import shutil
import signal
import subprocess
import tempfile
from pathlib import Path
from types import TracebackType
from typing import Any

CHROMIUM_NAMES = ("chromium", "chromium-browser")
REPLY_TIMEOUT_S = 60.0


def chromium_path() -> str | None:
    """The Chromium executable on PATH, or None."""
    for name in CHROMIUM_NAMES:
        found = shutil.which(name)
        if found:
            return found
    return None


def _above(fd: int, lowest: int) -> int:
    """``fd`` moved to a descriptor >= ``lowest`` (close-on-exec; the child's dup2 clears it)."""
    moved = fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, lowest)
    os.close(fd)
    return moved


class BrowserError(RuntimeError):
    """The browser answered a command with an error, or went away."""


class HeadlessChromium:
    """One headless Chromium with one page of ``width`` x ``height`` pixels; its log goes to ``log_path``."""

    def __init__(self, executable: str, *, log_path: Path, width: int = 1280, height: int = 720) -> None:
        self.executable = executable
        self.log_path = log_path
        self.width, self.height = width, height
        self._proc: subprocess.Popen[bytes] | None = None
        self._profile: str | None = None
        self._next_id = 0
        self._buffer = b""
        self._session: str | None = None
        self._to_browser: int | None = None
        self._from_browser: int | None = None
        self.events: list[dict[str, Any]] = []

    def __enter__(self) -> HeadlessChromium:
        self._profile = tempfile.mkdtemp(prefix="gather3d-chromium-")
        to_browser_r, to_browser_w = os.pipe()
        from_browser_r, from_browser_w = os.pipe()
        # The child's ends above fd 4, so that moving them to 3 and 4 cannot overwrite one with the other.
        to_browser_r, from_browser_w = (_above(fd, 10) for fd in (to_browser_r, from_browser_w))
        self._to_browser, self._from_browser = to_browser_w, from_browser_r

        def wire_pipes() -> None:  # in the child, before exec: the protocol's fixed descriptors
            os.dup2(to_browser_r, 3)
            os.dup2(from_browser_w, 4)

        argv = [
            self.executable,
            "--headless",
            "--no-sandbox",  # tests run as root in CI containers, where Chromium's sandbox cannot start
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--no-first-run",
            "--disable-background-networking",
            f"--user-data-dir={self._profile}",
            f"--window-size={self.width},{self.height}",
            "--remote-debugging-pipe",
            "about:blank",
        ]
        with self.log_path.open("wb") as log:
            self._proc = subprocess.Popen(
                argv,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                pass_fds=(3, 4),
                preexec_fn=wire_pipes,
                start_new_session=True,
            )
        os.close(to_browser_r)
        os.close(from_browser_w)
        try:
            targets = self.send("Target.getTargets")["targetInfos"]
            page = next(t for t in targets if t["type"] == "page")
            self._session = self.send("Target.attachToTarget", {"targetId": page["targetId"], "flatten": True})[
                "sessionId"
            ]
            self.send("Page.enable", page=True)
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def send(self, method: str, params: dict[str, Any] | None = None, *, page: bool = False) -> dict[str, Any]:
        """One DevTools command (to the page's session when ``page``); its result. Events that arrive
        meanwhile are kept in :attr:`events`."""
        self._next_id += 1
        message: dict[str, Any] = {"id": self._next_id, "method": method, "params": params or {}}
        if page:
            message["sessionId"] = self._session
        if self._to_browser is None:
            raise BrowserError("Chromium is not running")
        os.write(self._to_browser, json.dumps(message).encode() + b"\0")
        while True:
            reply = self._read()
            if reply.get("id") == self._next_id:
                if "error" in reply:
                    raise BrowserError(f"{method}: {reply['error']}")
                result: dict[str, Any] = reply.get("result", {})
                return result
            self.events.append(reply)

    def _read(self) -> dict[str, Any]:
        while b"\0" not in self._buffer:
            if self._from_browser is None:
                raise BrowserError("Chromium is not running")
            ready, _, _ = select.select([self._from_browser], [], [], REPLY_TIMEOUT_S)
            chunk = os.read(self._from_browser, 1 << 20) if ready else b""
            if not chunk:
                raise BrowserError(f"Chromium went away or stopped answering (see {self.log_path})")
            self._buffer += chunk
        raw, self._buffer = self._buffer.split(b"\0", 1)
        decoded: dict[str, Any] = json.loads(raw)
        return decoded

    def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression in the page."""
        result = self.send("Runtime.evaluate", {"expression": expression, "returnByValue": True}, page=True)
        return result["result"].get("value")

    def navigate(self, url: str) -> None:
        """Open ``url`` and wait for its load event (a screenshot taken mid-navigation finds no page)."""
        self.events = [e for e in self.events if e.get("method") != "Page.loadEventFired"]
        self.send("Page.navigate", {"url": url}, page=True)
        while not any(e.get("method") == "Page.loadEventFired" for e in self.events):
            self.events.append(self._read())

    def screenshot(self) -> bytes:
        """The page as a PNG."""
        return base64.b64decode(self.send("Page.captureScreenshot", {"format": "png"}, page=True)["data"])

    def close(self) -> None:
        proc = self._proc
        if proc is not None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)  # helpers (GPU, renderer) left in its group
            self._proc = None
        for fd in (self._to_browser, self._from_browser):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._to_browser = self._from_browser = None
        if self._profile is not None:
            shutil.rmtree(self._profile, ignore_errors=True)
            self._profile = None
