"""The ``script`` scheduler: a schedule written down (by hand, from a paper, or exported from a run's log), replayed.

A script is a list of steps, in order, each at a simulated time ``t_s``
(seconds since the start, never decreasing), each one of:

- ``look = [k, ...]``: these robots Look now, in this order, and Compute at once
  (each holds its plan until its ``move`` step);
- ``move = k``: robot k sends the Move of its latest Look; ``length`` (optional)
  is where the adversary stops it, a distance from its start (at least delta,
  as the model allows; the whole move when that is shorter); without
  ``length`` the move goes all the way (the run's truncation policy is not
  consulted: the script is the adversary);
- ``crash = k``: robot k crashes now, where it is (logged as a crash of cause
  ``killed``, as when its process dies; a run's planned crashes stay in its
  configuration and happen by themselves).

Between steps the world runs by itself (moves end, planned crashes happen); after
the last step it runs until no move is in flight. TOML (``[[step]]`` tables) or
JSON (``{"step": [...]}``). :func:`export_script` writes the schedule a run
followed, from its event log: replayed on the sim engine with the run's
configuration it reaches the same positions (``gather3d script``).
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gather3d.config import RunConfig
from gather3d.errors import ConfigError
from gather3d.events import Event
from robot_agent.link import Snapshot
from sim.engine import Pending, SimEngine


@dataclass(frozen=True, kw_only=True)
class Step:
    """One step of a script (exactly one of ``look``, ``move``, ``crash``)."""

    t_s: float
    look: tuple[int, ...] = ()
    move: int | None = None
    length: float | None = None
    crash: int | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"t_s": self.t_s}
        if self.look:
            out["look"] = list(self.look)
        if self.move is not None:
            out["move"] = self.move
            if self.length is not None:
                out["length"] = self.length
        if self.crash is not None:
            out["crash"] = self.crash
        return out


def _robot(value: Any, where: str, n_robots: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < n_robots:
        raise ConfigError(f"{where}: {value!r} is not a robot id in [0, {n_robots})")
    return value


def parse_script(data: Any, *, n_robots: int, source: str = "script") -> list[Step]:
    """The steps of a parsed script file (``{"step": [...]}``), checked against a run of ``n_robots``."""
    if not isinstance(data, dict) or set(data) != {"step"} or not isinstance(data["step"], list):
        raise ConfigError(f'{source}: expected only a list of steps ([[step]] tables, or JSON {{"step": [...]}})')
    steps: list[Step] = []
    last = 0.0
    for i, raw in enumerate(data["step"]):
        where = f"{source}: step {i}"
        if not isinstance(raw, dict):
            raise ConfigError(f"{where}: not a table")
        unknown = sorted(set(raw) - {"t_s", "look", "move", "length", "crash"})
        if unknown:
            raise ConfigError(f"{where}: unknown field(s) {', '.join(unknown)}")
        t = raw.get("t_s")
        if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t) or t < last:
            raise ConfigError(f"{where}: t_s must be a finite number >= the previous step's ({last}), got {t!r}")
        last = float(t)
        actions = [k for k in ("look", "move", "crash") if k in raw]
        if len(actions) != 1:
            raise ConfigError(f"{where}: needs exactly one of look, move, crash")
        length = raw.get("length")
        if length is not None and ("move" not in raw or isinstance(length, bool)
                                   or not isinstance(length, int | float) or not length >= 0.0):  # fmt: skip
            raise ConfigError(f"{where}: length must be a number >= 0, on a move step")
        if "look" in raw:
            looks = raw["look"]
            if not isinstance(looks, list) or not looks:
                raise ConfigError(f"{where}: look must be a non-empty list of robot ids")
            steps.append(Step(t_s=last, look=tuple(_robot(k, where, n_robots) for k in looks)))
        elif "move" in raw:
            move = _robot(raw["move"], where, n_robots)
            steps.append(Step(t_s=last, move=move, length=None if length is None else float(length)))
        else:
            steps.append(Step(t_s=last, crash=_robot(raw["crash"], where, n_robots)))
    return steps


def load_script(path: Path, *, n_robots: int) -> list[Step]:
    """The script in ``path`` (``.toml`` or ``.json``)."""
    try:
        text = path.read_text(encoding="utf-8")
        data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"script {path}: cannot read it ({exc})") from None
    return parse_script(data, n_robots=n_robots, source=f"script {path}")


def save_script(steps: list[Step], path: Path) -> None:
    """Write ``steps`` to ``path`` as JSON (exactly: floats keep every bit)."""
    path.write_text(json.dumps({"step": [s.to_dict() for s in steps]}, indent=1) + "\n", encoding="utf-8")


def export_script(events: Iterable[Event]) -> list[Step]:
    """The schedule a run followed, from its event log: every Look, every Move (with where it stopped when the
    world truncated it; a move that went all the way has no ``length``, so that a replayed move whose length
    differs by rounding still goes all the way), every crash that was not planned (planned ones are in the
    run's configuration)."""
    steps: list[Step] = []
    started = False
    for e in events:
        kind = e["kind"]
        if kind == "run_start":
            started = True
        if not started:
            continue
        t = float(e["t_s"])
        if kind == "look":
            r = int(e["robot_id"])
            prev = steps[-1] if steps else None
            if prev is not None and prev.look and prev.t_s == t and r not in prev.look:
                steps[-1] = Step(t_s=t, look=(*prev.look, r))
            else:
                steps.append(Step(t_s=t, look=(r,)))
        elif kind == "move_start":
            length = float(e["actual_distance"]) if e["truncated"] else None
            steps.append(Step(t_s=t, move=int(e["robot_id"]), length=length))
        elif kind == "crash" and e.get("cause") != "plan":
            steps.append(Step(t_s=t, crash=int(e["robot_id"])))
    return steps


class ScriptError(ConfigError):
    """A step the run cannot take (a Look by a moving robot, a Move with no Look, ...)."""


class ScriptScheduler:
    """Drives a :class:`~sim.engine.SimEngine` through ``steps`` (see module docstring)."""

    name = "script"

    def __init__(self, config: RunConfig, steps: list[Step]) -> None:
        self.config = config
        self.steps = steps

    def drive(self, engine: SimEngine) -> str:
        held: dict[int, Pending] = {}
        for i, step in enumerate(self.steps):
            if step.t_s < engine.now_s:
                raise ScriptError(f"script step {i}: t_s {step.t_s} is before the world's time {engine.now_s}")
            engine.advance_to(step.t_s)
            if step.look:
                for k in step.look:
                    if engine.model.moving[k]:
                        raise ScriptError(f"script step {i}: robot {k} cannot Look, it is moving")
                    seen = engine.look(k)
                    if isinstance(seen, Snapshot):
                        held[k] = engine.plan(k, seen)
                    else:
                        held.pop(k, None)  # crashed: it will never move
            elif step.move is not None:
                k = step.move
                pending = held.pop(k, None)
                if pending is None:
                    if not engine.model.alive[k]:
                        continue  # a crashed robot's Move is refused by the world: nothing happens
                    raise ScriptError(f"script step {i}: robot {k} has no Look to move from")
                engine.move(k, pending, length=math.inf if step.length is None else step.length)
                engine.take_ended()
            elif step.crash is not None:
                engine.crash(step.crash)
        while True:  # the world runs on until nothing is in flight
            due = engine.next_due_s()
            if due is None or due > engine.time_limit_s:
                break
            engine.advance_to(due)
        return "gathered" if engine.settled() else "stopped"
