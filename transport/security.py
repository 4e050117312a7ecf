"""Per-run Zenoh authentication (user/password) and access control (default deny).

Every process of a run is a Zenoh user of its own (a *principal*): ``world``,
``observer``, ``orchestrator`` and ``robot-K`` for K in 0..n-1. The
orchestrator makes random passwords for a run (:meth:`RunSecrets.create`), one
owner-only JSON file per principal under ``RUN_DIR/secrets/`` plus the router's
``user:password`` dictionary, and opens the embedded router with
:func:`router_security_settings`; each process opens its client session with
:func:`client_auth_settings` of :func:`load_credentials` of its own file (the
secret travels as a file path, never on a command line).

The router then refuses a session without a valid user/password ("Unable to
connect" when the client opens) and filters every message by who sent it
(*ingress*, client -> router) and who receives it (*egress*, router ->
client), on the rules of :func:`acl_settings`; anything not allowed is dropped
silently: a denied query gets no reply, a denied put is not delivered, a denied
declaration (subscriber, queryable, liveliness token) is never seen. Messages
the router's own session sends are not checked on ingress (it is no client),
only on egress to each client; see ``../shared/notes/zenoh.md``.

Messages and flows each interaction needs, measured with eclipse-zenoh 1.10.2
(a rule allows its messages, in its flows, on keys its key expressions
*include*: a rule on ``robot/3/look`` does not allow a query on ``robot/*/look``):

    queryable               declare_queryable + reply ingress; query egress
    session.get             query ingress; reply egress
    subscriber              declare_subscriber ingress; put egress
    declared publisher      put ingress; declare_subscriber egress on the subscribers' keys as they
                            declared them (wildcards too): a publisher drops, in its own process,
                            what no subscriber it was told of matches, and so does session.put on
                            the key of a publisher of the same session
    liveliness token        liveliness_token ingress
    liveliness subscriber   declare_liveliness_subscriber ingress; liveliness_token egress
                            (history=True and the DELETE of a vanished token need nothing more)

Not needed, so not granted: ``liveliness_query``, ``delete``, and
``declare_queryable`` egress, which only a declared ``Querier`` would need
(gather3d queries with ``session.get``).
"""

from __future__ import annotations

import json
import os
import secrets as _random
import stat
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gather3d.errors import ConfigError
from gather3d.keys import RunKeys, parse_robot_id

WORLD = "world"
OBSERVER = "observer"
ORCHESTRATOR = "orchestrator"
CLAIMANT = "claimant"
"""A robot host before it knows its robots' ids: may only ask the world for a robot id (and its credentials)."""
ROUTER = "router"
"""A router of the run linking to another: may carry every key of the run, both ways."""
SECRETS_DIR = "secrets"
ROUTER_USERS_FILE = "router-users.txt"
ROUTER_IDS_FILE = "router-ids.txt"
ROUTER_SLOTS = 8
"""Zenoh ids made for a run's routers (``gather3d router --router-index 0..7``).

A router that *opens* a link to another cannot authenticate it by user (usrpwd
authenticates the opening side only), so its access control recognises the
other router by its Zenoh id: every router of the run takes one of these
random ids as its own, and trusts them all. They are kept with the passwords:
a process that knew one and held the credentials of any user of the run
could pass for a router."""
_ROUTER_MESSAGES = (
    "put",
    "query",
    "reply",
    "declare_subscriber",
    "declare_queryable",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)
_MAX_FILE_BYTES = 64 * 1024


def robot_user(robot_id: int) -> str:
    """The Zenoh user of robot ``robot_id``: ``robot-<id>``."""
    if isinstance(robot_id, bool) or not isinstance(robot_id, int) or robot_id < 0:
        raise ValueError(f"robot_id must be an int >= 0, got {robot_id!r}")
    return f"robot-{robot_id}"


def principals(n_robots: int) -> tuple[str, ...]:
    """Every Zenoh user of a run of ``n_robots`` robots: world, observer, orchestrator, claimant, router,
    robot-0..robot-(n-1)."""
    return (WORLD, OBSERVER, ORCHESTRATOR, CLAIMANT, ROUTER, *(robot_user(k) for k in range(_check_n(n_robots))))


