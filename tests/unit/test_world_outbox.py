"""The world's outbox (world/outbox.py): publications in the order queued, a bound, a close that never hangs."""

from __future__ import annotations

import threading
from typing import Any

from world.outbox import MIN_CAPACITY, Outbox


class Sink:
    """Records what it is asked to publish; ``gate`` (when set) holds every put until it opens."""

    live = True

    def __init__(self, *, gate: threading.Event | None = None) -> None:
        self.sent: list[tuple[str, Any]] = []
        self.gate = gate
        self.waiting = threading.Event()

    def move_end(self, robot_id: int, msg_id: int, *, crashed: bool) -> None:
        if self.gate is not None:
            self.waiting.set()
            self.gate.wait(30.0)
        self.sent.append(("move_end", (robot_id, msg_id, crashed)))

    def control(self, command: str) -> None:
        self.sent.append(("control", command))

    def event(self, event: dict[str, Any]) -> None:
        self.sent.append(("event", event["seq"]))


def test_publications_go_out_in_the_order_queued_and_events_straight_through() -> None:
    sink = Sink()
    box = Outbox(sink, n_robots=3)
    box.control("start")
    for k in range(3):
        box.move_end(k, 10 + k, crashed=k == 2)
    box.control("stop")
    assert box.flush(10.0)
    assert sink.sent == [
        ("control", "start"),
        ("move_end", (0, 10, False)),
        ("move_end", (1, 11, False)),
        ("move_end", (2, 12, True)),
        ("control", "stop"),
    ]
    box.event({"seq": 4})  # the log's thread publishes events itself, outside the world's lock
    assert sink.sent[-1] == ("event", 4)
    assert box.close()


def test_a_stalled_sender_fills_the_bound_then_publications_are_dropped_and_counted() -> None:
    gate = threading.Event()
    sink = Sink(gate=gate)
    box = Outbox(sink, n_robots=1)
    box.move_end(0, 0, crashed=False)  # taken by the sender, which now waits on the gate
    assert sink.waiting.wait(10.0)
    for msg_id in range(1, MIN_CAPACITY + 6):
        box.move_end(0, msg_id, crashed=False)  # never blocks: queued, or dropped past the bound
    assert box.dropped == 5
    assert not box.flush(0.1)  # the sender is stuck
    gate.set()
    assert box.close()
    assert [m for _, (_, m, _) in sink.sent] == list(range(MIN_CAPACITY + 1))


def test_close_gives_up_on_a_sender_stuck_for_good_and_returns() -> None:
    gate = threading.Event()
    sink = Sink(gate=gate)
    box = Outbox(sink, n_robots=1)
    box.move_end(0, 0, crashed=False)
    box.control("stop")
    assert sink.waiting.wait(10.0)
    assert box.close(timeout_s=0.2) is False  # the world exits: its session's close ends the put
    box.control("late")  # after close: ignored
    gate.set()
    assert box.flush(10.0)
    assert ("control", "late") not in sink.sent


def test_unthreaded_the_sink_is_called_at_once() -> None:
    sink = Sink()
    box = Outbox(sink, n_robots=2, threaded=False)
    box.move_end(1, 7, crashed=False)
    assert sink.sent == [("move_end", (1, 7, False))]
    assert box.flush()
    assert box.close()
