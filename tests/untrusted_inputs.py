"""A valid run and catalogues of malformed messages, for the observer's untrusted-input tests.

- :func:`valid_run`: a real run made by the sim engine (``sim.run.run_sim``: the world
  process's own core and the robots' own Compute step), its ``config.json`` and
  ``events.msgpack``, and the decision telemetry the robots would publish (world axes at
  the robot, as docs/protocol.md says; computed here with the run's rule in a frame
  whose axes are the world's, a legal robot frame).
- :func:`hostile_events` and :func:`hostile_telemetry`: labelled payloads (and keys)
  that the observer must refuse, built from that run's own messages with one thing wrong.
- :func:`robot_rows`: the ``/world/robots`` rows of a recording, read back with Rerun's reader.
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from gather3d import messages
from gather3d.config import CrashSpec, RunConfig
from gather3d.decision_io import decision_to_dict
from gather3d.eventlog import Event, events_path, read_events
from gather3d.keys import RunKeys
from gather3d.replay import looks_with_snapshots
from gather3d.rule import RULES
from gather3d.scenarios import SCENARIOS
from observer.decisions import self_index_of
from sim.run import run_sim

NAN, INF = float("nan"), float("inf")
HUGE = 2**64 - 1
"""The largest int msgpack holds (10**30 does not fit; it is tried in keys and in JSON lines instead)."""
MANY = 10**5
"""Points in a list far longer than any run's robots."""


@dataclass
class ValidRun:
    run_dir: Path
    config: RunConfig
    events: list[Event]
    telemetry: list[dict[str, Any]]
    """``decision`` telemetry (without ``v``/``type``), one per decision event, in the events' order."""

    @property
    def n(self) -> int:
        return self.config.n_robots

    @property
    def keys(self) -> RunKeys:
        return RunKeys(self.config.run_id)

    def first(self, kind: str) -> Event:
        return next(e for e in self.events if e["kind"] == kind)

    def play_order(self) -> list[tuple[str, dict[str, Any]]]:
        """``("event", event)`` and ``("telemetry", message)`` in the order the processes send them:
        a decision's telemetry right after its ``move_start`` (a robot publishes it on the ack)."""
        by_key = {(m["robot_id"], m["msg_id"]): m for m in self.telemetry}
        out: list[tuple[str, dict[str, Any]]] = []
        for e in self.events:
            out.append(("event", e))
            if e["kind"] == "move_start" and (e["robot_id"], e["msg_id"]) in by_key:
                out.append(("telemetry", by_key[(e["robot_id"], e["msg_id"])]))
        return out


def valid_run(run_dir: Path, *, n: int = 6, seed: int = 4, run_id: str = "untrusted") -> ValidRun:
    """A gathering run of ``n`` robots (one crashes in mid-move) written into ``run_dir``."""
    positions = SCENARIOS["cocircular-top"].positions(n, seed=seed)
    config = RunConfig(
        run_id=run_id,
        seed=seed,
        positions=tuple(tuple(float(v) for v in p) for p in positions),
        delta=0.05,
        speed=4.0,
        crashes=(CrashSpec(robot_id=2, at_s=0.1),),
        scenario="cocircular-top",
    )
    run_dir.mkdir(parents=True, exist_ok=True)
    config.save(run_dir / "config.json")
    run_sim(config, out_dir=run_dir, write_summary=False)
    events = list(read_events(events_path(run_dir)))
    return ValidRun(run_dir, config, events, _telemetry(events, config))


def _telemetry(events: list[Event], config: RunConfig) -> list[dict[str, Any]]:
    rule = RULES[config.algorithm]
    looks = {(e["robot_id"], e["msg_id"]): (e, snap) for e, snap in looks_with_snapshots(events)}
    out = []
    for e in events:
        if e["kind"] != "decision":
            continue
        look, served = looks[(e["robot_id"], e["look_msg_id"])]
        pos = np.array(look["pos"], dtype=np.float64)
        snapshot = np.unique(served, axis=0)
        decision = rule(snapshot, self_index=self_index_of(snapshot, pos))
        out.append(
            {
                "robot_id": e["robot_id"],
                "msg_id": e["msg_id"],
                "look_msg_id": e["look_msg_id"],
                "frame": "world_axes_at_robot",
                "decision": decision_to_dict(decision, to_out=lambda p, pos=pos: p - pos),
            }
        )
    return out


