"""A robot's Look over real Zenoh takes the world's reply as it arrives, not at the query's final.

A stand-in world (a child process) replies to robot 0's Look at once and then keeps its callback
running for :data:`HOLD_S`; Zenoh sends a query's final only when the callback returns. The robot's
link (``robot_agent/zenoh_link.py``, in this process) must hold the snapshot long before that: the
world's work after its reply (releasing its lock, returning to Zenoh) is then off every robot's
round trip (issue 10). A query with Zenoh's default consolidation, beside it, waits for the final.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np
import pytest
from proc_helpers import Child, Router, ask, wait_token

from gather3d import messages
from gather3d.keys import RunKeys
from robot_agent.link import Snapshot
from robot_agent.zenoh_link import ZenohWorldLink

pytestmark = pytest.mark.integration

HOLD_S = 2.0
KEYS = RunKeys("replies")
POINTS = np.array([[0.0, 0.0, 0.0], [1.5, -2.0, 0.25]])

SLOW_WORLD = """
import sys, threading, time
import numpy as np
from gather3d import messages
from gather3d.keys import RunKeys
from transport.session import SessionSpec, open_session
keys, hold_s = RunKeys(sys.argv[2]), float(sys.argv[3])
points = messages.pack_points(np.array([[0.0, 0.0, 0.0], [1.5, -2.0, 0.25]]))
def answer(query):
    msg = messages.decode(query.payload.to_bytes(), expect="look")
    query.reply(query.key_expr, messages.encode("snapshot", msg_id=msg["msg_id"], t_s=0.0, points_rel=points))
    time.sleep(hold_s)  # the callback goes on: the query's final leaves only when it returns
with open_session(SessionSpec(mode="client", connect=(sys.argv[1],))) as session:
    queryable = session.declare_queryable(keys.look(0), answer)
    token = session.liveliness().declare_token(keys.world_alive)
    threading.Event().wait()
"""


def test_a_look_is_answered_before_the_worlds_callback_returns(router: Router, spawn: Callable[..., Child]) -> None:
    world = spawn(["-c", SLOW_WORLD, router.endpoint, KEYS.run_id, str(HOLD_S)], name="slow-world")
    wait_token(router.session, KEYS.world_alive, child=world)
    link = ZenohWorldLink(router.session, keys=KEYS, robot_id=0, stop=threading.Event())
    try:
        t0 = time.monotonic()
        got = link.look(msg_id=7, timeout_s=10.0)
        took_s = time.monotonic() - t0
        assert isinstance(got, Snapshot), got
        assert got.msg_id == 7
        np.testing.assert_array_equal(got.points_rel, POINTS)
        assert took_s < HOLD_S / 2, f"the Look took {took_s:.3f} s: it waited for the world's callback to return"
    finally:
        link.close()
    # The same query with Zenoh's default consolidation gets its reply only with the final (after the
    # first query's callback, if it is still running: the stand-in serves one query at a time).
    t0 = time.monotonic()
    ok, reply = ask(router.session, KEYS.look(0), messages.encode("look", robot_id=0, msg_id=8))
    assert ok
    assert reply["msg_id"] == 8
    assert time.monotonic() - t0 >= HOLD_S * 0.9
