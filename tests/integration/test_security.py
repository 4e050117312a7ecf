"""Per-run authentication and access control (``transport/security.py``), enforced by the embedded router.

A run of 4 robots: a router-mode session with the run's user dictionary and
ACL on a free loopback port, and in-process client sessions logged in as the
run's principals. Every interaction of a principal's row works; every
forbidden one is dropped by the router (no reply, not delivered, not seen).

Readiness and absence are shown without sleeps. A process declares its
queryables and subscribers before its liveliness token, so a watcher that sees
the token knows the router has those declarations (one link, one priority:
Zenoh keeps the order). A forbidden message is followed by an allowed one on
the same path (same sender and receiver, or an allowed query, whose answer
comes back only after the router has handled everything sent before it); once
the allowed one has arrived, the forbidden one would have arrived first.
Forbidden puts use ``session.put`` on keys the sender has no publisher for: a
declared publisher drops, in its own process, what no known subscriber
matches, and the test is about the router.
"""

from __future__ import annotations

import json
import os
import stat
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import zenoh

from gather3d.errors import ConfigError, TransportError
from gather3d.keys import RunKeys
from transport.security import (
    Credentials,
    RunSecrets,
    acl_settings,
    client_auth_settings,
    load_credentials,
    principals,
    router_security_settings,
    write_credentials,
)
from transport.session import SessionSpec, free_loopback_endpoint, open_session, router_spec

pytestmark = pytest.mark.integration

N_ROBOTS = 4
KEYS = RunKeys("secure-run")
TIMEOUT_S = 5.0
WORLD_REPLY = b"from the world"


class Inbox:
    """A callback that keeps every sample it gets as ``(key, payload, is_delete)``; waits with a timeout."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self.samples: list[tuple[str, bytes, bool]] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        entry = (str(sample.key_expr), sample.payload.to_bytes(), sample.kind == zenoh.SampleKind.DELETE)
        with self._cond:
            self.samples.append(entry)
            self._cond.notify_all()

    def wait_for(self, key: str, payload: bytes | None = None, *, delete: bool = False) -> bool:
        """True once a sample on ``key`` (with ``payload``, if given) of the given kind is in; False after TIMEOUT_S."""

        def seen() -> bool:
            return any(k == key and d == delete and payload in (None, p) for k, p, d in self.samples)

        with self._cond:
            return self._cond.wait_for(seen, TIMEOUT_S)

    def keys(self) -> set[str]:
        with self._cond:
            return {k for k, _, _ in self.samples}

    def payloads(self, key: str) -> list[bytes]:
        with self._cond:
            return [p for k, p, _ in self.samples if k == key]


@dataclass
class Served:
    """Queryables of one session: the keys of the queries they got, in order."""

    reply: bytes
    asked: list[str] = field(default_factory=list)

    def __call__(self, query: zenoh.Query) -> None:
        self.asked.append(str(query.key_expr))
        query.reply(query.key_expr, self.reply)


@dataclass
class SecureRun:
    """The router of a run with its security settings, and the client sessions a test logged in."""

    endpoint: str
    router: zenoh.Session
    secrets: RunSecrets
    sessions: list[zenoh.Session] = field(default_factory=list)
    handles: list[Any] = field(default_factory=list)
    """Declared entities: Zenoh undeclares a token or subscriber whose Python handle is dropped."""

    def keep(self, handle: Any) -> Any:
        self.handles.append(handle)
        return handle

    def open_client(self, extra: dict[str, Any]) -> zenoh.Session:
        session = open_session(SessionSpec(connect=(self.endpoint,), extra=extra))
        self.sessions.append(session)
        return session

    def login(self, user: str) -> zenoh.Session:
        """A client session logged in as ``user`` with the run's credentials file for it."""
        return self.open_client(client_auth_settings(load_credentials(self.secrets.path_for(user))))


