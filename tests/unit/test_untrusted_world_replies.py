"""What robot hosts, the observer and drive accept from "the world": every reply is checked.

A fake session answers ``get`` with scripted payloads (the shape of Zenoh's
replies: ``ok.payload.to_bytes()`` or ``err``); a malformed, mismatched or
hostile reply is a TransportError with one line, never a traceback, and
nothing is written.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any

import pytest

from gather3d import messages
from gather3d.config import RobotSpec, RunConfig
from gather3d.errors import TransportError
from gather3d.keys import RunKeys
from orchestrator.robots_cmd import claim
from orchestrator.world_client import fetch_config, fetch_log

KEYS = RunKeys("hosts")
CONFIG = RunConfig(run_id="hosts", seed=2, positions=((0.0, 0.0, 0.0), (1.0, 0.0, 0.0)), delta=0.5)


@dataclass
class _Payload:
    data: bytes

    def to_bytes(self) -> bytes:
        return self.data


@dataclass
class _Sample:
    payload: _Payload


@dataclass
class _Reply:
    ok: _Sample | None
    err: _Sample | None = None


class FakeSession:
    """``get`` returns the next scripted reply (one per call)."""

    def __init__(self, *payloads: bytes) -> None:
        self.payloads = list(payloads)
        self.asked: list[str] = []

    def get(self, key: str, payload: Any = None, timeout: float = 0.0) -> list[_Reply]:
        self.asked.append(key)
        return [_Reply(ok=_Sample(_Payload(self.payloads.pop(0))))]


def _claimed(**overrides: Any) -> bytes:
    fields: dict[str, Any] = {
        "robot_id": 1,
        "spec": RobotSpec.for_robot(CONFIG, 1).to_dict(),
        "credentials": {"user": "robot-1", "password": "pw"},
    }
    fields.update(overrides)
    return messages.encode("claimed", **fields)


def test_a_good_claim_reply_is_accepted() -> None:
    spec, creds = claim(FakeSession(_claimed()), KEYS, 1)
    assert (spec.robot_id, spec.run_id) == (1, "hosts")
    assert creds is not None
    assert creds.user == "robot-1"


@pytest.mark.parametrize(
    ("reply", "says"),
    [
        (_claimed(robot_id=0), "another robot or run"),
        (_claimed(spec={**RobotSpec.for_robot(CONFIG, 1).to_dict(), "run_id": "other"}), "another robot or run"),
        (_claimed(credentials={"user": "robot-0", "password": "pw"}), "credentials of 'robot-0'"),
        (_claimed(credentials={"user": "robot-1"}), "malformed"),
        (_claimed(credentials="pw"), "malformed"),
        (_claimed(spec=[1, 2]), "malformed"),
        (_claimed(robot_id="1"), "malformed"),
        (messages.encode("snapshot", msg_id=1), "undecodable"),
        (b"\xc1", "undecodable"),
        (messages.error("taken", "robot 1 is already taken"), "refused: taken"),
    ],
)
def test_a_bad_claim_reply_is_refused_in_one_line(reply: bytes, says: str) -> None:
    with pytest.raises(TransportError, match=says) as info:
        claim(FakeSession(reply), KEYS, 1)
    assert "\n" not in str(info.value)


def test_the_served_configuration_must_be_a_valid_one_of_this_run() -> None:
    never = threading.Event()
    good = messages.encode("run_config", config=CONFIG.to_dict())
    assert fetch_config(FakeSession(good), KEYS, timeout_s=1.0, abort=never) == CONFIG
    other = messages.encode("run_config", config={**CONFIG.to_dict(), "run_id": "elsewhere"})
    with pytest.raises(TransportError, match="configuration of 'elsewhere'"):
        fetch_config(FakeSession(other), KEYS, timeout_s=1.0, abort=never)
    for bad in ({**CONFIG.to_dict(), "delta": -1}, [1, 2], None):
        with pytest.raises(TransportError, match="bad run configuration"):
            fetch_config(FakeSession(messages.encode("run_config", config=bad)), KEYS, timeout_s=1.0, abort=never)


def test_the_served_log_must_come_in_order() -> None:
    chunks = [
        messages.encode("log_chunk", offset=0, data=b"a\n", complete=False),
        messages.encode("log_chunk", offset=2, data=b"b\n", complete=True),
    ]
    assert fetch_log(FakeSession(*chunks), KEYS, timeout_s=5.0) == b"a\nb\n"
    for bad in (
        messages.encode("log_chunk", offset=5, data=b"x", complete=True),
        messages.encode("log_chunk", offset=0, data="text", complete=True),
        messages.encode("log_chunk", offset=0, data=b"x", complete="yes"),
    ):
        with pytest.raises(TransportError, match="malformed piece"):
            fetch_log(FakeSession(bad), KEYS, timeout_s=5.0)
