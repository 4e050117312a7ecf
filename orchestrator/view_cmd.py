"""``gather3d view RUN_DIR``: open the run's recording in the Rerun viewer shipped with rerun-sdk.

When the run has an event log but no recording yet (a ``--no-observer`` run),
the recording is rebuilt first. ``--print-command`` only prints the viewer
command line (for scripts, and machines without a display). ``--web`` serves
the web viewer instead (:mod:`observer.web_viewer`), on ``--bind`` (127.0.0.1)
ports ``--port`` (the page) and ``--grpc-port`` (its data), prints the address
to open in a browser and serves until SIGINT or SIGTERM.
"""

from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

from gather3d.errors import ConfigError
from observer.web_viewer import (
    DEFAULT_BIND,
    DEFAULT_WEB_PORT,
    WebViewerServer,
    check_ports_free,
    viewer_binary,
    web_address,
)
from orchestrator.progress import Progress, log_progress
from transport.lifecycle import stop_event

SERVE_POLL_S = 0.2


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "view",
        help="open a run's recording in the Rerun viewer",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run directory (or a .rrd file)")
    p.add_argument("--print-command", action="store_true", help="print the viewer command instead of running it")
    p.add_argument(
        "--web",
        action="store_true",
        help=f"serve the web viewer (default http://{DEFAULT_BIND}:{DEFAULT_WEB_PORT}) until Ctrl-C, for a browser",
    )
    p.add_argument(
        "--port", type=int, default=None, metavar="P", help=f"--web: the page's port (default {DEFAULT_WEB_PORT})"
    )
    p.add_argument("--grpc-port", type=int, default=None, metavar="G", help="--web: its data's port (default P + 1)")
    p.add_argument(
        "--bind",
        dest="web_bind",
        default=None,
        metavar="ADDR",
        help=f"--web: the IP address to serve on (default {DEFAULT_BIND}; 0.0.0.0: every interface)",
    )
    p.set_defaults(func=run)


def recording_of(target: Path) -> Path:
    """The recording to open for ``target``, rebuilding it from the event log when it is missing."""
    from gather3d.config import RECORDING_FILE
    from observer.rebuild import rebuild_recording

    if target.suffix == ".rrd":
        if not target.exists():
            raise ConfigError(f"no recording at {target}")
        return target
    path = target / RECORDING_FILE
    if not path.exists():
        bar = Progress(sys.stderr, period_s=2.0)
        try:
            stats = rebuild_recording(target, progress=log_progress(bar, "rebuilding the recording"))
        finally:
            bar.done()
        # On stderr: with --print-command, stdout holds only the command.
        print(f"gather3d view: no recording yet, rebuilt {stats.path} from {stats.events} events", file=sys.stderr)
    return path


def has_display() -> bool:
    """Whether a viewer window can open here (on Linux: DISPLAY or WAYLAND_DISPLAY is set)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def serve_web(args: argparse.Namespace) -> int:
    """``view --web``: serve the recording to browsers until SIGINT or SIGTERM (exit 0), or until the
    server dies (exit 1, with its last line)."""
    address = web_address(
        bind=args.web_bind or DEFAULT_BIND, web_port=args.port or DEFAULT_WEB_PORT, grpc_port=args.grpc_port
    )
    check_ports_free(address)  # before a rebuild that may take a while
    recording = recording_of(args.run_dir)
    stop = stop_event(watch_parent=False)
    with WebViewerServer(address, recordings=[recording]) as server:
        print(f"gather3d view: serving {recording} to browsers (Ctrl-C to stop): open {address.page_url}", flush=True)
        while not stop.wait(SERVE_POLL_S):
            if not server.running():
                print(f"gather3d view: the web viewer stopped: {server.last_output()}", file=sys.stderr)
                return 1
    print("gather3d view: stopped serving", flush=True)
    return 0


def run(args: argparse.Namespace) -> int:
    if args.web:
        if args.print_command:
            raise ConfigError("--web and --print-command: choose one")
        return serve_web(args)
    given = [flag for flag, value in (("--port", args.port), ("--grpc-port", args.grpc_port)) if value is not None]
    if given or args.web_bind is not None:
        raise ConfigError(f"{', '.join(given or ['--bind'])}: only with --web")
    viewer = str(viewer_binary())
    if not args.print_command and not has_display():
        # The viewer would fail after a screenful of its own log lines.
        raise ConfigError(
            "no display (DISPLAY and WAYLAND_DISPLAY unset): use --print-command, run it where there is one"
        )
    command = [viewer, str(recording_of(args.run_dir))]
    if args.print_command:
        print(shlex.join(command))
        return 0
    return subprocess.call(command)
