"""Chaos plans: which real process faults a zenoh run suffers, and when (pure: parsing and drawing only).

A plan is text, comma-separated faults, each ``KIND[:SECONDS][*COUNT][@AT]``:

- ``kill-world``: SIGKILL the world process (the orchestrator starts a new one that resumes from
  the event log);
- ``kill-robot``: SIGKILL a robot process (it is not restarted: the world declares it crashed);
- ``restart-robot``: SIGKILL a robot process and start a new one with the same id at once (an
  oblivious robot simply carries on, if it comes back within the run's unreachable threshold);
- ``stop-robot:S``: SIGSTOP a robot process for S seconds, then SIGCONT (below the threshold it is
  slow, not crashed; above it, it is crashed and stays crashed);
- ``kill-observer``: SIGKILL the observer (the run rebuilds the recording from the log).

``*COUNT`` repeats a fault (on distinct robots where it names one), ``@AT`` fixes its time in
seconds after the run's start; without it the time is drawn uniformly from
:data:`WINDOW` times ``crossing_s``, the time one crossing of the initial diameter takes at the
run's speed (0.5 s by default; the swarm gathers in about two), so faults land while it is moving. Robots are
drawn without replacement across the whole plan (a robot suffers one fault at most), from the
run's seed and a stream of its own, so the same seed gives the same plan. Times are wall seconds
after the run's ``start``.
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from gather3d.errors import ConfigError

KINDS = ("kill-world", "kill-robot", "restart-robot", "stop-robot", "kill-observer")
"""Every fault kind a plan may name (module docstring)."""
ROBOT_KINDS = ("kill-robot", "restart-robot", "stop-robot")
"""The kinds that pick a robot."""
WINDOW = (0.1, 1.0)
"""When a fault without ``@AT`` happens, in crossings (``crossing_s``) after the start."""
MAX_FAULTS = 64
MAX_AT_S = 3600.0
_CHAOS_TAG = 0x43_48_41_4F  # "CHAO": the plan's draws, a stream of the run's seed
_FAULT = re.compile(r"^(?P<kind>[a-z-]+)(?::(?P<seconds>[^*@]+))?(?:\*(?P<count>[^@]+))?(?:@(?P<at>.+))?$")


@dataclass(frozen=True, kw_only=True)
class Fault:
    """One fault: ``kind`` at ``at_s`` seconds after the start, on robot ``robot_id`` (robot kinds only);
    ``stop_s`` is how long a ``stop-robot`` lasts."""

    kind: str
    at_s: float
    robot_id: int | None = None
    stop_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _number(text: str, *, what: str, fault: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"chaos fault {fault!r}: {what} {text!r} is not a number") from None
    if not math.isfinite(value) or value < 0.0 or value > MAX_AT_S:
        raise ConfigError(f"chaos fault {fault!r}: {what} must be in [0, {MAX_AT_S:g}] s, got {text}")
    return value


def parse_chaos(text: str, *, n_robots: int, seed: int, crossing_s: float = 1.0) -> tuple[Fault, ...]:
    """The faults of plan ``text`` for a run of ``n_robots`` robots and ``seed``, in time order.

    Raises :class:`ConfigError` naming the fault for an unknown kind, a bad number, a stop without
    its duration, more robot faults than robots, or more than :data:`MAX_FAULTS` faults. An empty
    plan is no fault.
    """
    specs: list[tuple[str, float | None, float | None]] = []  # kind, stop_s, at_s
    for raw in (part.strip() for part in text.split(",")):
        if not raw:
            continue
        m = _FAULT.match(raw)
        if m is None or m["kind"] not in KINDS:
            raise ConfigError(
                f"chaos fault {raw!r}: not KIND[:SECONDS][*COUNT][@AT] with KIND one of {', '.join(KINDS)}"
            )
        kind = m["kind"]
        stop_s = None if m["seconds"] is None else _number(m["seconds"], what="duration", fault=raw)
        if (kind == "stop-robot") != (stop_s is not None):
            need = "stop-robot needs its duration (stop-robot:S)" if kind == "stop-robot" else "takes none"
            raise ConfigError(f"chaos fault {raw!r}: {need}")
        if kind == "stop-robot" and stop_s == 0.0:
            raise ConfigError(f"chaos fault {raw!r}: a stop of 0 s is no fault")
        count = 1
        if m["count"] is not None:
            if not m["count"].isdigit() or int(m["count"]) < 1:
                raise ConfigError(f"chaos fault {raw!r}: the count {m['count']!r} is not an int >= 1")
            count = int(m["count"])
        at_s = None if m["at"] is None else _number(m["at"], what="time", fault=raw)
        specs.extend([(kind, stop_s, at_s)] * count)
        if len(specs) > MAX_FAULTS:
            raise ConfigError(f"chaos plan: more than {MAX_FAULTS} faults")
    on_robots = sum(1 for kind, _, _ in specs if kind in ROBOT_KINDS)
    if on_robots > n_robots:
        raise ConfigError(f"chaos plan: {on_robots} robot faults for {n_robots} robot(s) (one fault per robot at most)")
    lo, hi = WINDOW[0] * crossing_s, WINDOW[1] * crossing_s
    rng = np.random.default_rng([seed, _CHAOS_TAG])
    robots = [int(k) for k in rng.permutation(n_robots)[:on_robots]]
    faults: list[Fault] = []
    for kind, stop_s, at_s in specs:
        t = float(rng.uniform(lo, hi)) if at_s is None else at_s
        robot_id = robots.pop(0) if kind in ROBOT_KINDS else None
        faults.append(Fault(kind=kind, at_s=round(t, 6), robot_id=robot_id, stop_s=stop_s))
    return tuple(sorted(faults, key=lambda f: (f.at_s, f.kind, -1 if f.robot_id is None else f.robot_id)))