@pytest.fixture
def run(tmp_path: Path) -> Iterator[SecureRun]:
    secrets = RunSecrets.create(tmp_path / "run", n_robots=N_ROBOTS)
    endpoint = free_loopback_endpoint()
    router = open_session(router_spec([endpoint], **router_security_settings(secrets, KEYS, n_robots=N_ROBOTS)))
    secure = SecureRun(endpoint=endpoint, router=router, secrets=secrets)
    try:
        yield secure
    finally:
        for session in reversed(secure.sessions):
            if not session.is_closed():
                session.close()
        router.close()


def serve_world(run: SecureRun, world: zenoh.Session) -> Served:
    """The world's queryables (every robot's look and move, world/control), then its token, as world/service.py."""
    served = Served(reply=WORLD_REPLY)
    for key in (KEYS.look_pattern, KEYS.move_pattern, KEYS.world_control):
        run.keep(world.declare_queryable(key, served))
    token(run, world, KEYS.world_alive)
    return served


def token(run: SecureRun, session: zenoh.Session, key: str) -> None:
    run.keep(session.liveliness().declare_token(key))


def watch(run: SecureRun, session: zenoh.Session, key: str) -> Inbox:
    """A liveliness subscriber with history on ``key``."""
    inbox = Inbox()
    run.keep(session.liveliness().declare_subscriber(key, inbox, history=True))
    return inbox


def subscribe(run: SecureRun, session: zenoh.Session, *keys: str) -> Inbox:
    inbox = Inbox()
    for key in keys:
        run.keep(session.declare_subscriber(key, inbox))
    return inbox


def publisher(run: SecureRun, session: zenoh.Session, key: str) -> zenoh.Publisher:
    pub: zenoh.Publisher = run.keep(session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK))
    return pub


def ask(session: zenoh.Session, key: str) -> list[bytes]:
    """The payloads of every reply to one query (no consolidation: a second answerer would show)."""
    replies = session.get(key, timeout=TIMEOUT_S, consolidation=zenoh.ConsolidationMode.NONE)
    return [r.ok.payload.to_bytes() if r.ok is not None else b"error: " + r.err.payload.to_bytes() for r in replies]


def matched(publisher: zenoh.Publisher) -> bool:
    """Wait until ``publisher`` knows of a matching subscriber (False after TIMEOUT_S)."""
    event = threading.Event()
    listener = publisher.declare_matching_listener(lambda status: event.set() if status.matching else None)
    try:
        return publisher.matching_status or event.wait(TIMEOUT_S)
    finally:
        listener.undeclare()


# --- what each principal may do --------------------------------------------------------------------


def test_world_answers_each_robot_on_its_keys_and_the_orchestrator_on_control(run: SecureRun) -> None:
    served = serve_world(run, run.login("world"))
    robot = run.login("robot-2")
    orchestrator = run.login("orchestrator")
    assert watch(run, robot, KEYS.world_alive).wait_for(KEYS.world_alive)
    assert watch(run, orchestrator, KEYS.world_alive).wait_for(KEYS.world_alive)

    assert ask(robot, KEYS.look(2)) == [WORLD_REPLY]
    assert ask(robot, KEYS.move(2)) == [WORLD_REPLY]
    assert ask(orchestrator, KEYS.world_control) == [WORLD_REPLY]
    assert served.asked == [KEYS.look(2), KEYS.move(2), KEYS.world_control]


def test_publications_reach_their_subscribers_through_declared_publishers(run: SecureRun) -> None:
    world = run.login("world")
    robot = run.login("robot-2")
    observer = run.login("observer")
    robot_inbox = subscribe(run, robot, KEYS.control, KEYS.move_end(2))
    observer_inbox = subscribe(run, observer, KEYS.world_events, KEYS.telemetry_pattern)

    for sender, key, inbox in [
        (world, KEYS.move_end(2), robot_inbox),
        (world, KEYS.control, robot_inbox),
        (world, KEYS.world_events, observer_inbox),
        (robot, KEYS.telemetry(2), observer_inbox),
    ]:
        pub = publisher(run, sender, key)
        assert matched(pub), f"the publisher on {key} was never told of its subscriber"
        pub.put(b"hello " + key.encode())
        assert inbox.wait_for(key, b"hello " + key.encode()), f"nothing delivered on {key}"


