"""Serving the Rerun web viewer shipped with rerun-sdk: ``rerun --serve-web`` as a child process.

The viewer binary inside the wheel serves two ports on one bind address: the
page (HTTP, the viewer compiled to WebAssembly, ``web_port``) and a gRPC proxy
(``grpc_port``) that the page reads its data from. Given recordings, the proxy
holds them for every browser that connects; given none, it forwards what a
logging SDK sends it (the live observer's ``GrpcSink``) and buffers it for
late browsers. The page's address names the proxy, so both ports must be
reachable from the browser under the same numbers (a container publishes both
as they are).

The child runs in its own session, so a terminal's Ctrl-C reaches only the
gather3d process, which stops it; it gets SIGTERM if its parent dies first
(``PR_SET_PDEATHSIG``), so no viewer outlives the command that started it.
"""

from __future__ import annotations

import argparse
import ctypes
import errno
import importlib.util
import ipaddress
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO

from gather3d.errors import ConfigError

DEFAULT_WEB_PORT = 9090
DEFAULT_BIND = "127.0.0.1"
READY_TIMEOUT_S = 30.0
STOP_GRACE_S = 5.0
_PR_SET_PDEATHSIG = 1
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def viewer_binary() -> Path:
    """The viewer executable inside the rerun-sdk wheel (``venv/bin/rerun`` is only a wrapper of it,
    and ``rr.spawn`` looks for ``rerun`` on PATH, which lacks the venv's ``bin`` under ``.venv/bin/gather3d``)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or spec.origin is None:
        raise ConfigError("the Rerun viewer is not installed (no rerun_cli package): reinstall rerun-sdk")
    path = Path(spec.origin).parent / "rerun"
    if not path.exists():
        raise ConfigError(f"the Rerun viewer is not installed ({path} is missing): reinstall rerun-sdk")
    return path


@dataclass(frozen=True)
class WebAddress:
    """Where the web viewer is served: ``bind`` (an IP address), the page's port and the data's."""

    bind: str
    web_port: int
    grpc_port: int

    @property
    def host(self) -> str:
        """The host a browser on this machine uses: the loopback address for a wildcard bind."""
        ip = ipaddress.ip_address(self.bind)
        if ip.is_unspecified:
            return "127.0.0.1" if ip.version == 4 else "[::1]"
        return f"[{ip}]" if ip.version == 6 else str(ip)

    @property
    def grpc_url(self) -> str:
        """The proxy's URL (``rerun+http://HOST:PORT/proxy``), for an SDK's ``GrpcSink`` or a native viewer."""
        return f"rerun+http://{self.host}:{self.grpc_port}/proxy"

    @property
    def page_url(self) -> str:
        """The address to open in a browser: the page, told where its data is."""
        return f"http://{self.host}:{self.web_port}/?url={urllib.parse.quote(self.grpc_url, safe='')}"


def web_address(*, bind: str, web_port: int, grpc_port: int | None = None) -> WebAddress:
    """A checked :class:`WebAddress`; the data's port defaults to ``web_port + 1``. Raises
    :class:`ConfigError` (one line) for an address that is not an IP, a port out of range, or the same port twice."""
    try:
        ipaddress.ip_address(bind)
    except ValueError:
        raise ConfigError(
            f"--web-bind {bind!r}: not an IP address (e.g. 127.0.0.1, or 0.0.0.0 for every interface)"
        ) from None
    grpc = web_port + 1 if grpc_port is None else grpc_port
    for flag, port in (("port", web_port), ("gRPC port", grpc)):
        if not 1 <= port <= 65535:
            raise ConfigError(f"web viewer {flag} {port}: out of range (1-65535)")
    if grpc == web_port:
        raise ConfigError(f"web viewer: the page and its data need two ports, both are {web_port}")
    return WebAddress(bind=bind, web_port=web_port, grpc_port=grpc)


def add_web_viewer_args(p: argparse.ArgumentParser) -> None:
    """``--web-viewer [PORT]``, ``--web-grpc-port G`` and ``--web-bind ADDR``: also serve the web viewer."""
    p.add_argument(
        "--web-viewer",
        type=int,
        nargs="?",
        const=DEFAULT_WEB_PORT,
        default=None,
        metavar="PORT",
        help=f"also serve the Rerun web viewer on PORT (default {DEFAULT_WEB_PORT}) while recording",
    )
    p.add_argument("--web-grpc-port", type=int, default=None, metavar="G", help="the web viewer's data port (PORT + 1)")
    p.add_argument(
        "--web-bind", default=DEFAULT_BIND, metavar="ADDR", help="the web viewer's IP address (default %(default)s)"
    )


def web_address_of(args: argparse.Namespace) -> WebAddress | None:
    """The address :func:`add_web_viewer_args`' flags ask for (None: no web viewer)."""
    if args.web_viewer is None:
        if args.web_grpc_port is not None:
            raise ConfigError("--web-grpc-port: only with --web-viewer")
        return None
    return web_address(bind=args.web_bind, web_port=args.web_viewer, grpc_port=args.web_grpc_port)


