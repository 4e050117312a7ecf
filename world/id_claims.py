"""Robot ids handed out to robot hosts, and the other things the world serves to processes started elsewhere.

A robot host that does not know which robots it runs (``gather3d robots
--claim N``, identical containers scaled by compose) asks the world on
``keys.claim`` for a free id; one that does (``--ids 0-49``) asks for those.
:class:`ClaimDesk` decides: an id is handed out once, whether to a claim or
to a robot that joined with its own spec file (its liveliness token), so two
processes never play the same robot. A refused claim changes nothing and is
counted (``refused``, by code). The reply carries the robot's own share of the
run (:class:`~gather3d.config.RobotSpec`) and, on a secured run, its Zenoh
credentials, read from the run's secrets (the world is the run's authority:
it holds them; the router lets only the ``claimant`` user ask, and the reply
goes to the asker alone).

:func:`log_chunk` serves the event log by byte offset (``keys.world_log``)
so ``gather3d drive`` on another host can write the results directory.
Everything here is pure apart from reading files; the Zenoh side is
``world/service.py``.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

from gather3d import messages
from gather3d.config import RobotSpec, RunConfig
from gather3d.errors import ConfigError, ProtocolError
from transport.security import RunSecrets, robot_user

MAX_CLAIM_BYTES = 256
LOG_CHUNK_BYTES = 128 * 1024
"""Bytes of the event log per reply (a 50-robot run's log is a few MB): small enough that a reply
is a few fragments, so a congested link rarely drops it (the reader asks again if it does)."""


class ClaimDesk:
    """Which robot ids of a run of ``config.n_robots`` are taken; answers ``claim`` requests.

    ``secrets`` (a secured run's) gives each granted robot its credentials;
    without it (an open run) the reply's ``credentials`` is nil.
    """

    def __init__(self, config: RunConfig, *, secrets: RunSecrets | None) -> None:
        if secrets is not None and secrets.n_robots != config.n_robots:
            raise ConfigError(f"the secrets are for {secrets.n_robots} robots, the run has {config.n_robots}")
        self._config = config
        self._secrets = secrets
        self._lock = threading.Lock()
        self.taken: set[int] = set()
        self.granted: list[int] = []
        """Ids handed out by claims, in order."""
        self.refused: dict[str, int] = {}
        """Refused claims by code."""

    def joined(self, robot_id: int) -> None:
        """Robot ``robot_id`` declared its token (started with its spec file, or after a claim): taken."""
        with self._lock:
            self.taken.add(robot_id)

    def handle(self, payload: bytes) -> tuple[bool, bytes]:
        """A ``claim`` request's answer: (ok, reply bytes); a refusal is an ``error`` reply and is counted."""
        try:
            msg = messages.decode(payload, expect="claim", max_bytes=MAX_CLAIM_BYTES)
            wanted = None if msg.get("robot_id") is None else messages.field_int(msg, "robot_id")
        except ProtocolError as exc:
            return False, self._refuse("bad_request", str(exc)[:200])
        n = self._config.n_robots
        with self._lock:
            if wanted is None:
                free = next((k for k in range(n) if k not in self.taken), None)
                if free is None:
                    return False, self._refuse("no_free_robot", f"all {n} robots of the run are taken")
                robot_id = free
            elif wanted >= n:
                return False, self._refuse("unknown_robot", f"robot {wanted} is not a robot of this run (0..{n - 1})")
            elif wanted in self.taken:
                return False, self._refuse("taken", f"robot {wanted} is already taken")
            else:
                robot_id = wanted
            try:
                credentials = self._credentials(robot_id)
            except ConfigError as exc:
                return False, self._refuse("unavailable", str(exc)[:200])
            self.taken.add(robot_id)
            self.granted.append(robot_id)
        spec = RobotSpec.for_robot(self._config, robot_id).to_dict()
        return True, messages.encode("claimed", robot_id=robot_id, spec=spec, credentials=credentials)

    def _credentials(self, robot_id: int) -> dict[str, str] | None:
        if self._secrets is None:
            return None
        creds = self._secrets.credentials(robot_user(robot_id))
        return {"user": creds.user, "password": creds.password}

    def _refuse(self, code: str, reason: str) -> bytes:
        self.refused[code] = self.refused.get(code, 0) + 1
        return messages.error(code, reason)

    def stats(self) -> dict[str, Any]:
        """What was granted and refused (written to ``id_claims.json`` at the world's exit)."""
        with self._lock:
            return {"granted": list(self.granted), "refused": dict(self.refused), "taken": sorted(self.taken)}


def config_reply(config: RunConfig) -> bytes:
    """The answer to any query on ``keys.world_config``."""
    return messages.encode("run_config", config=config.to_dict())


def log_chunk(path: Path, payload: bytes, *, complete: bool) -> tuple[bool, bytes]:
    """A ``log_read`` request's answer: the bytes of ``path`` from the asked offset (at most
    :data:`LOG_CHUNK_BYTES`); ``complete`` (the run has ended and the log is flushed) marks the last chunk."""
    try:
        msg = messages.decode(payload, expect="log_read", max_bytes=MAX_CLAIM_BYTES)
        offset = messages.field_int(msg, "offset", maximum=2**48)
    except ProtocolError as exc:
        return False, messages.error("bad_request", str(exc)[:200])
    try:
        with path.open("rb") as f:
            f.seek(offset)
            data = f.read(LOG_CHUNK_BYTES)
            at_end = not f.read(1)
    except FileNotFoundError:
        data, at_end = b"", True
    except OSError as exc:
        return False, messages.error("unavailable", f"cannot read the event log: {exc.strerror}")
    return True, messages.encode("log_chunk", offset=offset, data=data, complete=complete and at_end)
