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
    client = WorldClient(router, keys=KEYS)
    try:
        error = ""
        for _ in range(20):  # until the declaration is routed, a query finds no queryable at once
            with pytest.raises(TransportError) as info:
                client.command("status", timeout_s=0.5)
            error = str(info.value)
            if held:  # this query reached the world, which kept silent: Zenoh answered "Timeout"
                break
        assert held, "the queryable never saw a query"
        assert error == "world did not answer status within 0.5 s"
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
    client = WorldClient(router, keys=KEYS)
    try:
        for _ in range(50):  # wait until the queryable is routed
            try:
                client.command("status", timeout_s=0.5)
                break
            except TransportError:
                continue
        reply = client.start(attempts=2, timeout_s=0.5)
        assert reply["command"] == "start"
        assert started.is_set()
        assert len(late) == 1, "start was sent again although the world had started"
    finally:
        late.clear()
        client.close()
        queryable.undeclare()