@dataclass(frozen=True)
class Credentials:
    """One Zenoh user and its password (never shown by ``repr``).

    ``user`` is non-empty, without ``:`` or whitespace (the router's dictionary
    is ``user:password`` lines); ``password`` is non-empty, without line breaks.
    """

    user: str
    password: str = field(repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.user, str) or not self.user or ":" in self.user or any(c.isspace() for c in self.user):
            raise ConfigError(f"credentials user must be a non-empty string without ':' or spaces, got {self.user!r}")
        if not isinstance(self.password, str) or not self.password or "\n" in self.password or "\r" in self.password:
            raise ConfigError(f"credentials password of {self.user!r} must be a non-empty one-line string")


def write_credentials(path: Path, creds: Credentials) -> None:
    """Write ``creds`` as JSON ``{"user", "password"}`` to ``path``, owner-only (0600), replacing it atomically.

    A missing directory is created owner-only (0700); an existing one is left as it is.
    """
    _write_private(path, json.dumps({"user": creds.user, "password": creds.password}) + "\n")


def load_credentials(path: Path) -> Credentials:
    """The credentials in ``path`` (as written by :func:`write_credentials`).

    Raises ConfigError, with a one-line message naming the file, when it is
    missing or unreadable, is readable or writable by group or others (like
    ssh, a secret others can read is refused: ``chmod 600`` it), is not JSON,
    or is not an object with exactly the string fields ``user`` and ``password``.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)  # a FIFO must not block: it is refused below
    except FileNotFoundError:
        raise ConfigError(f"credentials file {path} does not exist") from None
    except OSError as exc:
        raise ConfigError(f"credentials file {path} cannot be read: {exc.strerror}") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise ConfigError(f"credentials file {path} is not a regular file")
        if mode & 0o077:
            raise ConfigError(
                f"credentials file {path} has permissions {stat.S_IMODE(mode):04o}, open to group or others: "
                f"refused (chmod 600 {path})"
            )
        with os.fdopen(os.dup(fd), "rb") as f:
            data = f.read(_MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"credentials file {path} cannot be read: {exc.strerror}") from None
    finally:
        os.close(fd)
    if len(data) > _MAX_FILE_BYTES:
        raise ConfigError(f"credentials file {path} is larger than {_MAX_FILE_BYTES} bytes")
    try:
        doc = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(f"credentials file {path} is not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"credentials file {path} is not valid JSON: {exc.msg} (line {exc.lineno})") from None
    if (
        not isinstance(doc, dict)
        or set(doc) != {"user", "password"}
        or not all(isinstance(v, str) for v in doc.values())
    ):
        got = sorted(doc) if isinstance(doc, dict) else type(doc).__name__
        raise ConfigError(
            f"credentials file {path} must hold a JSON object with exactly the string fields user and password, "
            f"got {got}"
        )
    try:
        return Credentials(user=doc["user"], password=doc["password"])
    except ConfigError as exc:
        raise ConfigError(f"credentials file {path}: {exc}") from None


@dataclass(frozen=True, kw_only=True)
class RunSecrets:
    """The credential files of one run: ``directory/<user>.json`` per principal and the router's dictionary.

    Made by :meth:`create`; the passwords live in the files only.
    """

    directory: Path
    n_robots: int

    def __post_init__(self) -> None:
        _check_n(self.n_robots)

    @classmethod
    def create(cls, run_dir: Path, *, n_robots: int) -> RunSecrets:
        """New random passwords for every principal of a run, written under ``run_dir/secrets/`` (0700, files 0600).

        Files of an earlier run in the same directory are replaced.
        """
        run_secrets = cls(directory=Path(run_dir) / SECRETS_DIR, n_robots=n_robots)
        _private_dir(run_secrets.directory, existing_too=True)
        lines = []
        for user in run_secrets.users:
            creds = Credentials(user=user, password=_random.token_urlsafe(24))
            write_credentials(run_secrets.path_for(user), creds)
            lines.append(f"{creds.user}:{creds.password}\n")
        _write_private(run_secrets.dictionary_file, "".join(lines))
        _write_private(run_secrets.router_ids_file, "".join(f"{_router_id()}\n" for _ in range(ROUTER_SLOTS)))
        return run_secrets

    @property
    def users(self) -> tuple[str, ...]:
        """The principals of this run (see :func:`principals`)."""
        return principals(self.n_robots)

    @property
    def dictionary_file(self) -> Path:
        """The router's ``user:password`` file (``transport/auth/usrpwd/dictionary_file``)."""
        return self.directory / ROUTER_USERS_FILE

    @property
    def router_ids_file(self) -> Path:
        """The Zenoh ids of the run's routers, one a line (see :data:`ROUTER_SLOTS`)."""
        return self.directory / ROUTER_IDS_FILE

    def router_ids(self) -> tuple[str, ...]:
        """The run's router ids (empty for secrets made before routers had them); ConfigError if malformed."""
        path = self.router_ids_file
        if not path.exists():
            return ()
        try:
            lines = path.read_text(encoding="ascii").split()
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{path}: cannot read it ({exc})") from None
        if not all(len(z) == 32 and z[0] != "0" and all(c in "0123456789abcdef" for c in z) for z in lines):
            raise ConfigError(f"{path}: expected one 32-digit lowercase hex Zenoh id a line (not starting with 0)")
        return tuple(lines)

    def path_for(self, user: str) -> Path:
        """The credentials file of ``user`` (e.g. ``"robot-3"``); ValueError if ``user`` is no principal of the run."""
        robot = user.removeprefix("robot-")
        if user not in (WORLD, OBSERVER, ORCHESTRATOR, CLAIMANT, ROUTER) and (
            robot == user or parse_robot_id(robot, n_robots=self.n_robots) is None
        ):
            raise ValueError(f"{user!r} is not a principal of a run of {self.n_robots} robots")
        return self.directory / f"{user}.json"

    def credentials(self, user: str) -> Credentials:
        """The credentials of ``user``, read back from its file."""
        return load_credentials(self.path_for(user))


