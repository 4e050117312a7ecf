"""Zenoh configuration and sessions shared by every gather3d process.

On one machine the orchestrator opens a ``router`` session listening on a free
loopback port (the embedded router: no external server) and the world, the
observer and the orchestrator are ``client`` s of it with multicast scouting
off. The world's session is a router too, linked to that one, and the robots
are its clients: a Look or a Move crosses no process but the robot's and the
world's (``world --robots-listen``, docs/protocol.md). Across machines the
same flags point at Zenoh routers (see ``deploy/``).
"""

from __future__ import annotations

import argparse
import json
import socket
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from gather3d.errors import ConfigError, TransportError
from transport.security import client_auth_settings, load_credentials

MODES = ("client", "peer", "router")


@dataclass(frozen=True, kw_only=True)
class SessionSpec:
    """What a process needs to open its Zenoh session.

    ``connect`` and ``listen`` are Zenoh endpoints such as ``tcp/127.0.0.1:7447``;
    ``config_file`` is an optional JSON5 Zenoh config loaded first (flags win);
    ``credentials`` a file with this process's Zenoh user and password
    (:mod:`transport.security`): the secret travels as a file path, never on a
    command line.
    """

    mode: str = "client"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: Path | None = None
    credentials: Path | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"zenoh mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.mode == "client" and not self.connect and self.config_file is None:
            raise ConfigError("a zenoh client needs --connect ENDPOINT (or --zenoh-config FILE)")

    def to_config(self) -> zenoh.Config:
        """The ``zenoh.Config`` for this spec: multicast and gossip scouting off, endpoints as given."""
        if self.config_file is not None:
            if not self.config_file.exists():
                raise ConfigError(f"zenoh config file {self.config_file} does not exist")
            conf = zenoh.Config.from_file(str(self.config_file))
        else:
            conf = zenoh.Config()
        settings: dict[str, Any] = {
            "mode": self.mode,
            "scouting/multicast/enabled": False,
            "scouting/gossip/enabled": False,
        }
        if self.connect:
            settings["connect/endpoints"] = list(self.connect)
        if self.listen:
            settings["listen/endpoints"] = list(self.listen)
        if self.credentials is not None:
            settings.update(client_auth_settings(load_credentials(self.credentials)))
        settings.update(self.extra)
        for key, value in settings.items():
            try:
                conf.insert_json5(key, json.dumps(value))
            except Exception as exc:
                raise ConfigError(f"zenoh config {key}={value!r}: {exc}") from None
        return conf

    def to_args(self) -> list[str]:
        """Command-line flags that give a child process this spec (see :func:`add_session_args`)."""
        out = ["--zenoh-mode", self.mode]
        for e in self.connect:
            out += ["--connect", e]
        for e in self.listen:
            out += ["--listen", e]
        if self.config_file is not None:
            out += ["--zenoh-config", str(self.config_file)]
        if self.credentials is not None:
            out += ["--credentials", str(self.credentials)]
        return out

    def with_credentials(self, credentials: Path | None) -> SessionSpec:
        """This spec for another process: the same endpoints, ``credentials`` as its own."""
        return SessionSpec(
            mode=self.mode,
            connect=self.connect,
            listen=self.listen,
            config_file=self.config_file,
            credentials=credentials,
            extra=dict(self.extra),
        )


def add_session_args(parser: argparse.ArgumentParser, *, default_mode: str = "client") -> None:
    """Add ``--zenoh-mode``, ``--connect``, ``--listen`` and ``--zenoh-config`` to a parser."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--zenoh-mode", choices=MODES, default=default_mode, help="session mode (default: %(default)s)")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="endpoint to connect to")
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="endpoint to listen on")
    g.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE", help="JSON5 zenoh config to start from")
    g.add_argument(
        "--credentials",
        type=Path,
        default=None,
        metavar="FILE",
        help="this process's Zenoh user and password (a JSON file, owner-only permissions)",
    )


def spec_from_args(args: argparse.Namespace) -> SessionSpec:
    """The :class:`SessionSpec` given by the flags of :func:`add_session_args`."""
    return SessionSpec(
        mode=args.zenoh_mode,
        connect=tuple(args.connect),
        listen=tuple(args.listen),
        config_file=args.zenoh_config,
        credentials=args.credentials,
    )


def lease_settings(lease_s: float, *, keep_alives: int) -> dict[str, Any]:
    """``insert_json5`` settings that announce a lease of ``lease_s`` seconds with ``keep_alives`` keep-alive
    messages per lease: the router closes the session, and its liveliness tokens vanish, after one lease
    without a word from this process (a frozen process; measured in the shared notes)."""
    return {"transport/link/tx/lease": max(1, round(lease_s * 1000.0)), "transport/link/tx/keep_alive": keep_alives}


def open_session(spec: SessionSpec) -> zenoh.Session:
    """Open a session; raises TransportError with the endpoints when Zenoh refuses."""
    conf = spec.to_config()
    try:
        return zenoh.open(conf)
    except Exception as exc:
        where = ", ".join(spec.connect or spec.listen) or "(config file)"
        raise TransportError(f"cannot open a zenoh {spec.mode} session on {where}: {exc}") from None


def free_loopback_endpoint(host: str = "127.0.0.1") -> str:
    """A ``tcp/127.0.0.1:<port>`` endpoint on a port that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        port = s.getsockname()[1]
    return f"tcp/{host}:{port}"


def fleet_settings(n_robots: int) -> dict[str, Any]:
    """Router settings so that ``n_robots`` robot sessions (and the world's, the observer's) connect at once."""
    return {
        "transport/unicast/accept_pending": max(100, 2 * n_robots),
        "transport/unicast/max_sessions": max(1000, 2 * n_robots + 10),
    }


def router_spec(listen: Sequence[str], **extra: Any) -> SessionSpec:
    """An embedded router on ``listen``, sized for large local fleets.

    Shared memory is off: past about 350 local sessions a router with it on
    refuses new ones (measured, see shared notes).
    """
    settings: dict[str, Any] = {"transport/shared_memory/enabled": False}
    settings.update(extra)
    return SessionSpec(mode="router", listen=tuple(listen), extra=settings)
