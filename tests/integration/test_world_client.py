"""The orchestrator's world client against a world that answers late or not at all (real Zenoh)."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import pytest
import zenoh

from gather3d import messages
from gather3d.errors import TransportError
from gather3d.keys import RunKeys
from orchestrator.world_client import WorldClient
from transport.session import SessionSpec, free_loopback_endpoint, open_session, router_spec

pytestmark = pytest.mark.integration
KEYS = RunKeys("late-world")


ROUTED_TIMEOUT_S = 20.0


def _wait_routed(session: zenoh.Session, key: str) -> None:
    """Wait until ``session`` sees a queryable on ``key`` (Zenoh's matching status), or fail.

    Before the declaration is routed a query finds no queryable and returns at once,
    so a fixed number of retries can all be spent in a few milliseconds.
    """
    matched = threading.Event()
    querier = session.declare_querier(key)
    listener = querier.declare_matching_listener(lambda status: status.matching and matched.set())
    try:
        if not (querier.matching_status.matching or matched.wait(ROUTED_TIMEOUT_S)):
            pytest.fail(f"no queryable on {key} routed within {ROUTED_TIMEOUT_S} s")
    finally:
        listener.undeclare()
        querier.undeclare()


@pytest.fixture
def sessions() -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    endpoint = free_loopback_endpoint()
    router = open_session(router_spec([endpoint]))
    world = open_session(SessionSpec(connect=(endpoint,)))
    try:
        yield router, world
    finally:
        world.close()
        router.close()


def test_a_world_that_never_answers_is_a_timeout_not_an_undecodable_reply(
    sessions: tuple[zenoh.Session, zenoh.Session],
) -> None:
    router, world = sessions
    held: list[zenoh.Query] = []
    queryable = world.declare_queryable(KEYS.world_control, held.append)
    client = WorldClient(router, keys=KEYS, n_robots=4)
    try:
        _wait_routed(router, KEYS.world_control)
        with pytest.raises(TransportError) as info:
            client.command("status", timeout_s=0.5)
        # The query reached the world, which kept silent: Zenoh answered "Timeout".
        assert len(held) == 1, "the queryable did not see exactly one query"
        assert str(info.value) == "world did not answer status within 0.5 s"
    finally:
        held.clear()
        client.close()
        queryable.undeclare()


def test_a_start_answered_too_late_is_confirmed_by_status(sessions: tuple[zenoh.Session, zenoh.Session]) -> None:
    router, world = sessions
    started = threading.Event()
    late: list[zenoh.Query] = []

    def on_control(query: zenoh.Query) -> None:
        msg = messages.decode(query.payload.to_bytes())
        if msg["command"] == "start":
            started.set()
            late.append(query)  # the world started but its answer never comes back in time
            return
        query.reply(query.key_expr, messages.encode("control", command="status", started=started.is_set()))

    queryable = world.declare_queryable(KEYS.world_control, on_control)
    client = WorldClient(router, keys=KEYS, n_robots=4)
    try:
        _wait_routed(router, KEYS.world_control)
        assert client.command("status", timeout_s=5.0)["started"] is False
        # 2 s: long enough that status is answered in time on a loaded machine (else start is sent again).
        reply = client.start(attempts=2, timeout_s=2.0)
        assert reply["command"] == "start"
        assert started.is_set()
        assert len(late) == 1, "start was sent again although the world had started"
    finally:
        late.clear()
        client.close()
        queryable.undeclare()