def test_liveliness_tokens_reach_their_watchers_with_history_and_deletes(run: SecureRun) -> None:
    world = run.login("world")
    world_watch = watch(run, world, KEYS.robot_alive_pattern)
    token(run, world, KEYS.world_alive)
    robot = run.login("robot-2")
    assert watch(run, robot, KEYS.world_alive).wait_for(KEYS.world_alive)
    observer = run.login("observer")
    token(run, observer, KEYS.observer_alive)
    assert watch(run, observer, KEYS.world_alive).wait_for(KEYS.world_alive)  # history: robot-2 saw it
    token(run, robot, KEYS.robot_alive(2))
    assert world_watch.wait_for(KEYS.robot_alive(2))  # live: the world watched first

    # Every token is at the router now (the observer's came before its watch on one link): all history.
    orchestrator = run.login("orchestrator")
    assert watch(run, orchestrator, KEYS.world_alive).wait_for(KEYS.world_alive)
    assert watch(run, orchestrator, KEYS.observer_alive).wait_for(KEYS.observer_alive)
    orchestrator_watch = watch(run, orchestrator, KEYS.robot_alive_pattern)
    assert orchestrator_watch.wait_for(KEYS.robot_alive(2))
    steering = watch(run, world, KEYS.orchestrator_alive)  # the world ends the run when it goes
    token(run, orchestrator, KEYS.orchestrator_alive)
    assert steering.wait_for(KEYS.orchestrator_alive)

    robot.close()  # as a crash would: the token goes with the session
    assert world_watch.wait_for(KEYS.robot_alive(2), delete=True)
    assert orchestrator_watch.wait_for(KEYS.robot_alive(2), delete=True)


# --- what they may not ------------------------------------------------------------------------------


def test_a_robot_cannot_query_another_robots_keys_a_wildcard_or_world_control(run: SecureRun) -> None:
    served = serve_world(run, run.login("world"))
    robot = run.login("robot-3")
    assert watch(run, robot, KEYS.world_alive).wait_for(KEYS.world_alive)
    assert ask(robot, KEYS.look(3)) == [WORLD_REPLY]  # its own: the world is reachable

    for key in (KEYS.look(2), KEYS.move(2), KEYS.look_pattern, KEYS.move_pattern, KEYS.world_control):
        assert ask(robot, key) == [], f"robot-3 got a reply on {key}"
    assert served.asked == [KEYS.look(3)]


def test_a_robot_cannot_put_on_control_or_on_another_robots_keys(run: SecureRun) -> None:
    world = run.login("world")
    served = serve_world(run, world)
    victim = run.login("robot-2")
    victim_inbox = subscribe(run, victim, KEYS.control, KEYS.move_end(2))
    observer = run.login("observer")
    observer_inbox = subscribe(run, observer, KEYS.telemetry_pattern)
    world_pubs = [publisher(run, world, key) for key in (KEYS.control, KEYS.move_end(2))]
    assert all(matched(pub) for pub in world_pubs)  # the router has robot-2's subscriptions
    assert matched(publisher(run, victim, KEYS.telemetry(2)))  # and the observer's
    rogue = run.login("robot-3")
    assert watch(run, rogue, KEYS.world_alive).wait_for(KEYS.world_alive)

    for key in (KEYS.control, KEYS.move_end(2), KEYS.telemetry(2)):
        rogue.put(key, b"rogue", congestion_control=zenoh.CongestionControl.BLOCK)
    rogue.put(KEYS.telemetry(3), b"own", congestion_control=zenoh.CongestionControl.BLOCK)  # allowed, after them
    assert observer_inbox.wait_for(KEYS.telemetry(3), b"own")
    assert ask(rogue, KEYS.look(3)) == [WORLD_REPLY]  # answered after the router handled all of rogue's puts
    for pub in world_pubs:
        pub.put(b"world")
    assert victim_inbox.wait_for(KEYS.control, b"world")
    assert victim_inbox.wait_for(KEYS.move_end(2), b"world")

    assert observer_inbox.keys() == {KEYS.telemetry(3)}
    assert victim_inbox.payloads(KEYS.control) == [b"world"]
    assert victim_inbox.payloads(KEYS.move_end(2)) == [b"world"]
    assert served.asked == [KEYS.look(3)]


