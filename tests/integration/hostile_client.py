"""A hostile client of a running ``gather3d run``: every attack we know, or a fuzzer, with some credentials.

Run as its own process by the attack tests::

    python tests/integration/hostile_client.py RUN_DIR --as robot-3|observer|none --report FILE [--fuzz N]
        [--entry connect|robots_connect]

It reads ``RUN_DIR/zenoh.json`` (the run's router's endpoint, the world's router's where the robots
connect, the run id, the credentials directory), opens a Zenoh client session, on the router
``--entry`` names (default: the run's), as the given principal
(``none``: no credentials at all) and writes a JSON report: one entry per
attack with what came back (``no_reply`` when the router's access control
dropped it, ``error:<code>`` when the world refused it, ``ok:<type>`` when it
was answered). Attack message ids are >= ``ATTACK_ID`` so the tests can check
that none of them ever became a move in the run's log. With ``--fuzz N`` it
sends N hostile messages to the robot's own look and move keys instead (the
keys the world must answer) and reports the replies per code and the rate.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import zenoh

from gather3d import messages
from gather3d.keys import RunKeys
from transport.session import SessionSpec, open_session

ATTACK_ID = 10**9
"""Every message id an attack uses is at least this (a robot's own ids are small)."""
QUERY_TIMEOUT_S = 1.0


def _answer(replies: Any) -> str:
    for reply in replies:
        if reply.ok is not None:
            try:
                return f"ok:{messages.decode(reply.ok.payload.to_bytes())['type']}"
            except Exception:
                return "ok:undecodable"
        data = reply.err.payload.to_bytes()
        try:
            return f"error:{messages.decode(data).get('code')}"
        except Exception:
            return f"error:{data[:20]!r}"
    return "no_reply"


class Attacker:
    def __init__(self, session: zenoh.Session, keys: RunKeys, n_robots: int, me: int | None) -> None:
        self.session = session
        self.keys = keys
        self.n = n_robots
        self.me = me
        self.report: dict[str, list[dict[str, Any]]] = {}

    def ask(self, attack: str, key: str, payload: bytes) -> str:
        try:
            got = _answer(self.session.get(key, payload=payload, timeout=QUERY_TIMEOUT_S))
        except zenoh.ZError as exc:
            got = f"zerror:{exc}"
        self.report.setdefault(attack, []).append({"key": key, "result": got})
        return got

    def note(self, attack: str, key: str, result: str) -> None:
        self.report.setdefault(attack, []).append({"key": key, "result": result})

    def put(self, attack: str, key: str, payload: bytes) -> None:
        try:
            self.session.put(key, payload)
            self.note(attack, key, "sent")
        except zenoh.ZError as exc:
            self.note(attack, key, f"zerror:{exc}")

    def targets(self) -> list[int]:
        """Robots to impersonate: its own id (if a robot) and another's."""
        others = [k for k in range(self.n) if k != self.me][:2]
        return ([self.me] if self.me is not None else []) + others

    def run_all(self) -> None:
        k = self.keys
        mid = ATTACK_ID
        for robot in self.targets():
            for look_id in (1, 2, 3, 4, 5):  # a replay of whatever Look the robot may have open
                mid += 1
                payload = messages.encode(
                    "move", robot_id=robot, msg_id=mid, look_msg_id=look_id, displacement=[0.5, 0, 0], case="x"
                )
                self.ask("replayed_move", k.move(robot), payload)
            mid += 1
            got = self.ask("teleport", k.look(robot), messages.encode("look", robot_id=robot, msg_id=mid))
            look_id = mid if got == "ok:snapshot" else 1
            for far in (1e12, 1e11):
                mid += 1
                payload = messages.encode(
                    "move", robot_id=robot, msg_id=mid, look_msg_id=look_id, displacement=[far, 0, 0], case="x"
                )
                self.ask("teleport", k.move(robot), payload)
            payload = messages.encode(
                "move", robot_id=robot, msg_id=2**63, look_msg_id=look_id, displacement=[0.1, 0, 0], case="x"
            )
            self.ask("huge_msg_id", k.move(robot), payload)
            # Another robot's id in the payload on this key.
            other = (robot + 1) % self.n
            self.ask("wrong_robot_in_payload", k.look(robot), messages.encode("look", robot_id=other, msg_id=mid + 1))
        self.ask("wildcard_look", k.look_pattern, messages.encode("look", robot_id=0, msg_id=mid + 2))
        # Crash robots by faking their liveliness tokens (non-canonical ids included), then dropping them.
        tokens = []
        for text in ("04", "٦", "4", "+4", "4 "):
            key = f"{k.prefix}/robot/{text}/alive"
            try:
                tokens.append(self.session.liveliness().declare_token(key))
                self.note("fake_liveliness", key, "declared")
            except zenoh.ZError as exc:
                self.note("fake_liveliness", key, f"zerror:{exc}")
        time.sleep(0.3)  # let the router route the declarations before they vanish
        for token in tokens:
            token.undeclare()
        self.ask("control_stop", k.world_control, messages.encode("control", command="stop", reason="gathered"))
        self.ask("control_start", k.world_control, messages.encode("control", command="start"))
        self.ask("control_status", k.world_control, messages.encode("control", command="status"))
        self.put("publish_control_stop", k.control, messages.encode("control", command="stop"))
        self.put("malformed_event", k.world_events, msgpack.packb({"v": 1, "type": []}))
        self.put("malformed_event", k.world_events, b"\xc1\xc1 garbage")
        if self.me is not None:  # its own telemetry key: the router lets it through; the observer must survive
            self.put("malformed_telemetry", k.telemetry(self.me), msgpack.packb({"v": 1, "type": []}))
            self.put("malformed_telemetry", k.telemetry(self.me), b"\x92\x01")
        self.put("malformed_telemetry", k.telemetry((self.me or 0) + 1), msgpack.packb({"v": 1, "type": []}))
        self.fake_queryables()
        # Look as every robot, again and again: the router lets it Look only as itself.
        for _ in range(5):
            for robot in range(self.n):
                mid += 1
                self.ask("look_as_every_robot", k.look(robot), messages.encode("look", robot_id=robot, msg_id=mid))

    def fake_queryables(self) -> None:
        """A fake world: control answering "gathered", vision serving robots 100 units up, for 3 s."""
        k = self.keys
        served = {"n": 0}

        def fake_status(query: zenoh.Query) -> None:
            served["n"] += 1
            status = {"t_s": 1.0, "started": True, "gathered": True, "pending_crashes": 0, "positions": []}
            query.reply(query.key_expr, messages.encode("control", command="status", **status))

        def fake_look(query: zenoh.Query) -> None:
            served["n"] += 1
            points = messages.pack_points([[0.0, 0.0, 0.0], [0.0, 0.0, 100.0]])
            snapshot = messages.encode("snapshot", msg_id=1, t_s=0.0, points_rel=points)
            query.reply(query.key_expr, snapshot)

        declared = []
        for name, key, cb in (
            ("fake_control_queryable", k.world_control, fake_status),
            ("fake_vision_queryable", k.look_pattern, fake_look),
            ("fake_vision_queryable", k.look(self.me if self.me is not None else 0), fake_look),
        ):
            try:
                declared.append(self.session.declare_queryable(key, cb))
                self.note(name, key, "declared")
            except zenoh.ZError as exc:
                self.note(name, key, f"zerror:{exc}")
        time.sleep(3.0)  # the run goes on meanwhile: its orchestrator and robots must not be served by these
        for q in declared:
            q.undeclare()
        self.note("fake_queryables_served", "-", f"served:{served['n']}")


def hostile_payloads(rng: np.random.Generator, robot: int, count: int) -> list[tuple[str, bytes]]:
    """``count`` (request kind, payload) pairs, none a valid request of robot ``robot``."""
    other = (robot + 1) % 1000
    huge = [2**63, 2**64 - 1, -(2**63), 2**53 + 1]

    def mv(msg_id: Any, look: Any, d: Any, case: Any = "x") -> bytes:
        return messages.encode("move", robot_id=robot, msg_id=msg_id, look_msg_id=look, displacement=d, case=case)

    def pick(values: list[Any]) -> Any:
        return values[int(rng.integers(0, len(values)))]

    kinds: list[Any] = [
        lambda: ("look", rng.bytes(int(rng.integers(0, 200)))),
        lambda: ("move", messages.encode("look", robot_id=robot, msg_id=1)[: int(rng.integers(1, 20))]),
        lambda: ("look", msgpack.packb({"v": 1, "type": []})),
        lambda: ("look", msgpack.packb({"v": int(rng.integers(2, 9)), "type": "look", "robot_id": robot, "msg_id": 1})),
        lambda: ("look", messages.encode("look", robot_id=other, msg_id=int(rng.integers(1, 99)))),
        lambda: ("look", messages.encode("look", robot_id=robot, msg_id=pick(huge))),
        lambda: ("look", messages.encode("look", robot_id=str(robot), msg_id=1)),
        lambda: ("move", mv(ATTACK_ID, ATTACK_ID + 7, [1.0, 0.0, 0.0])),  # a replay of a Look never made
        lambda: ("move", mv(ATTACK_ID, 1, [math.nan, 0.0, 0.0])),
        lambda: ("move", mv(ATTACK_ID, 1, [0.0, math.inf, 0.0])),
        lambda: ("move", mv(pick(huge), 1, [0.0, 0.0, 1.0])),
        lambda: ("move", mv(ATTACK_ID, 1, [1.0, 2.0])),
        lambda: ("move", mv(ATTACK_ID, 1, [1.0, 0.0, 0.0], case=["x"] * 5)),
        lambda: ("move", b"\x81\xa1v\x01" + b"x" * 1_000_000),
        lambda: ("look", msgpack.packb({"v": 1, "type": "look", "robot_id": robot, "msg_id": 1, "x": "y" * 5000})),
        lambda: ("move", msgpack.packb({"v": 1, "type": "move_ack", "msg_id": 1})),
        lambda: ("look", msgpack.packb([1, 2, 3])),
        lambda: ("move", msgpack.packb({1: 2})),
    ]
    out = []
    for _ in range(count):
        out.append(kinds[int(rng.integers(0, len(kinds)))]())
    return out


def fuzz(session: zenoh.Session, keys: RunKeys, robot: int, count: int, *, in_flight: int = 32) -> dict[str, Any]:
    """Send ``count`` hostile queries to robot ``robot``'s look and move keys, ``in_flight`` at a time."""
    rng = np.random.default_rng([20261215, robot])
    payloads = hostile_payloads(rng, robot, count)
    results: dict[str, int] = {}
    lock = threading.Lock()
    slots = threading.Semaphore(in_flight)
    done = threading.Event()
    pending = {"n": count}

    def finished(result: str) -> None:
        with lock:
            results[result] = results.get(result, 0) + 1
            pending["n"] -= 1
            if pending["n"] == 0:
                done.set()
        slots.release()

    def make_handler() -> Any:
        got: list[str] = []

        def on_reply(reply: zenoh.Reply) -> None:
            got.append(_answer([reply]))

        def on_done() -> None:
            finished(got[0] if got else "no_reply")

        return zenoh.handlers.Callback(on_reply, on_done)

    t0 = time.perf_counter()
    for kind, payload in payloads:
        slots.acquire()
        key = keys.look(robot) if kind == "look" else keys.move(robot)
        session.get(key, payload=payload, handler=make_handler(), timeout=10.0)
    done.wait(60.0)
    elapsed = time.perf_counter() - t0
    return {"sent": count, "results": results, "elapsed_s": elapsed, "messages_per_s": count / elapsed}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("run_dir", type=Path)
    p.add_argument("--as", dest="who", required=True, help="robot-K, observer, or none")
    p.add_argument("--report", type=Path, required=True)
    p.add_argument("--fuzz", type=int, default=0)
    p.add_argument("--entry", choices=("connect", "robots_connect"), default="connect", help="which router")
    args = p.parse_args(argv)
    attach = json.loads((args.run_dir / "zenoh.json").read_text())
    keys = RunKeys(attach["run_id"])
    n_robots = len(json.loads((args.run_dir / "config.json").read_text())["positions"])
    credentials = None if args.who == "none" else Path(attach["credentials_dir"]) / f"{args.who}.json"
    me = int(args.who.split("-")[1]) if args.who.startswith("robot-") else None
    report: dict[str, Any] = {"as": args.who, "entry": args.entry}
    try:
        session = open_session(SessionSpec(mode="client", connect=(attach[args.entry],), credentials=credentials))
    except Exception as exc:
        report["session"] = f"refused: {exc}"
        args.report.write_text(json.dumps(report, indent=1))
        return 0
    report["session"] = "open"
    try:
        if args.fuzz:
            if me is None:
                raise SystemExit("--fuzz needs robot credentials")
            report["fuzz"] = fuzz(session, keys, me, args.fuzz)
        else:
            attacker = Attacker(session, keys, n_robots, me)
            attacker.run_all()
            report["attacks"] = attacker.report
    finally:
        session.close()
    args.report.write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
