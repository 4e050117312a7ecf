"""Pairs each world ``decision`` event with its geometry, live or from the event log.

A decision's geometry needs three things: the robot's position at its Look
(the world's ``look`` event, matched by ``robot_id`` and ``msg_id`` =
``look_msg_id``), the time to show it at (the world's ``decision`` event,
matched by ``robot_id`` and ``msg_id``), and the reasons (the robot's
telemetry, or the rule run again on the Look's snapshot). The snapshot is
not in the ``look`` event: the matcher replays every event it is fed
through a :class:`~gather3d.replay.SnapshotReplay` (made at ``run_start``)
and keeps the rebuilt snapshot with the Look (an old log's ``look`` carries
its own, which is used instead).

With ``use_telemetry`` (the live observer), a decision waits for its
telemetry; if that never comes (telemetry is sent with congestion control
DROP) it is recomputed from its Look once the same robot has made
``WAITING_PER_ROBOT`` newer decisions, or at :meth:`DecisionMatcher.flush`.
(Telemetry and events travel on different subscriptions, so a robot's
telemetry may arrive after its next Look, even after its next decision.) Without it (``gather3d record``) every decision
is recomputed at once. Memory is bounded: a few Looks per robot, and at most
``capacity`` waiting items of each sort.

Given a :class:`~observer.untrusted.Faults`, an unexpected exception while
making one decision's geometry (a bug, or input the checks let through that
the rule cannot handle) is counted there and that decision skipped; without
one it propagates.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from gather3d.errors import ProtocolError
from gather3d.events import Event
from gather3d.geometry import Array
from gather3d.messages import check_point
from gather3d.replay import SnapshotReplay
from gather3d.rule import Rule
from observer.decisions import DecisionGeometry, from_look_event, from_telemetry
from observer.untrusted import Faults

log = logging.getLogger(__name__)

LOOKS_PER_ROBOT = 4


@dataclass(frozen=True)
class Ready:
    """A decision to log at the time (``seq``, ``t_s``) of its ``decision`` event."""

    geometry: DecisionGeometry
    seq: int
    t_s: float


Key = tuple[int, int]
SeenLook = tuple[Event, Array | None]
"""A ``look`` event and the snapshot it was served (None: none could be rebuilt)."""


@dataclass(frozen=True)
class _Waiting:
    """A decision event, its Look, and since when (caller's clock) it waits for telemetry."""

    decision: Event
    look: SeenLook
    since_s: float


class DecisionMatcher:
    """See the module docstring. Feed every event to :meth:`on_event` and every
    telemetry message to :meth:`on_telemetry`; both return what is ready to log."""

    def __init__(
        self,
        rule: Rule,
        *,
        use_telemetry: bool,
        wait_s: float = 2.0,
        capacity: int = 4096,
        faults: Faults | None = None,
    ) -> None:
        self.rule = rule
        self.faults = faults
        self.use_telemetry = use_telemetry
        self.wait_s = wait_s
        self.capacity = capacity
        self._looks: dict[int, OrderedDict[int, SeenLook]] = {}
        self._replay: SnapshotReplay | None = None
        self._decisions: OrderedDict[Key, _Waiting] = OrderedDict()
        self._telemetry: OrderedDict[Key, Mapping[str, Any]] = OrderedDict()
        self.from_telemetry = 0
        self.recomputed = 0
        self.unmatched = 0
        self.malformed = 0

    def on_event(self, event: Event, *, now_s: float = 0.0) -> list[Ready]:
        kind = event.get("kind")
        snapshot = self._replayed(event)
        robot_id = event.get("robot_id")
        if not isinstance(robot_id, int) or isinstance(robot_id, bool):
            return []
        if kind == "look":
            looks = self._looks.setdefault(robot_id, OrderedDict())
            looks[int(event.get("msg_id", -1))] = (event, snapshot)
            while len(looks) > LOOKS_PER_ROBOT:
                looks.popitem(last=False)
            return []
        if kind != "decision":
            return []
        key = (robot_id, int(event.get("msg_id", -1)))
        look = self._look_for(event)
        if look is None:
            self.unmatched += 1
            return []
        if not self.use_telemetry:
            return self._recompute(event, look)
        message = self._telemetry.pop(key, None)
        if message is not None:
            return self._from_message(event, look, message)
        _put(self._decisions, key, _Waiting(event, look, now_s), self.capacity)
        return []

    def on_telemetry(self, message: Mapping[str, Any]) -> list[Ready]:
        robot_id, msg_id = message.get("robot_id"), message.get("msg_id")
        if not isinstance(robot_id, int) or not isinstance(msg_id, int):
            self.malformed += 1
            return []
        key = (robot_id, msg_id)
        waiting = self._decisions.pop(key, None)
        if waiting is not None:
            return self._from_message(waiting.decision, waiting.look, message)
        _put(self._telemetry, key, message, self.capacity)
        return []

    @property
    def waiting(self) -> int:
        """Decisions still waiting for their telemetry."""
        return len(self._decisions)

    def flush(self) -> list[Ready]:
        """Recompute every decision still waiting for its telemetry."""
        ready: list[Ready] = []
        while self._decisions:
            _, w = self._decisions.popitem(last=False)
            ready += self._recompute(w.decision, w.look)
        self._telemetry.clear()
        return ready

    def expire(self, now_s: float, *, caught_up: bool = True) -> list[Ready]:
        """Recompute the decisions that have waited ``wait_s`` or more for their telemetry.

        ``caught_up`` says the caller has handled everything that has arrived: a
        telemetry message still in the caller's queue is not late, so a caller
        that is behind expires only decisions five times older.
        """
        limit_s = self.wait_s if caught_up else 5.0 * self.wait_s
        ready: list[Ready] = []
        while self._decisions:
            key, w = next(iter(self._decisions.items()))
            if now_s - w.since_s < limit_s:
                break  # oldest first: the rest waited less
            del self._decisions[key]
            ready += self._recompute(w.decision, w.look)
        return ready

    def _replayed(self, event: Event) -> Array | None:
        """Feed ``event`` to the replay (made at ``run_start``); a ``look``'s snapshot, else None."""
        try:
            if event.get("kind") == "run_start":
                self._replay = SnapshotReplay(event["positions"])  # row order is no matter here
                return None
            return None if self._replay is None else self._replay.apply(event)
        except (KeyError, TypeError, ValueError) as exc:
            log.debug("cannot replay a %s event: %s", event.get("kind"), exc)
            self.malformed += 1
            return None

    def _look_for(self, decision: Event) -> SeenLook | None:
        looks = self._looks.get(int(decision["robot_id"]))
        return None if looks is None else looks.get(int(decision.get("look_msg_id", -1)))

    def _from_message(self, decision: Event, look: SeenLook, message: Mapping[str, Any]) -> list[Ready]:
        try:
            pos = np.array(check_point(look[0].get("pos"), name="look pos"), dtype=np.float64)
            geometry = from_telemetry(message, pos_at_look=pos)
        except ProtocolError as exc:
            log.warning("bad decision telemetry from robot %s: %s", decision.get("robot_id"), exc)
            self.malformed += 1
            return self._recompute(decision, look)
        except Exception as exc:
            if self.faults is None:
                raise
            self.faults.internal_error("placing a decision's telemetry", exc)
            return self._recompute(decision, look)
        self.from_telemetry += 1
        return [Ready(geometry, int(decision.get("seq", 0)), float(decision.get("t_s", 0.0)))]

    def _recompute(self, decision: Event, look: SeenLook) -> list[Ready]:
        destination = decision.get("destination")
        try:
            dest = None if destination is None else np.array(check_point(destination), dtype=np.float64)
            geometry = from_look_event(look[0], rule=self.rule, destination=dest, snapshot=look[1])
        except (ProtocolError, ValueError) as exc:
            log.warning("cannot recompute decision of robot %s: %s", decision.get("robot_id"), exc)
            self.malformed += 1
            return []
        except Exception as exc:
            if self.faults is None:
                raise
            self.faults.internal_error("recomputing a decision", exc)
            return []
        self.recomputed += 1
        return [Ready(geometry, int(decision.get("seq", 0)), float(decision.get("t_s", 0.0)))]

    def counts(self) -> dict[str, int]:
        return {
            "decisions_from_telemetry": self.from_telemetry,
            "decisions_recomputed": self.recomputed,
            "decisions_unmatched": self.unmatched,
            "decisions_malformed": self.malformed,
        }


def _put(store: OrderedDict[Key, Any], key: Key, value: Any, capacity: int) -> None:
    store[key] = value
    while len(store) > capacity:
        store.popitem(last=False)