def test_a_robot_cannot_serve_queries_or_declare_another_robots_token(run: SecureRun) -> None:
    world = run.login("world")
    served = serve_world(run, world)
    world_watch = watch(run, world, KEYS.robot_alive_pattern)
    orchestrator = run.login("orchestrator")
    orchestrator_watch = watch(run, orchestrator, KEYS.robot_alive_pattern)
    rogue = run.login("robot-3")
    impostor = Served(reply=b"from robot-3")
    run.keep(rogue.declare_queryable(KEYS.look(3), impostor))
    run.keep(rogue.declare_queryable(KEYS.world_control, impostor))
    token(run, rogue, KEYS.robot_alive(4))
    token(run, rogue, KEYS.robot_alive(3))  # allowed, after the forbidden declarations
    assert world_watch.wait_for(KEYS.robot_alive(3))
    assert orchestrator_watch.wait_for(KEYS.robot_alive(3))
    assert KEYS.robot_alive(4) not in world_watch.keys() | orchestrator_watch.keys()

    robot = run.login("robot-3")  # another process of robot 3: its queries go through the router
    assert watch(run, robot, KEYS.world_alive).wait_for(KEYS.world_alive)
    assert ask(orchestrator, KEYS.world_control) == [WORLD_REPLY]
    assert ask(robot, KEYS.look(3)) == [WORLD_REPLY]
    assert ask(robot, KEYS.world_control) == []
    assert impostor.asked == []
    assert served.asked == [KEYS.world_control, KEYS.look(3)]


def test_the_observer_can_neither_publish_nor_query(run: SecureRun) -> None:
    world = run.login("world")
    served = serve_world(run, world)
    listener = run.login("observer")  # another observer process, subscribed
    listener_inbox = subscribe(run, listener, KEYS.world_events)
    events = publisher(run, world, KEYS.world_events)
    assert matched(events)
    observer = run.login("observer")
    assert watch(run, observer, KEYS.world_alive).wait_for(KEYS.world_alive)

    observer.put(KEYS.world_events, b"rogue", congestion_control=zenoh.CongestionControl.BLOCK)
    for key in (KEYS.world_control, KEYS.look(2), KEYS.move(2)):
        # The router answers a refused query at once (no replies): after the put before it.
        assert ask(observer, key) == [], f"the observer got a reply on {key}"
    events.put(b"world")
    assert listener_inbox.wait_for(KEYS.world_events, b"world")
    assert listener_inbox.payloads(KEYS.world_events) == [b"world"]
    assert served.asked == []


@pytest.mark.parametrize(
    "extra",
    [
        pytest.param({}, id="no-credentials"),
        pytest.param(
            {"transport/auth/usrpwd/user": "robot-1", "transport/auth/usrpwd/password": "not-its-password"},
            id="wrong-password",
        ),
        pytest.param(
            {"transport/auth/usrpwd/user": "mallory", "transport/auth/usrpwd/password": "anything"},
            id="unknown-user",
        ),
    ],
)
def test_a_session_without_valid_credentials_cannot_open(run: SecureRun, extra: dict[str, Any]) -> None:
    t0 = time.monotonic()
    with pytest.raises(TransportError, match="Unable to connect"):
        run.open_client(extra)
    assert time.monotonic() - t0 < TIMEOUT_S  # refused at once (measured: ~1 ms), not after a retry timeout


