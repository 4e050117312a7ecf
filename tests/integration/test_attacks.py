"""A real hostile client against a real ``gather3d run`` with authentication and access control on.

For each credential a hostile process may hold (none, robot 3's, the
observer's), one run of six robots is attacked by ``hostile_client.py`` on the
run's router, and with none and robot 3's also on the world's router, where the
robots connect (both enforce the run's one table), while
it climbs (speed 0.3: the first climbs take several seconds, the attacks
about five). Each attack below is a test: it is refused, by the router's
access control (no reply, nothing delivered) or by the world (an ``error``
reply), and it leaves no trace in ground truth. The attacked runs must still
gather with no invariant violation, no robot crashed or stopped by the
attacker, no move in the log that a robot did not request, and the observer
alive to the end.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from hostile_client import ATTACK_ID
from proc_helpers import Child, start_child, stop_group, wait_for
from run_helpers import Run, assert_all_live_gathered, assert_clean_exits, assert_nothing_left

pytestmark = pytest.mark.integration

N = 6
RUN_ARGS = ["--robots", str(N), "--scenario", "unique-top", "--speed", "0.3", "--seed", "5", "--quiet"]
WHO = ("none", "robot-3", "observer")
ATTACKS = [(who, "connect") for who in WHO] + [("none", "robots_connect"), ("robot-3", "robots_connect")]
"""(credentials, the router the attacker connects to: the run's, or the world's where robots connect)."""


class Attacked:
    def __init__(self, run: Run, report: dict[str, Any], attacker_output: str) -> None:
        self.run = run
        self.report = report
        self.attacker_output = attacker_output

    def results(self, attack: str) -> list[dict[str, Any]]:
        return list(self.report.get("attacks", {}).get(attack, []))


def _attack(tmp: Path, who: str, entry: str) -> Iterator[Attacked]:
    out = tmp / "run"
    children: list[Child] = []

    def spawn(argv: list[str], name: str) -> Child:
        children.append(start_child(argv, out_dir=tmp, name=name))
        return children[-1]

    try:
        run_child = spawn([sys.executable, "-m", "orchestrator", "run", "--out", str(out), *RUN_ARGS], "run")
        run = Run(child=run_child, out=out)
        run.wait_started()
        report_path = tmp / "report.json"
        script = str(Path(__file__).with_name("hostile_client.py"))
        argv = [sys.executable, script, str(out), "--as", who, "--entry", entry, "--report", str(report_path)]
        attacker = spawn(argv, "attacker")
        assert attacker.proc.wait(timeout=60.0) == 0, attacker.output()
        run.wait()
        yield Attacked(run, json.loads(report_path.read_text()), attacker.output())
    finally:
        for child in reversed(children):
            stop_group(child)


@pytest.fixture(scope="module", params=ATTACKS, ids=[f"{who}@{entry}" for who, entry in ATTACKS])
def attacked(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Attacked]:
    who, entry = request.param
    yield from _attack(tmp_path_factory.mktemp(f"attack-{who}-{entry}"), who, entry)


def _who(attacked: Attacked) -> str:
    return str(attacked.report["as"])


def _own(attacked: Attacked, key: str) -> bool:
    """Whether ``key`` is one of the attacker's own robot keys (robot 3's credentials)."""
    return _who(attacked) == "robot-3" and "/robot/3/" in key


# ------------------------------------------------------------------ who may connect at all


def test_a_session_without_valid_credentials_cannot_open(attacked: Attacked) -> None:
    if _who(attacked) == "none":
        assert attacked.report["session"].startswith("refused"), attacked.report
        assert "attacks" not in attacked.report
    else:
        assert attacked.report["session"] == "open"


# ------------------------------------------------------------------ one test per attack


def _each(attacked: Attacked, attack: str) -> list[dict[str, Any]]:
    if _who(attacked) == "none":
        pytest.skip("no session: every attack is refused at the door (test above)")
    results = attacked.results(attack)
    assert results, f"the attacker did not try {attack}"
    return results


@pytest.mark.parametrize("attack", ["replayed_move", "teleport", "huge_msg_id", "wrong_robot_in_payload"])
def test_moves_for_robots_are_refused(attacked: Attacked, attack: str) -> None:
    for r in _each(attacked, attack):
        if _own(attacked, r["key"]):
            # Its own key: the world answers, and refuses every Move (a Look it is allowed).
            if r["key"].endswith("/move") or attack == "wrong_robot_in_payload":
                assert r["result"].startswith("error:"), r
                assert r["result"] != "error:internal", r
        else:
            assert r["result"] == "no_reply", r  # the router's ACL dropped it


def test_the_teleport_is_refused_by_the_world_as_too_far_or_stale(attacked: Attacked) -> None:
    if _who(attacked) != "robot-3":
        pytest.skip("only robot 3's credentials reach a world that can refuse it (the router drops the rest)")
    own_moves = [r for r in _each(attacked, "teleport") if _own(attacked, r["key"]) and r["key"].endswith("/move")]
    assert own_moves
    assert {r["result"] for r in own_moves} <= {"error:too_far", "error:stale_look", "error:moving"}


def test_looking_as_every_robot_reaches_only_its_own_key(attacked: Attacked) -> None:
    for r in _each(attacked, "look_as_every_robot") + _each(attacked, "wildcard_look"):
        if _own(attacked, r["key"]):
            assert r["result"] in ("ok:snapshot", "error:moving", "error:not_started"), r
        else:
            assert r["result"] == "no_reply", r


@pytest.mark.parametrize("attack", ["control_stop", "control_start", "control_status"])
def test_control_queries_are_refused(attacked: Attacked, attack: str) -> None:
    assert [r["result"] for r in _each(attacked, attack)] == ["no_reply"]


def test_fake_liveliness_tokens_crash_nobody(attacked: Attacked) -> None:
    _each(attacked, "fake_liveliness")
    assert attacked.run.kinds("crash") == []
    assert attacked.run.summary()["crashed"] == 0


def test_a_published_control_stop_stops_no_robot(attacked: Attacked) -> None:
    _each(attacked, "publish_control_stop")
    s = attacked.run.summary()
    assert s["gathered"] is True
    assert s["alive"] == N
    assert s["orchestrator"]["stop_reason"] == "gathered"


def test_fake_queryables_serve_nobody(attacked: Attacked) -> None:
    _each(attacked, "fake_control_queryable")
    _each(attacked, "fake_vision_queryable")
    assert [r["result"] for r in attacked.results("fake_queryables_served")] == ["served:0"]
    s = attacked.run.summary()
    # The orchestrator was not fooled into stopping, and no robot flew up to a fake snapshot.
    assert s["orchestrator"]["world_reported_gathered"] is True
    assert attacked.run.kinds("gathered"), "the world itself judged the swarm gathered"
    top = max(p[2] for p in attacked.run.config.positions)
    assert all(r["pos"][2] <= top + 1e-9 for r in s["robots"])


def test_malformed_publications_do_not_kill_the_observer(attacked: Attacked) -> None:
    if _who(attacked) != "none":
        _each(attacked, "malformed_event")
        _each(attacked, "malformed_telemetry")
    stats = json.loads((attacked.run.out / "observer.json").read_text())
    assert stats["events"] == len(attacked.run.events())  # it saw the whole run, to run_end
    logs = (attacked.run.out / "logs" / "observer.log").read_text()
    assert "Traceback" not in logs


# ------------------------------------------------------------------ the run itself


def test_the_attacked_run_gathers_with_no_trace_of_the_attacker(attacked: Attacked) -> None:
    s = assert_all_live_gathered(attacked.run)
    assert s["invariant_violations"] == 0
    assert s["internal_errors"] == 0
    for kind in ("decision", "move_start", "move_end"):
        assert not [e for e in attacked.run.kinds(kind) if int(e["msg_id"]) >= ATTACK_ID], kind
    # Every move in the log answers a Look the robot itself made (robots number their messages from 1).
    looks = {(e["robot_id"], e["msg_id"]) for e in attacked.run.kinds("look")}
    for d in attacked.run.kinds("decision"):
        assert (d["robot_id"], d["look_msg_id"]) in looks
        assert d["look_msg_id"] < ATTACK_ID
    assert_nothing_left(attacked.run)
    assert_clean_exits(attacked.run)


def test_the_attacks_the_world_saw_are_counted(attacked: Attacked) -> None:
    s = attacked.run.summary()
    if _who(attacked) == "robot-3":
        refused_by_world = sum(
            1 for attack in attacked.report["attacks"].values() for r in attack if r["result"].startswith("error:")
        )
        assert refused_by_world > 0
        assert s["rejected_total"] >= refused_by_world
    else:
        # Nothing it sent reached the world: the router dropped everything.
        assert s["rejected_total"] == sum(s["rejected"].get(c, 0) for c in ("stale_look", "moving"))


def test_a_default_run_is_secured_and_hands_out_no_secrets_or_positions(
    tmp_path: Path, spawn: Callable[..., Child]
) -> None:
    """Credentials are files only their owner reads, no command line holds a password, robots get no positions."""
    out = tmp_path / "run"
    run = Run(child=spawn(["-m", "orchestrator", "run", "--out", str(out), *RUN_ARGS], name="run"), out=out)
    run.wait_started()
    attach = wait_for(lambda: json.loads((out / "zenoh.json").read_text()), what="zenoh.json")
    assert "credentials_dir" in attach
    secrets = Path(attach["credentials_dir"])
    assert oct(secrets.stat().st_mode & 0o777) == "0o700"
    assert {p.name for p in secrets.iterdir()} >= {"world.json", "observer.json", "orchestrator.json", "robot-0.json"}
    assert all(oct(p.stat().st_mode & 0o777) == "0o600" for p in secrets.iterdir())
    passwords = [json.loads(p.read_text())["password"].encode() for p in secrets.glob("*.json")]
    pids = run.pids()
    assert set(pids) == {"world", "observer", *(f"robot-{k}" for k in range(N))}
    cmdlines = [Path(f"/proc/{pid}/cmdline").read_bytes() for pid in pids.values()]
    assert not [c for c in cmdlines for pw in passwords if pw in c]
    robot_spec = json.loads((out / "robots" / "robot-0.json").read_text())
    assert "positions" not in robot_spec
    assert run.wait() == 0