def acl_settings(keys: RunKeys, n_robots: int, *, router_ids: Sequence[str] = ()) -> dict[str, Any]:
    """The router's ``access_control`` section for a run: default deny, each principal its row and nothing more.

    - world: serves queries on ``world/control`` and every robot's look and
      move; puts ``world/state``, ``world/events``, ``control`` and each
      robot's ``move_end``; its token ``world/alive``; watches robots' tokens and the orchestrator's.
    - robot K: queries its own look and move (and gets the replies);
      subscribes to ``control`` and its own ``move_end``; puts its own
      telemetry; its own token; watches ``world/alive``.
    - observer: subscribes to ``world/events``, ``world/state`` and every
      robot's telemetry; its token ``observer/alive``; watches ``world/alive``.
    - orchestrator: queries ``world/control``, ``world/config`` and
      ``world/log``; its token ``orchestrator/alive``; watches the world's, the
      robots' and the observer's tokens.
    - observer: also queries ``world/config``.
    - claimant (a robot host): queries ``world/claim``; watches ``world/alive``.
    - router (another router of the run, logged in as ``router`` or known by
      one of ``router_ids``): every message of a router link, both ways, on
      every key of the run. The routers of a run each enforce this same table
      for their own clients, so a link forwards only what some row allowed.

    On one machine (``gather3d run``) the world's session is itself a router of
    the run (``world --robots-listen``), logged in to the embedded router as
    ``router`` and enforcing this table for the robots that connect to it; the
    world's row applies where the world is a client (a deployment's routers).

    Every rule allows one flow, so no rule grants more than its row (a rule
    allows all its messages x flows x keys). The world, observer and
    orchestrator rules are per run; robots share the rules on keys without an
    id and have 6 rules, 1 subject and 1 policy each (the ACL has no per-user
    templating). Besides its row, a principal that publishes is told which
    subscribers exist on its keys (egress ``declare_subscriber``): a robot
    learns that someone subscribes ``robot/*/decision``, no data.
    """
    n = _check_n(n_robots)
    robots = [robot_user(k) for k in range(n)]
    served = [keys.world_control, keys.look_pattern, keys.move_pattern, keys.world_config, keys.world_log, keys.claim]
    world_puts = [keys.world_events, keys.control, *(keys.move_end(k) for k in range(n))]
    observed = [keys.world_events, keys.telemetry_pattern]
    acl = _Acl()
    acl.allow([WORLD], "world/serve", ["declare_queryable", "reply"], "ingress", served)
    acl.allow([WORLD], "world/asked", ["query"], "egress", served)
    acl.allow([WORLD], "world/publish", ["put"], "ingress", world_puts)
    acl.allow([WORLD], "world/subscribers", ["declare_subscriber"], "egress", world_puts)
    acl.allow([WORLD], "world/token", ["liveliness_token"], "ingress", [keys.world_alive, keys.run_started])
    acl.watch([WORLD], "world/watch", [keys.robot_alive_pattern, keys.orchestrator_alive])
    # A restarted world lists the robot tokens present (those that died while it was down crash).
    acl.allow([WORLD], "world/list-robots", ["liveliness_query"], "ingress", [keys.robot_alive_pattern])
    acl.allow([OBSERVER], "observer/subscribe", ["declare_subscriber"], "ingress", observed)
    acl.allow([OBSERVER], "observer/receive", ["put"], "egress", observed)
    acl.allow([OBSERVER], "observer/token", ["liveliness_token"], "ingress", [keys.observer_alive])
    acl.allow([ORCHESTRATOR], "orchestrator/token", ["liveliness_token"], "ingress", [keys.orchestrator_alive])
    asked = [keys.world_control, keys.world_config, keys.world_log]
    acl.allow([ORCHESTRATOR], "orchestrator/ask", ["query"], "ingress", asked)
    acl.allow([ORCHESTRATOR], "orchestrator/answers", ["reply"], "egress", asked)
    acl.allow([OBSERVER], "observer/ask", ["query"], "ingress", [keys.world_config])
    acl.allow([OBSERVER], "observer/answers", ["reply"], "egress", [keys.world_config])
    acl.allow([CLAIMANT], "claimant/ask", ["query"], "ingress", [keys.claim])
    acl.allow([CLAIMANT], "claimant/answers", ["reply"], "egress", [keys.claim])
    acl.allow([ROUTER], "router/in", _ROUTER_MESSAGES, "ingress", [keys.everything])
    acl.allow([ROUTER], "router/out", _ROUTER_MESSAGES, "egress", [keys.everything])
    acl.watch([ORCHESTRATOR], "orchestrator/watch", [keys.world_alive, keys.robot_alive_pattern, keys.observer_alive])
    acl.watch([OBSERVER, CLAIMANT, *robots], "watch-world", [keys.world_alive, keys.run_started])
    acl.allow(robots, "robots/subscribers", ["declare_subscriber"], "egress", [keys.telemetry_pattern])
    for k, user in enumerate(robots):
        own = [keys.look(k), keys.move(k)]
        listens = [keys.control, keys.move_end(k)]
        acl.allow([user], f"{user}/ask", ["query"], "ingress", own)
        acl.allow([user], f"{user}/answers", ["reply"], "egress", own)
        acl.allow([user], f"{user}/subscribe", ["declare_subscriber"], "ingress", listens)
        acl.allow([user], f"{user}/receive", ["put"], "egress", listens)
        acl.allow([user], f"{user}/publish", ["put"], "ingress", [keys.telemetry(k)])
        acl.allow([user], f"{user}/token", ["liveliness_token"], "ingress", [keys.robot_alive(k)])
    return acl.settings(principals(n), extra_subjects={ROUTER: [{"zids": list(router_ids)}] if router_ids else []})