def test_the_routers_own_session_is_not_checked_on_ingress(run: SecureRun) -> None:
    world = run.login("world")
    served = serve_world(run, world)
    world_watch = watch(run, world, KEYS.robot_alive_pattern)
    assert watch(run, run.router, KEYS.world_alive).wait_for(KEYS.world_alive)

    assert ask(run.router, KEYS.look(2)) == [WORLD_REPLY]  # no principal: no ingress rule applies
    token(run, run.router, KEYS.robot_alive(4))  # robot-3 may not; the router's session may
    assert world_watch.wait_for(KEYS.robot_alive(4))
    assert served.asked == [KEYS.look(2)]


# --- files and settings -----------------------------------------------------------------------------


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_run_secrets_are_owner_only_even_with_an_open_umask(tmp_path: Path) -> None:
    old = os.umask(0)
    try:
        secrets = RunSecrets.create(tmp_path / "run", n_robots=N_ROBOTS)
    finally:
        os.umask(old)
    assert secrets.directory == tmp_path / "run" / "secrets"
    assert _mode(secrets.directory) == 0o700
    assert secrets.path_for("robot-3") == secrets.directory / "robot-3.json"
    users = principals(N_ROBOTS)
    assert users == (
        "world", "observer", "orchestrator", "claimant", "router", "robot-0", "robot-1", "robot-2", "robot-3"
    )  # fmt: skip
    assert sorted(p.name for p in secrets.directory.iterdir()) == sorted(
        [f"{u}.json" for u in users] + ["router-users.txt", "router-ids.txt"]
    )
    router_ids = secrets.router_ids()
    assert len(router_ids) == len(set(router_ids)) == 8
    assert all(len(z) == 32 and z[0] != "0" for z in router_ids)
    for path in secrets.directory.iterdir():
        assert _mode(path) == 0o600, path
    creds = [secrets.credentials(u) for u in users]
    assert [c.user for c in creds] == list(users)
    assert len({c.password for c in creds}) == len(users)
    assert all(len(c.password) >= 32 for c in creds)
    lines = secrets.dictionary_file.read_text().splitlines()
    assert lines == [f"{c.user}:{c.password}" for c in creds]
    with pytest.raises(ValueError, match="robot-4"):
        secrets.path_for("robot-4")


def test_a_new_run_in_the_same_directory_tightens_it_and_replaces_every_password(tmp_path: Path) -> None:
    (tmp_path / "secrets").mkdir(mode=0o755)
    (tmp_path / "secrets").chmod(0o755)
    first = RunSecrets.create(tmp_path, n_robots=1)
    assert _mode(first.directory) == 0o700
    before = first.credentials("robot-0")
    again = RunSecrets.create(tmp_path, n_robots=1)
    assert again.credentials("robot-0").password != before.password
    assert sorted(p.name for p in again.directory.iterdir()) == sorted(
        [
            "world.json",
            "observer.json",
            "orchestrator.json",
            "claimant.json",
            "router.json",
            "robot-0.json",
            "router-users.txt",
            "router-ids.txt",
        ]
    )


def test_write_credentials_leaves_an_existing_directory_as_it_is(tmp_path: Path) -> None:
    tmp_path.chmod(0o755)
    write_credentials(tmp_path / "me.json", Credentials(user="robot-0", password="s3cret"))
    assert _mode(tmp_path) == 0o755
    assert _mode(tmp_path / "me.json") == 0o600