def web_viewer_argv(address: WebAddress) -> list[str]:
    """The :func:`add_web_viewer_args` flags that ask a child process for ``address``."""
    return [
        "--web-viewer",
        str(address.web_port),
        "--web-grpc-port",
        str(address.grpc_port),
        "--web-bind",
        address.bind,
    ]


def check_ports_free(address: WebAddress) -> None:
    """Raise :class:`ConfigError` (one line) when either port cannot be bound on ``address.bind`` now."""
    family = socket.AF_INET6 if ipaddress.ip_address(address.bind).version == 6 else socket.AF_INET
    for port in (address.web_port, address.grpc_port):
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the viewer's server does
            try:
                s.bind((address.bind, port))
            except OSError as exc:
                reason = "in use" if exc.errno == errno.EADDRINUSE else (exc.strerror or str(exc))
                raise ConfigError(
                    f"web viewer: port {port} on {address.bind} is {reason}: choose another port"
                ) from None


_LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None
"""Loaded here, not in the forked child: between fork and exec the child only makes the one call."""


def _die_with_parent() -> None:
    """In the child, before exec: SIGTERM when the parent dies (Linux; elsewhere nothing)."""
    if _LIBC is not None:
        _LIBC.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


class WebViewerServer:
    """``rerun --serve-web`` at ``address``, serving ``recordings`` (none: a proxy for a live stream).

    A context manager: entering starts the child and waits until both ports accept connections
    (:class:`ConfigError` if it exits first, or is not up within ``timeout_s``); leaving stops it
    (SIGTERM, then SIGKILL after :data:`STOP_GRACE_S`) and waits for it.
    """

    def __init__(
        self, address: WebAddress, *, recordings: Sequence[Path] = (), timeout_s: float = READY_TIMEOUT_S
    ) -> None:
        self.address = address
        self.recordings = tuple(recordings)
        self.timeout_s = timeout_s
        self._proc: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None

    def command(self) -> list[str]:
        a = self.address
        return [
            str(viewer_binary()),
            "--serve-web",
            "--bind",
            a.bind,
            "--port",
            str(a.grpc_port),
            "--web-viewer-port",
            str(a.web_port),
            *(str(p) for p in self.recordings),
        ]

    def __enter__(self) -> WebViewerServer:
        check_ports_free(self.address)
        command = self.command()
        self._log = tempfile.TemporaryFile()
        self._proc = subprocess.Popen(
            command,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            # Before exec, in the child: only a prctl (callers start it before any thread of theirs).
            preexec_fn=_die_with_parent,
        )
        try:
            self._wait_ready()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def last_output(self) -> str:
        """The child's last line of output (its log), for an error message."""
        if self._log is None:
            return ""
        self._log.seek(0)
        text = _ANSI.sub("", self._log.read().decode(errors="replace"))
        lines = [ln for ln in text.splitlines() if ln.strip()]
        return lines[-1][-300:] if lines else ""

    def _wait_ready(self) -> None:
        a = self.address
        deadline = time.monotonic() + self.timeout_s
        pending = [a.web_port, a.grpc_port]
        while pending:
            if not self.running():
                raise ConfigError(f"the web viewer exited at start: {self.last_output() or 'no output'}")
            try:
                with socket.create_connection((a.host.strip("[]"), pending[0]), timeout=0.5):
                    pending.pop(0)
                continue
            except OSError:
                pass
            if time.monotonic() >= deadline:
                raise ConfigError(f"the web viewer did not listen on port {pending[0]} within {self.timeout_s:.0f} s")
            time.sleep(0.05)

    def stop(self) -> None:
        """Stop the child (idempotent) and close its log."""
        proc = self._proc
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if self._log is not None:
            self._log.close()
            self._log = None