def router_security_settings(secrets: RunSecrets, keys: RunKeys, n_robots: int) -> dict[str, Any]:
    """``insert_json5`` key -> value pairs for the run's router: its user dictionary and :func:`acl_settings`."""
    if n_robots != secrets.n_robots:
        raise ValueError(f"the secrets are for {secrets.n_robots} robots, the ACL asked for {n_robots}")
    return {
        "transport/auth/usrpwd/dictionary_file": str(secrets.dictionary_file),
        "access_control": acl_settings(keys, n_robots, router_ids=secrets.router_ids()),
    }


def client_auth_settings(creds: Credentials) -> dict[str, Any]:
    """``insert_json5`` key -> value pairs that make a session log in as ``creds``."""
    return {"transport/auth/usrpwd/user": creds.user, "transport/auth/usrpwd/password": creds.password}


class _Acl:
    """Rules as they are added, and for each user the ids of the rules that apply to it."""

    def __init__(self) -> None:
        self.rules: list[dict[str, Any]] = []
        self.rule_ids_of: dict[str, list[str]] = {}

    def allow(
        self, users: Sequence[str], rule_id: str, messages: Sequence[str], flow: str, key_exprs: Iterable[str]
    ) -> None:
        """Allow ``users`` the ``messages`` in ``flow`` (``ingress`` or ``egress``) on keys ``key_exprs`` include."""
        self.rules.append(
            {
                "id": rule_id,
                "messages": list(messages),
                "flows": [flow],
                "permission": "allow",
                "key_exprs": list(key_exprs),
            }
        )
        for user in users:
            self.rule_ids_of.setdefault(user, []).append(rule_id)

    def watch(self, users: Sequence[str], rule_id: str, key_exprs: Sequence[str]) -> None:
        """Allow a liveliness subscriber on ``key_exprs``: declaring it, and being told of the tokens."""
        self.allow(users, f"{rule_id}/subscribe", ["declare_liveliness_subscriber"], "ingress", key_exprs)
        self.allow(users, f"{rule_id}/tokens", ["liveliness_token"], "egress", key_exprs)

    def settings(
        self, users: Sequence[str], *, extra_subjects: dict[str, list[dict[str, Any]]] | None = None
    ) -> dict[str, Any]:
        """The ``access_control`` section: default deny, one subject and one policy per user.

        ``extra_subjects`` gives a user more ways to be recognised than its
        user name (``{"zids": [...]}``): subjects ``<user>#1``, ... under the same policy.
        """
        extra = extra_subjects or {}
        subjects: list[dict[str, Any]] = []
        policies: list[dict[str, Any]] = []
        for user in users:
            ids = [user]
            subjects.append({"id": user, "usernames": [user]})
            for i, more in enumerate(extra.get(user, []), start=1):
                ids.append(f"{user}#{i}")
                subjects.append({"id": ids[-1], **more})
            policies.append({"id": user, "rules": self.rule_ids_of[user], "subjects": ids})
        return {
            "enabled": True,
            "default_permission": "deny",
            "rules": self.rules,
            "subjects": subjects,
            "policies": policies,
        }