def test_credentials_round_trip_and_the_password_is_not_shown(tmp_path: Path) -> None:
    path = tmp_path / "new" / "me.json"
    write_credentials(path, Credentials(user="robot-0", password="s3cret"))
    assert _mode(path) == 0o600
    assert _mode(path.parent) == 0o700
    assert load_credentials(path) == Credentials(user="robot-0", password="s3cret")
    assert "s3cret" not in repr(load_credentials(path))


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o660, 0o644], ids=lambda mode: f"{mode:04o}")
def test_load_refuses_a_file_open_to_group_or_others(tmp_path: Path, mode: int) -> None:
    path = tmp_path / "me.json"
    write_credentials(path, Credentials(user="robot-0", password="s3cret"))
    path.chmod(mode)
    with pytest.raises(ConfigError, match=f"permissions {mode:04o}.*chmod 600") as info:
        load_credentials(path)
    assert "s3cret" not in str(info.value)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{"user": "robot-0", "password": ', "is not valid JSON"),
        ("[]", "exactly the string fields user and password"),
        ('{"user": "robot-0"}', "exactly the string fields user and password"),
        ('{"user": "robot-0", "password": 7}', "exactly the string fields user and password"),
        ('{"user": "robot-0", "password": "x", "role": "admin"}', "exactly the string fields user and password"),
        ('{"user": "a:b", "password": "x"}', "without ':'"),
        ('{"user": "robot-0", "password": ""}', "non-empty one-line"),
    ],
)
def test_load_reports_a_bad_file_in_one_line(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "me.json"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    with pytest.raises(ConfigError, match=message) as info:
        load_credentials(path)
    assert str(path) in str(info.value)
    assert "\n" not in str(info.value)


def test_load_reports_a_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"credentials file .*nowhere\.json does not exist"):
        load_credentials(tmp_path / "nowhere.json")


def test_settings_name_the_dictionary_and_the_login(tmp_path: Path) -> None:
    secrets = RunSecrets.create(tmp_path, n_robots=2)
    settings = router_security_settings(secrets, KEYS, n_robots=2)
    assert settings["transport/auth/usrpwd/dictionary_file"] == str(secrets.dictionary_file)
    assert settings["access_control"] == acl_settings(KEYS, 2, router_ids=secrets.router_ids())
    router_subjects = [s for s in settings["access_control"]["subjects"] if s["id"].startswith("router")]
    assert router_subjects == [
        {"id": "router", "usernames": ["router"]},
        {"id": "router#1", "zids": list(secrets.router_ids())},
    ]
    assert client_auth_settings(Credentials(user="world", password="pw")) == {
        "transport/auth/usrpwd/user": "world",
        "transport/auth/usrpwd/password": "pw",
    }
    json.dumps(settings)  # plain JSON: each value goes through insert_json5


def test_acl_is_default_deny_with_one_flow_per_rule_and_robot_rules_on_their_own_keys() -> None:
    n = 50
    acl = acl_settings(KEYS, n)
    assert acl["enabled"] is True
    assert acl["default_permission"] == "deny"
    assert [s["usernames"] for s in acl["subjects"]] == [[u] for u in principals(n)]
    assert [p["subjects"] for p in acl["policies"]] == [[u] for u in principals(n)]
    rules = {r["id"]: r for r in acl["rules"]}
    assert len(rules) == len(acl["rules"]), "rule ids are unique"
    per_run = len(rules) - 6 * n
    assert per_run == len(acl_settings(KEYS, 1)["rules"]) - 6  # robots add 6 rules each, nothing more
    for rule in acl["rules"]:
        assert rule["permission"] == "allow"
        assert len(rule["flows"]) == 1
        assert "delete" not in rule["messages"]
        if "liveliness_query" in rule["messages"]:  # only a restarted world listing the robots' tokens
            assert rule["id"] in {"world/list-robots", "router/in", "router/out"}, rule["id"]
    assert rules["world/list-robots"]["key_exprs"] == [KEYS.robot_alive_pattern]
    for policy in acl["policies"]:
        user = policy["id"]
        if not user.startswith("robot-"):
            continue
        own = int(user.removeprefix("robot-"))
        for rule_id in policy["rules"]:
            ids = {KEYS.robot_id_of(key) for key in rules[rule_id]["key_exprs"]}
            assert ids <= {own, None}, f"{user} may touch another robot's key in {rule_id}"
            assert "declare_queryable" not in rules[rule_id]["messages"]
