"""The event schema: one definition per kind of event the world records, with the type of every field.

An event is a map: ``seq`` (0, 1, 2, ... in the order written), ``t_s``
(seconds since the run started: wall time for the zenoh engine, simulated time
for the sim engine), ``kind`` and the fields its :class:`Kind` lists, every one
present. Points are ``[x, y, z]`` in the world frame. ``tm`` and ``t_end_m``
are the world's model times (``t_s`` is model time minus the start time,
which rounds): a Look's snapshot is not recorded but rebuilt exactly from them
and the motion events (:mod:`gather3d.replay`).

This table is the one place the fields are named: the world's builders
(:mod:`world.events`) fill it, the log's codec (:mod:`gather3d.eventlog`)
stores it, the observer checks what it receives against it
(:mod:`observer.untrusted`), and ``docs/world.md`` describes it in prose.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

FieldType = Literal[
    "robot",  # a robot id in [0, n)
    "robot?",  # a robot id or null
    "id",  # a message id: an int in [0, 2**53]
    "id?",  # a message id or null
    "int",  # a count >= 0
    "time",  # seconds (t_s or a model time): a finite number
    "float",  # a finite number
    "bool",
    "str",
    "point",  # [x, y, z], finite
    "positions",  # one point per robot, index = robot_id
    "points",  # a list of points
    "bools",  # one per robot, index = robot_id
    "ints",  # counts, one per robot, index = robot_id
    "map",  # a JSON object (the run's configuration)
]

Event = dict[str, Any]


@dataclass(frozen=True)
class Kind:
    """One kind of event: its name, its code in the binary log, and its fields in their stored order.

    ``optional`` fields may be absent (``look.snapshot``: only logs written with
    ``GATHER3D_LOG_SNAPSHOTS=1``, or logs from before snapshots were rebuilt).
    """

    name: str
    code: int
    fields: tuple[tuple[str, FieldType], ...]
    optional: tuple[tuple[str, FieldType], ...] = ()

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.fields)


KINDS: tuple[Kind, ...] = (
    Kind(
        "run_start",
        1,
        (("run_id", "str"), ("config", "map"), ("positions", "positions"), ("contact_tol", "float")),
        optional=(("tm", "time"), ("wall_s", "float")),
    ),
    Kind("join", 2, (("robot_id", "robot"),)),
    Kind(
        "look",
        3,
        (("robot_id", "robot"), ("msg_id", "id"), ("pos", "point"), ("tm", "time")),
        optional=(("snapshot", "points"),),
    ),
    Kind(
        "decision",
        4,
        (
            ("robot_id", "robot"),
            ("msg_id", "id"),
            ("look_msg_id", "id"),
            ("case", "str"),
            ("destination", "point"),
            ("null_move", "bool"),
        ),
    ),
    Kind(
        "move_start",
        5,
        (
            ("robot_id", "robot"),
            ("msg_id", "id"),
            ("from", "point"),
            ("to", "point"),
            ("stop_at", "point"),
            ("requested_distance", "float"),
            ("actual_distance", "float"),
            ("truncated", "bool"),
            ("duration_s", "time"),
            ("tm", "time"),
            ("t_end_m", "time"),
        ),
    ),
    Kind(
        "move_end",
        6,
        (
            ("robot_id", "robot"),
            ("msg_id", "id"),
            ("pos", "point"),
            ("distance", "float"),
            ("snapped", "bool"),
            ("null_move", "bool"),
        ),
    ),
    Kind(
        "crash",
        7,
        (("robot_id", "robot"), ("pos", "point"), ("cause", "str"), ("mid_move", "bool"), ("move_msg_id", "id?")),
        optional=(("tm", "time"),),
    ),
    Kind("rejected", 8, (("robot_id", "robot?"), ("code", "str"), ("reason", "str"), ("request", "str"))),
    Kind("gathered", 9, (("point", "point"),)),
    Kind(
        "run_end",
        10,
        (
            ("reason", "str"),
            ("positions", "positions"),
            ("alive", "bools"),
            ("cycles", "ints"),
            ("rejected", "int"),
            ("internal_errors", "int"),
        ),
    ),
    Kind(
        "world_restarted",
        12,
        (("restart", "int"), ("down_s", "time"), ("torn_bytes", "int"), ("tm", "time"), ("wall_s", "float")),
    ),
    Kind("rejoin", 13, (("robot_id", "robot"), ("away_s", "time"), ("crashed", "bool"))),
)
"""Every kind. ``run_end.reason``: ``gathered``, ``time_limit``, ``stopped``, ``orchestrator_lost``, ...;
``crash.cause``: ``plan`` or ``killed`` (unreachable for longer than the run's ``unreachable_s``);
``rejoin``: a robot's token back after ``away_s`` (``crashed``: it had been declared crashed, and stays so);
``run_start.tm`` and ``crash.tm`` are model times (a restarted world rebuilds its model from them
exactly, :mod:`world.resume`), ``run_start.wall_s`` and ``world_restarted.wall_s`` the wall clock
(seconds since the epoch) at that model time ``tm`` (the zenoh world only: how a restarted world knows
how long it was down); ``world_restarted``: the ``restart``-th restart from the log, ``down_s`` seconds
after the log's last event (the world died in between), ``torn_bytes`` of a torn last record cut away
first; ``move_start.to`` is the requested destination, ``stop_at`` where the truncation policy stops it
(a null move: both equal ``from``, ``duration_s`` 0)."""

BY_NAME: dict[str, Kind] = {k.name: k for k in KINDS}
BY_CODE: dict[int, Kind] = {k.code: k for k in KINDS}
EVENT_KINDS = frozenset(BY_NAME)


def kind_of(name: str) -> Kind:
    """The :class:`Kind` named ``name``; ValueError for a name the schema does not define."""
    try:
        return BY_NAME[name]
    except KeyError:
        raise ValueError(f"unknown event kind {name!r}") from None
