"""A refused request changes nothing: the world core driven by random valid and hostile request sequences.

Each step advances a manual clock, lets the core bring its model to that time
(move ends and crashes due happen then, which is not the request's doing),
takes a fingerprint of the whole model (positions, motions, cycles, Looks
open, epochs, the random streams' states) and sends one request drawn from:
valid Looks and Moves, Moves naming stale, replayed or unknown Looks, a Move
for a Look already answered, Looks while moving, other robots' ids in the
payload, keys naming no robot, ids and coordinates out of range, NaN and
infinity, wrong types and versions, truncated or random bytes. After every
refusal the fingerprint must be unchanged, every request answered exactly
once, and every refusal counted and logged.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gather3d import messages
from gather3d.config import CrashSpec, RunConfig
from gather3d.eventlog import EVENTS_FILE, read_events
from world.core import WorldCore
from world.model import WorldModel

N = 4
POSITIONS = ((0.0, 0.0, 0.0), (4.0, 0.0, 0.0), (0.0, 3.0, 0.0), (1.0, 1.0, 2.0))


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class Sink:
    live = False

    def move_end(self, robot_id: int, msg_id: int, *, crashed: bool) -> None:
        pass

    def control(self, command: str) -> None:
        pass

    def event(self, event: dict[str, Any]) -> None:
        pass


def fingerprint(m: WorldModel) -> Any:
    """Everything a request could change, as comparable plain data."""
    arrays = {k: v.tolist() for k, v in vars(m).items() if isinstance(v, np.ndarray)}
    plain = {
        k: v
        for k, v in vars(m).items()
        if not isinstance(v, np.ndarray | np.random.Generator) and k not in ("_now", "_due_cache")
    }
    rngs = {k: v.bit_generator.state for k, v in vars(m).items() if isinstance(v, np.random.Generator)}
    return repr((arrays, plain, rngs))


def _move(robot_id: Any, msg_id: Any, look: Any, d: Any, case: Any = "test") -> bytes:
    return messages.encode("move", robot_id=robot_id, msg_id=msg_id, look_msg_id=look, displacement=d, case=case)


ROBOT = st.integers(0, N - 1)
DISP = st.lists(st.floats(-3.0, 3.0, allow_nan=False), min_size=3, max_size=3)
HOSTILE_INT = st.sampled_from([-1, 2**53 + 1, 2**63, 2**64 - 1, True, 1.5, "1", None])
BAD_FLOAT = st.sampled_from([math.nan, math.inf, -math.inf, 1e13, 2**64 - 1, -(2**63)])

VALID_LOOK = st.tuples(ROBOT, st.integers(1, 50)).map(
    lambda t: ("look", t[0], messages.encode("look", robot_id=t[0], msg_id=t[1]))
)
# Resolved when sent: a Move answering the robot's latest Look sent so far, or a replay of the last accepted Move.
MOVE_LATEST = st.tuples(ROBOT, DISP, st.booleans()).map(
    lambda t: ("move_latest", t[0], (t[1] if t[2] else [0.0, 0.0, 0.0]))
)
REPLAY = st.just(("replay", 0, b""))

# (kind, key robot id, payload): kind "look"/"move" goes to that handler; most requests are refused.
HOSTILE = st.one_of(
    REPLAY,
    st.tuples(ROBOT, st.integers(1, 50), st.integers(0, 50), DISP).map(
        lambda t: ("move", t[0], _move(t[0], t[1], t[2], t[3]))
    ),
    st.tuples(ROBOT, st.integers(0, 50), DISP).map(lambda t: ("move", t[0], _move(t[0], 5, t[1], [0.0, 0.0, 0.0]))),
    st.tuples(ROBOT, ROBOT, st.integers(1, 50)).map(
        lambda t: ("look", t[0], messages.encode("look", robot_id=t[1], msg_id=t[2]))
    ),
    st.tuples(st.sampled_from([None, N, 10**9]), st.integers(1, 9)).map(
        lambda t: ("look", t[0], messages.encode("look", robot_id=0, msg_id=t[1]))
    ),
    st.tuples(ROBOT, HOSTILE_INT).map(lambda t: ("look", t[0], messages.encode("look", robot_id=t[0], msg_id=t[1]))),
    st.tuples(ROBOT, HOSTILE_INT, HOSTILE_INT).map(lambda t: ("move", t[0], _move(t[0], t[1], t[2], [1.0, 0, 0]))),
    st.tuples(ROBOT, st.integers(0, 50), BAD_FLOAT).map(lambda t: ("move", t[0], _move(t[0], 9, t[1], [t[2], 0, 0]))),
    st.tuples(ROBOT, st.integers(0, 50)).map(lambda t: ("move", t[0], _move(t[0], 9, t[1], [1, 0, 0], case=["x"]))),
    st.tuples(ROBOT, st.binary(max_size=64)).map(lambda t: (("look", "move")[t[0] % 2], t[0], t[1])),
    st.tuples(ROBOT, st.integers(1, 50)).map(
        lambda t: ("look", t[0], messages.encode("look", robot_id=t[0], msg_id=t[1])[:-1])
    ),
    st.tuples(ROBOT, st.sampled_from([0, 2, "1", [], None])).map(
        lambda t: ("look", t[0], msgpack.packb({"v": t[1], "type": "look", "robot_id": t[0], "msg_id": 1}))
    ),
    st.tuples(ROBOT, st.sampled_from([[], {}, 3, "move_ack", "snapshot"])).map(
        lambda t: ("move", t[0], msgpack.packb({"v": 1, "type": t[1], "robot_id": t[0]}))
    ),
)
# Three in ten answer the latest Look (a Look first if there is none), two in ten Look, half are hostile.
REQUEST = st.integers(0, 9).flatmap(lambda i: MOVE_LATEST if i < 3 else VALID_LOOK if i < 5 else HOSTILE)


stats = {"moves": 0, "refused": 0}


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    steps=st.lists(st.tuples(st.floats(0.0, 1.5), REQUEST), min_size=10, max_size=60),
    truncation=st.sampled_from(["rigid", "random", "min"]),
)
def test_refused_requests_change_nothing(tmp_path_factory: Any, steps: list[Any], truncation: str) -> None:
    out: Path = tmp_path_factory.mktemp("world")
    config = RunConfig(
        run_id="prop",
        seed=3,
        positions=POSITIONS,
        delta=1.0,
        speed=2.0,
        truncation=truncation,
        crashes=(CrashSpec(robot_id=3, at_s=2.0),),
    )
    clock = Clock()
    core = WorldCore(config, out_dir=out, sink=Sink(), clock=clock, log_in_thread=False)
    replies: list[tuple[bool, bytes]] = []
    core.handle_control(messages.encode("control", command="start"), lambda ok, d: replies.append((ok, d)))
    refused = 0
    accepted_moves = 0
    latest_look: dict[int, int] = {}
    last_move: tuple[int, bytes] | None = None
    next_id = 100
    for dt, (kind, key_robot, payload) in steps:
        clock.t += dt
        with core.lock:
            core.tick()  # what falls due by now happens first; it is not the request's doing
        if kind == "move_latest":
            next_id += 1
            look_id = latest_look.get(key_robot)
            if look_id is None:  # nothing to answer yet: this step Looks instead
                payload = messages.encode("look", robot_id=key_robot, msg_id=next_id)
                kind = "look"
            else:
                payload = _move(key_robot, next_id, look_id, payload)
                kind = "move"
        elif kind == "replay":
            if last_move is None:
                continue
            key_robot, payload = last_move
            kind = "move"
        before = fingerprint(core.model)
        replies.clear()
        handler = core.handle_look if kind == "look" else core.handle_move
        handler(key_robot, payload, lambda ok, d: replies.append((ok, d)))
        assert len(replies) == 1, "every request gets exactly one answer"
        ok, data = replies[0]
        if ok and kind == "look":
            latest_look[key_robot] = int(messages.decode(data)["msg_id"])
        elif ok:
            last_move = (key_robot, payload)
            accepted_moves += 1
        if not ok:
            refused += 1
            assert messages.decode(data, expect="error")["code"] != "internal"
            assert fingerprint(core.model) == before, f"a refused {kind} changed the model: {payload!r}"
    assert core.rejected == refused
    assert core.internal_errors == 0
    stats["moves"] += accepted_moves
    stats["refused"] += refused
    core.shutdown()
    events = list(read_events(out / EVENTS_FILE))
    assert sum(1 for e in events if e["kind"] == "rejected") == refused


def test_the_sequences_above_did_exercise_moves_and_refusals() -> None:
    """Guards the generator: the property is vacuous if nothing ever moves (runs after the property test)."""
    if stats["refused"] == 0:
        test_refused_requests_change_nothing()
    assert stats["moves"] > 50
    assert stats["refused"] > 300