def _pack(value: Any) -> bytes:
    """Any value as msgpack, bypassing :func:`gather3d.messages.encode` (which only makes good envelopes)."""
    return bytes(msgpack.packb(value, use_bin_type=True))


def _event(e: Event, **changes: Any) -> bytes:
    return messages.encode("event", event={**e, **changes})


def _event_without(e: Event, name: str) -> bytes:
    return messages.encode("event", event={k: v for k, v in e.items() if k != name})


def _raw_map(good: dict[str, Any], last_key: str, last_value: bytes) -> bytes:
    """A msgpack map holding ``good``'s ``v`` and ``type`` and ``last_key`` with ``last_value``, packed by hand."""
    head = _pack("v") + _pack(good["v"]) + _pack("type") + _pack(good["type"])
    return b"\x83" + head + _pack(last_key) + last_value


def envelope_breakers(good: bytes) -> list[tuple[str, bytes]]:
    """Payloads refused before their fields are read; ``good`` is a valid message of the channel."""
    msg = msgpack.unpackb(good)
    body = "event" if msg["type"] == "event" else "decision"  # the field holding the message's content
    return [
        ("type is a list (the message that killed the observer)", _pack({"v": 1, "type": []})),
        ("type is a map", _pack({"v": 1, "type": {"a": 1}})),
        ("type is unknown", _pack({"v": 1, "type": "teleport"})),
        ("type missing", _pack({"v": 1})),
        ("random bytes", random.Random(7).randbytes(300)),
        ("truncated msgpack", good[: len(good) // 2]),
        ("empty payload", b""),
        ("msgpack nil", _pack(None)),
        ("msgpack list", _pack([1, "event"])),
        ("version 2", _pack({**msg, "v": 2})),
        ("version true", _pack({**msg, "v": True})),
        ("version 1.0", _pack({**msg, "v": 1.0})),
        ("version missing", _pack({k: v for k, v in msg.items() if k != "v"})),
        ("a state message", _pack({"v": 1, "type": "state", "seq": 1, "t_s": 0.0, "positions": []})),
        ("nested 50000 deep", _raw_map(msg, body, b"\x91" * 50_000 + b"\xc0")),
        ("int map keys", _raw_map(msg, body, _pack({1: 2}))),
        ("an ext type", _pack({**msg, body: msgpack.ExtType(5, b"xx")})),
        ("1 MB payload", _pack({**msg, "pad": "x" * 2**20})),
    ]


def hostile_events(run: ValidRun) -> list[tuple[str, bytes]]:
    """Labelled payloads for ``keys.world_events``, every one of which the observer must refuse."""
    n = run.n
    look, decision, move_start = run.first("look"), run.first("decision"), run.first("move_start")
    move_end, crash, start = run.first("move_end"), run.first("crash"), run.first("run_start")
    gathered, run_end, rejected = run.first("gathered"), run.first("run_end"), run.first("rejected")
    out = envelope_breakers(_event(look))
    out += [
        ("event is a list", messages.encode("event", event=[1, 2])),
        ("event missing", messages.encode("event")),
        ("kind is a list", _event(look, kind=[])),
        ("kind is a number", _event(look, kind=3)),
        ("kind is unknown", _event(look, kind="teleport")),
        ("kind is bytes", _event(look, kind=b"look")),
        ("seq -1", _event(look, seq=-1)),
        ("seq a string", _event(look, seq="5")),
        ("seq true", _event(look, seq=True)),
        ("seq 1.5", _event(look, seq=1.5)),
        ("seq 2**64-1", _event(look, seq=HUGE)),
        ("seq 2**53+1", _event(look, seq=2**53 + 1)),
        ("seq missing", _event_without(look, "seq")),
        ("t_s NaN", _event(look, t_s=NAN)),
        ("t_s infinite", _event(look, t_s=INF)),
        ("t_s 1e10 (beyond Rerun's clock)", _event(look, t_s=1e10)),
        ("t_s a string", _event(look, t_s="0")),
        ("t_s null", _event(look, t_s=None)),
        ("look pos NaN", _event(look, pos=[NAN, 0.0, 0.0])),
        ("look pos infinite", _event(look, pos=[0.0, INF, 0.0])),
        ("look pos absurd", _event(look, pos=[1e13, 0.0, 0.0])),
        ("look pos of 2 coordinates", _event(look, pos=[0.0, 0.0])),
        ("look pos holds a bool", _event(look, pos=[True, 0.0, 0.0])),
        ("look pos a string", _event(look, pos="0,0,0")),
        ("look pos missing", _event_without(look, "pos")),
        ("look snapshot of n+1 points", _event(look, snapshot=[look["pos"]] * (n + 1))),
        ("look snapshot of 10**5 points", _event(look, snapshot=[look["pos"]] * MANY)),
        ("look snapshot empty", _event(look, snapshot=[])),
        ("look snapshot holds a string", _event(look, snapshot=[[0.0, 0.0, "3"], *[look["pos"]] * (n - 1)])),
        ("look snapshot holds a bool", _event(look, snapshot=[[0.0, False, 0.0], *[look["pos"]] * (n - 1)])),
        ("look snapshot holds NaN", _event(look, snapshot=[[0.0, NAN, 0.0], *[look["pos"]] * (n - 1)])),
        ("look snapshot nested deeper", _event(look, snapshot=[[[0.0], 0.0, 0.0], *[look["pos"]] * (n - 1)])),
        ("look snapshot a map", _event(look, snapshot={"a": 1})),
        ("look tm a string", _event(look, tm="0")),
        ("look tm infinite", _event(look, tm=INF)),
        ("look tm a bool", _event(look, tm=True)),
        ("look msg_id -1", _event(look, msg_id=-1)),
        ("look msg_id a string", _event(look, msg_id="1")),
        ("look msg_id missing", _event_without(look, "msg_id")),
        ('look robot_id "04"', _event(look, robot_id="04")),
        ("look robot_id -1", _event(look, robot_id=-1)),
        ("look robot_id 2**64-1", _event(look, robot_id=HUGE)),
        ("look robot_id true", _event(look, robot_id=True)),
        ("look robot_id n", _event(look, robot_id=n)),
        ("look robot_id 1.0", _event(look, robot_id=1.0)),
        ("look robot_id null", _event(look, robot_id=None)),
        ("join robot_id n", _event(run.first("join"), robot_id=n)),
        ('decision null_move "yes"', _event(decision, null_move="yes")),
        ("decision null_move 1", _event(decision, null_move=1)),
        ("decision destination NaN", _event(decision, destination=[0.0, 0.0, NAN])),
        ("decision case a number", _event(decision, case=3)),
        ("decision look_msg_id missing", _event_without(decision, "look_msg_id")),
        ("move_start from NaN", _event(move_start, **{"from": [NAN, NAN, NAN]})),
        ("move_start stop_at missing", _event_without(move_start, "stop_at")),
        ("move_start t_end_m NaN", _event(move_start, t_end_m=NAN)),
        ("move_start tm a string", _event(move_start, tm="1")),
        ("move_end pos infinite", _event(move_end, pos=[INF, 0.0, 0.0])),
        ("move_end robot_id -1", _event(move_end, robot_id=-1)),
        ('crash mid_move "no"', _event(crash, mid_move="no")),
        ("crash cause null", _event(crash, cause=None)),
        ('rejected robot_id "04"', _event(rejected, robot_id="04")),
        ("rejected code a number", _event(rejected, code=3)),
        ("gathered point NaN", _event(gathered, point=[NAN, 0.0, 0.0])),
        ("run_start positions n-1", _event(start, positions=start["positions"][:-1])),
        ("run_start positions n+1", _event(start, positions=start["positions"] + start["positions"][:1])),
        ("run_start run_id a number", _event(start, run_id=3)),
        ("run_end reason a list (must not end the run)", _event(run_end, reason=[])),
        ("run_end reason missing", _event_without(run_end, "reason")),
    ]
    return out


def _telemetry_payload(m: dict[str, Any], **changes: Any) -> bytes:
    return messages.encode("decision", **{**m, **changes})


def _decision(m: dict[str, Any], **changes: Any) -> bytes:
    return _telemetry_payload(m, decision={**m["decision"], **changes})


def hostile_telemetry(run: ValidRun) -> list[tuple[str, str, bytes]]:
    """Labelled ``(key, payload)`` pairs on ``keys.telemetry_pattern``, every one of which the observer
    must refuse. They copy real telemetry (robot, msg id) so that a wrongly accepted one would take
    the place of the real one."""
    n, keys = run.n, run.keys
    m = run.telemetry[len(run.telemetry) // 2]
    k = m["robot_id"]
    key = keys.telemetry(k)
    circle = {"centre": [0.0, 0.0, 0.0], "radius": 1.0, "kind": "co_circle"}
    out = [(label, key, p) for label, p in envelope_breakers(_telemetry_payload(m))]
    out += [
        (label, key, p)
        for label, p in [
            ("an event on a telemetry key", _event(run.first("look"))),
            (f"robot_id of another robot on robot {k}'s key", _telemetry_payload(m, robot_id=(k + 1) % n)),
            ('robot_id "04"', _telemetry_payload(m, robot_id="04")),
            ("robot_id -1", _telemetry_payload(m, robot_id=-1)),
            ("robot_id true", _telemetry_payload(m, robot_id=True)),
            ("robot_id 2**64-1", _telemetry_payload(m, robot_id=HUGE)),
            ("robot_id n", _telemetry_payload(m, robot_id=n)),
            ("msg_id -1", _telemetry_payload(m, msg_id=-1)),
            ("msg_id a string", _telemetry_payload(m, msg_id=str(m["msg_id"]))),
            ("look_msg_id missing", messages.encode("decision", **{a: b for a, b in m.items() if a != "look_msg_id"})),
            ("frame the robot's own", _telemetry_payload(m, frame="robot_local")),
            ("decision a list", _telemetry_payload(m, decision=[1, 2, 3])),
            ("decision missing", messages.encode("decision", **{a: b for a, b in m.items() if a != "decision"})),
            ("destination NaN", _decision(m, destination=[NAN, 0.0, 0.0])),
            ("destination missing", _decision(m, destination=None)),
            ("case a number", _decision(m, case=3)),
            ("top_height a string", _decision(m, top_height="high")),
            ("top_height 1e300", _decision(m, top_height=1e300)),
            ("circle radius -1", _decision(m, circle={**circle, "radius": -1.0})),
            ("circle radius NaN", _decision(m, circle={**circle, "radius": NAN})),
            ("circle kind a number", _decision(m, circle={**circle, "kind": 3})),
            ("circle centre of 2 coordinates", _decision(m, circle={**circle, "centre": [0.0, 0.0]})),
            ("candidates of n+1 points", _decision(m, candidates=[[0.0, 0.0, 0.0]] * (n + 1))),
            ("candidates of 10**5 points", _decision(m, candidates=[[0.0, 0.0, 0.0]] * MANY)),
            ("top_positions hold a string", _decision(m, top_positions=[["0", 0.0, 0.0]])),
            ("on_circle holds a bool", _decision(m, on_circle=[[0.0, 0.0, True]])),
            ("1 MB case", _decision(m, case="x" * 2**20)),
        ]
    ]
    # Keys whose robot id is not canonical or not of this run (a payload claiming the robot the text
    # would mean). Built by hand on purpose: keys.telemetry() refuses to build them.
    for text, claimed in [("04", 4), ("-1", 1), (str(10**30), 0), ("true", 1), (str(n), n - 1), ("+1", 1), ("٣", 3)]:
        bad_key = f"{keys.prefix}/robot/{text}/decision"
        out.append((f"key robot id {text!r}", bad_key, _telemetry_payload(m, robot_id=claimed % n)))
    return out


def hostile_state() -> list[bytes]:
    """Payloads for a key the observer does not subscribe to (``.../world/state``): they must change nothing."""
    return [_pack({"v": 1, "type": []}), random.Random(8).randbytes(100), _pack({"v": 1, "type": "state", "seq": "x"})]


def robot_rows(path: Path) -> list[tuple[int, list[Any]]]:
    """``(seq, positions)`` of every temporal ``/world/robots`` row of a recording, by seq."""
    from rerun.chunk import RrdReader

    rows: list[tuple[int, list[Any]]] = []
    for chunk in RrdReader(path).stream().filter(content="/world/robots", is_static=False).to_chunks():
        if chunk.entity_path != "/world/robots":
            continue
        batch = chunk.to_record_batch()
        if "Points3D:positions" not in batch.schema.names:
            continue
        seqs, values = batch.column("seq").to_pylist(), batch.column("Points3D:positions").to_pylist()
        rows += [(s, v) for s, v in zip(seqs, values, strict=True) if v is not None]
    return sorted(rows, key=lambda row: row[0])
