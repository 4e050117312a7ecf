"""The world's claim desk (robot ids for robot hosts), its event-log reader, and ``--ids`` parsing."""

from __future__ import annotations

from pathlib import Path

import pytest

from gather3d import messages
from gather3d.config import RunConfig
from gather3d.errors import ConfigError
from orchestrator.robots_cmd import parse_ids
from transport.security import RunSecrets
from world.id_claims import LOG_CHUNK_BYTES, ClaimDesk, log_chunk

CONFIG = RunConfig(run_id="desk", seed=3, positions=((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)), delta=0.5)


def _claim(desk: ClaimDesk, **fields: object) -> tuple[bool, dict[str, object]]:
    ok, reply = desk.handle(messages.encode("claim", **fields))
    return ok, messages.decode(reply)


def test_ids_go_out_once_lowest_first_and_joined_robots_count_as_taken() -> None:
    desk = ClaimDesk(CONFIG, secrets=None)
    desk.joined(0)  # a robot started with its own spec file
    ok, reply = _claim(desk)
    assert ok
    assert reply["robot_id"] == 1
    assert reply["spec"] == {**reply["spec"], "run_id": "desk", "robot_id": 1, "rng_seed": [3, 1]}  # type: ignore[dict-item]
    assert reply["credentials"] is None
    assert _claim(desk, robot_id=2)[1]["robot_id"] == 2
    assert desk.stats() == {"granted": [1, 2], "refused": {}, "taken": [0, 1, 2]}


@pytest.mark.parametrize(
    ("payload", "code"),
    [
        (messages.encode("claim", robot_id=0), "taken"),
        (messages.encode("claim", robot_id=3), "unknown_robot"),
        (messages.encode("claim", robot_id=-1), "bad_request"),
        (messages.encode("claim", robot_id=True), "bad_request"),
        (messages.encode("look", robot_id=1, msg_id=1), "bad_request"),
        (b"\x92\x01", "bad_request"),
        (messages.encode("claim", robot_id=1, pad="x" * 300), "bad_request"),
    ],
)
def test_a_refused_claim_changes_nothing_and_is_counted(payload: bytes, code: str) -> None:
    desk = ClaimDesk(CONFIG, secrets=None)
    desk.joined(0)
    ok, reply = desk.handle(payload)
    assert not ok
    assert messages.decode(reply)["code"] == code
    assert desk.stats() == {"granted": [], "refused": {code: 1}, "taken": [0]}


def test_no_free_robot_once_all_are_taken() -> None:
    desk = ClaimDesk(CONFIG, secrets=None)
    assert [_claim(desk)[1]["robot_id"] for _ in range(3)] == [0, 1, 2]
    assert _claim(desk)[1]["code"] == "no_free_robot"
    assert desk.stats()["refused"] == {"no_free_robot": 1}


def test_a_secured_run_hands_out_that_robots_credentials_only(tmp_path: Path) -> None:
    secrets = RunSecrets.create(tmp_path, n_robots=3)
    desk = ClaimDesk(CONFIG, secrets=secrets)
    reply = _claim(desk, robot_id=2)[1]
    own = secrets.credentials("robot-2")
    assert reply["credentials"] == {"user": "robot-2", "password": own.password}
    with pytest.raises(ConfigError, match="secrets are for 4 robots"):
        ClaimDesk(CONFIG, secrets=RunSecrets.create(tmp_path / "other", n_robots=4))


def test_the_log_is_read_by_offset_and_complete_only_at_its_end_once_the_run_ended(tmp_path: Path) -> None:
    path = tmp_path / "events.jsonl"
    data = b"".join(b'{"seq": %d}\n' % i for i in range(60_000))
    assert len(data) > LOG_CHUNK_BYTES
    path.write_bytes(data)
    got = b""
    complete = False
    while not complete:
        ok, reply = log_chunk(path, messages.encode("log_read", offset=len(got)), complete=True)
        assert ok
        msg = messages.decode(reply)
        assert msg["offset"] == len(got)
        got += msg["data"]
        complete = msg["complete"]
    assert got == data
    still_running = messages.decode(log_chunk(path, messages.encode("log_read", offset=len(data)), complete=False)[1])
    assert (still_running["data"], still_running["complete"]) == (b"", False)
    ok, reply = log_chunk(path, messages.encode("log_read", offset=-5), complete=True)
    assert not ok
    assert messages.decode(reply)["code"] == "bad_request"


def test_ids_parse_ranges_and_lists_and_refuse_the_rest() -> None:
    assert parse_ids("0-4,9") == [0, 1, 2, 3, 4, 9]
    assert parse_ids("7") == [7]
    for bad, message in [("4-2", "backwards"), ("1,1", "twice"), ("a", "expected"), ("-3", "expected"),
                         ("0-99999", "more than")]:  # fmt: skip
        with pytest.raises(ConfigError, match=message):
            parse_ids(bad)
