"""Fixtures for tests that start real processes on loopback Zenoh.

- ``router``: an embedded router (a router-mode session in the test process)
  on a free ``tcp/127.0.0.1`` port; the test talks through the same session.
- ``spawn``: starts a child with ``start_new_session=True`` (its own process
  group), output to files under ``tmp_path``, and on teardown signals the
  group (SIGTERM, then SIGKILL) so no process is left behind.

Helpers (liveliness waits, one-shot queries, polling) are in ``proc_helpers.py``.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import pytest
from proc_helpers import Child, Router, start_child, stop_group

from transport.session import free_loopback_endpoint, open_session, router_spec


@pytest.fixture
def router() -> Iterator[Router]:
    endpoint = free_loopback_endpoint()
    session = open_session(router_spec([endpoint]))
    try:
        yield Router(endpoint=endpoint, session=session)
    finally:
        session.close()


@pytest.fixture
def spawn(tmp_path: Path) -> Iterator[Callable[..., Child]]:
    """``spawn(args, name=...)`` starts ``args`` (a ``python`` prefix is added for ``-m``/``-c`` lists)."""
    children: list[Child] = []

    def start(args: Sequence[str], *, name: str = "child") -> Child:
        argv = [sys.executable, *args] if args and args[0] in ("-m", "-c") else list(args)
        child = start_child(argv, out_dir=tmp_path, name=f"{name}-{len(children)}")
        children.append(child)
        return child

    try:
        yield start
    finally:
        for child in reversed(children):
            stop_group(child)