def _router_id() -> str:
    """A random Zenoh id: 32 hex digits, the first not 0 (Zenoh refuses a "leading 0")."""
    return f"{_random.choice('123456789abcdef')}{_random.token_hex(16)[1:]}"


def _check_n(n_robots: int) -> int:
    if isinstance(n_robots, bool) or not isinstance(n_robots, int) or n_robots < 1:
        raise ValueError(f"n_robots must be an int >= 1, got {n_robots!r}")
    return n_robots


def _private_dir(path: Path, *, existing_too: bool) -> None:
    """Create ``path`` (and parents) owner-only (0700) if missing; ``existing_too`` makes an existing one so too."""
    try:
        missing = not path.exists()
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        if path.is_symlink() or not path.is_dir():
            raise ConfigError(f"secrets directory {path} is not a directory")
        if missing or existing_too:
            os.chmod(path, 0o700)  # mkdir's mode goes through the umask
    except OSError as exc:
        raise ConfigError(f"secrets directory {path} cannot be made owner-only: {exc.strerror}") from None


def _write_private(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` with mode 0600 from the first byte (a new file, then renamed over ``path``)."""
    _private_dir(path.parent, existing_too=False)
    tmp = path.with_name(f".{path.name}.{_random.token_hex(8)}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as exc:
        raise ConfigError(f"cannot write {path}: {exc.strerror}") from None
    try:
        try:
            os.fchmod(fd, 0o600)  # the umask can only remove bits; make the mode exact
            with os.fdopen(os.dup(fd), "w", encoding="utf-8") as f:
                f.write(text)  # no fsync: the secrets of a run are made again for the next run
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise ConfigError(f"cannot write {path}: {exc.strerror}") from None
