"""The resolved configuration of one run: everything needed to run it again.

Written by the orchestrator as ``config.json`` in the run directory and read by
the world (and the sim engine). Lengths are world units, times seconds.
Construction validates every field and raises :class:`ConfigError` naming it.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from gather3d.chaos import parse_chaos
from gather3d.errors import ConfigError
from gather3d.keys import RunKeys

TRUNCATIONS = ("rigid", "random", "min")
CONFIG_FILE = "config.json"
"""A run directory's resolved configuration (:class:`RunConfig`)."""
SUMMARY_FILE = "summary.json"
"""A run directory's summary (:func:`gather3d.metrics.summarize` of its event log, plus the engine's figures)."""
RECORDING_FILE = "recording.rrd"
"""A run directory's Rerun recording (the observer's, or ``gather3d record``'s rebuild from the log)."""
OBSERVER_STATS_FILE = "observer.json"
"""What the observer received, dropped, skipped and refused (:meth:`observer.live.LiveObserver.stats`)."""
ROBOTS_DIR = "robots"
"""A run directory's robot specs: ``robots/robot-K.json`` (:class:`RobotSpec`)."""
DEFAULT_UNREACHABLE_S = 10.0
"""How long a robot may be unreachable before it counts as crashed, by default (``RunConfig.unreachable_s``):
Zenoh's own default lease, the threshold runs had before it was a run option."""
MIN_UNREACHABLE_S = 1.0
"""The shortest threshold a run accepts: its lease (a quarter of it) stays at 250 ms or more, which a
loaded machine's Zenoh threads still keep alive."""
MAX_UNREACHABLE_S = 3600.0
LEASE_SHARE = 0.25
"""A robot's Zenoh lease is this share of the run's ``unreachable_s`` (:func:`lease_s_for`)."""
KEEP_ALIVES_PER_LEASE = 4
"""Keep-alive messages a robot's session sends per lease (Zenoh's ``transport/link/tx/keep_alive``)."""


def lease_s_for(unreachable_s: float) -> float:
    """The Zenoh lease of a robot's session in a run whose robots may be unreachable ``unreachable_s``.

    A frozen robot's token vanishes when its router has heard nothing from it for
    one lease; the world then waits ``unreachable_s - lease`` more
    (:func:`crash_grace_s`) before it declares the crash, so a robot silent for
    longer than ``unreachable_s`` is a crash and one back well within it is not
    (docs/world.md, Crashes).
    """
    return LEASE_SHARE * unreachable_s


def crash_grace_s(unreachable_s: float) -> float:
    """How long the world waits, after a robot's token vanished, for it to come back before the crash."""
    return unreachable_s - lease_s_for(unreachable_s)


def check_unreachable_s(name: str, value: Any) -> None:
    """``value`` is a threshold a run accepts (:data:`MIN_UNREACHABLE_S` to :data:`MAX_UNREACHABLE_S`);
    ConfigError naming ``name`` otherwise."""
    value = _number(name, value)
    if not (math.isfinite(value) and MIN_UNREACHABLE_S <= value <= MAX_UNREACHABLE_S):
        raise ConfigError(f"{name} must be a number of seconds in [{MIN_UNREACHABLE_S:g}, {MAX_UNREACHABLE_S:g}], "
                          f"got {value!r}")  # fmt: skip


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{name} must be a number, got {value!r}")
    return float(value)


def _positive(name: str, value: float, *, allow_zero: bool = False) -> None:
    value = _number(name, value)
    ok = math.isfinite(value) and (value >= 0.0 if allow_zero else value > 0.0)
    if not ok:
        raise ConfigError(f"{name} must be a finite number {'>=' if allow_zero else '>'} 0, got {value!r}")


def _range(name: str, value: tuple[float, float], *, allow_zero: bool = True) -> None:
    if not isinstance(value, tuple | list) or len(value) != 2:
        raise ConfigError(f"{name} must be [low, high], got {value!r}")
    lo, hi = value
    _positive(f"{name}[0]", lo, allow_zero=allow_zero)
    _positive(f"{name}[1]", hi, allow_zero=allow_zero)
    if lo > hi:
        raise ConfigError(f"{name} must be (low, high) with low <= high, got {value!r}")


def _list(name: str, value: Any) -> list[Any]:
    if not isinstance(value, list | tuple):
        raise ConfigError(f"{name} must be a list, got {value!r}")
    return list(value)


def _point(name: str, value: Any) -> tuple[float, float, float]:
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise ConfigError(f"{name} must be [x, y, z], got {value!r}")
    x, y, z = (_number(name, v) for v in value)
    return x, y, z


def _pair(name: str, value: Any) -> tuple[float, float]:
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise ConfigError(f"{name} must be [low, high], got {value!r}")
    return _number(name, value[0]), _number(name, value[1])


def _build(cls: Any, name: str, fields: Any) -> Any:
    """``cls(**fields)``, with unknown or missing fields reported under ``name``."""
    if not isinstance(fields, dict):
        raise ConfigError(f"{name} must be a table, got {fields!r}")
    try:
        return cls(**fields)
    except TypeError as exc:
        # dataclass __init__: "... got an unexpected keyword argument 'x'" / "missing ... 'x'"
        detail = str(exc).split(") ", 1)[-1] if ") " in str(exc) else str(exc)
        raise ConfigError(f"{name}: {detail}") from None


@dataclass(frozen=True, kw_only=True)
class CrashSpec:
    """Robot ``robot_id`` crashes ``at_s`` seconds after the start, or after gathering if ``after_gathering``."""

    robot_id: int
    at_s: float
    after_gathering: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.robot_id, bool) or not isinstance(self.robot_id, int) or self.robot_id < 0:
            raise ConfigError(f"crash robot_id must be an int >= 0, got {self.robot_id!r}")
        _positive("crash at_s", self.at_s, allow_zero=True)


@dataclass(frozen=True, kw_only=True)
class ClockSpec:
    """Ranges from which each robot draws its own clock (from its own seed).

    ``drift`` multiplies every wait of a robot (one factor per robot); the
    waits between Look and Compute, Compute and Move, and the idle time after a
    move are drawn uniformly from their ranges for every cycle.
    """

    drift: tuple[float, float] = (0.5, 2.0)
    look_to_compute_s: tuple[float, float] = (0.0, 0.02)
    compute_to_move_s: tuple[float, float] = (0.0, 0.02)
    idle_s: tuple[float, float] = (0.0, 0.05)

    def __post_init__(self) -> None:
        _range("clock.drift", self.drift, allow_zero=False)
        _range("clock.look_to_compute_s", self.look_to_compute_s)
        _range("clock.compute_to_move_s", self.compute_to_move_s)
        _range("clock.idle_s", self.idle_s)


ENGINES = ("zenoh", "sim")
"""``zenoh``: a world and a process per robot over Zenoh, in wall time; ``sim``: the same world and
loop in one process, in simulated time."""
SCHEDULERS = ("async", "fsync", "ssync", "midmove")
"""Who acts when on the sim engine (:mod:`sim.schedulers`); the zenoh engine is ``async`` by nature."""


@dataclass(frozen=True, kw_only=True)
class RunConfig:
    """One run, resolved, the whole of it: robot k starts at ``positions[k]``; ``engine`` and
    ``scheduler`` say how it runs, so that ``gather3d run --config`` reruns the same run."""

    run_id: str
    seed: int
    positions: tuple[tuple[float, float, float], ...]
    delta: float
    truncation: str = "rigid"
    speed: float = 1.0
    crashes: tuple[CrashSpec, ...] = ()
    time_limit_s: float = 60.0
    clock: ClockSpec = field(default_factory=ClockSpec)
    unit_range: tuple[float, float] = (0.1, 10.0)
    scenario: str = "custom"
    algorithm: str = "gathering3d"
    engine: str = "zenoh"
    scheduler: str = "async"
    chaos: str = ""
    """Process faults the orchestrator inflicts on a zenoh run (:mod:`gather3d.chaos`; empty: none)."""
    unreachable_s: float = DEFAULT_UNREACHABLE_S
    """How long a robot may be unreachable (its process frozen, killed, cut off) before it counts as
    crashed: its Zenoh lease and the world's rule together (:func:`lease_s_for`, :func:`crash_grace_s`)."""

    def __post_init__(self) -> None:
        RunKeys(self.run_id)  # validates the id
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed must be an int >= 0, got {self.seed!r}")
        if len(self.positions) == 0:
            raise ConfigError("positions must hold at least one robot")
        for k, p in enumerate(self.positions):
            if len(p) != 3 or not all(isinstance(v, int | float) and math.isfinite(v) for v in p):
                raise ConfigError(f"positions[{k}] must be 3 finite numbers, got {p!r}")
        _positive("delta", self.delta)
        if self.truncation not in TRUNCATIONS:
            raise ConfigError(f"truncation must be one of {', '.join(TRUNCATIONS)}, got {self.truncation!r}")
        _positive("speed", self.speed)
        _positive("time_limit_s", self.time_limit_s)
        _range("unit_range", self.unit_range, allow_zero=False)
        if self.engine not in ENGINES:
            raise ConfigError(f"engine must be one of {', '.join(ENGINES)}, got {self.engine!r}")
        if self.scheduler not in SCHEDULERS:
            raise ConfigError(f"scheduler must be one of {', '.join(SCHEDULERS)}, got {self.scheduler!r}")
        if self.engine == "zenoh" and self.scheduler != "async":
            raise ConfigError(f"scheduler {self.scheduler} needs the sim engine (the zenoh engine is async by nature)")
        if not isinstance(self.chaos, str):
            raise ConfigError(f"chaos must be a plan string, got {self.chaos!r}")
        if self.chaos:
            if self.engine != "zenoh":
                raise ConfigError("chaos: process faults need the zenoh engine (the sim engine has no processes)")
            parse_chaos(self.chaos, n_robots=len(self.positions), seed=self.seed)
        check_unreachable_s("unreachable_s", self.unreachable_s)
        for c in self.crashes:
            if c.robot_id >= len(self.positions):
                raise ConfigError(f"crash robot_id {c.robot_id} is not a robot (there are {len(self.positions)})")

    @property
    def n_robots(self) -> int:
        return len(self.positions)

    def to_dict(self) -> dict[str, Any]:
        """Plain data (lists for tuples), as written to ``config.json``."""
        return json.loads(json.dumps(asdict(self)))  # type: ignore[no-any-return]

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunConfig:
        """Inverse of :meth:`to_dict`; unknown or missing fields raise ConfigError."""
        if not isinstance(data, dict):
            raise ConfigError("run config must be an object")
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"unknown run config field(s): {', '.join(unknown)}")
        missing = sorted(k for k in ("run_id", "seed", "positions", "delta") if k not in data)
        if missing:
            raise ConfigError(f"run config: missing field(s) {', '.join(missing)}")
        d = dict(data)
        d["positions"] = tuple(_point(f"positions[{k}]", p) for k, p in enumerate(_list("positions", d["positions"])))
        d["crashes"] = tuple(
            _build(CrashSpec, f"crashes[{i}]", c) for i, c in enumerate(_list("crashes", d.get("crashes", [])))
        )
        if "clock" in d:
            clock = d["clock"]
            if not isinstance(clock, dict):
                raise ConfigError(f"clock must be a table, got {clock!r}")
            d["clock"] = _build(ClockSpec, "clock", {k: _pair(f"clock.{k}", v) for k, v in clock.items()})
        if "unit_range" in d:
            d["unit_range"] = _pair("unit_range", d["unit_range"])
        config: RunConfig = _build(cls, "run config", d)
        return config

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")

    @classmethod
    def load(cls, path: Path) -> RunConfig:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"no run config at {path}") from None
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
        return cls.from_dict(data)


@dataclass(frozen=True, kw_only=True)
class RobotSpec:
    """All that robot process ``robot_id`` may know of its run (``robots/robot-K.json`` in the run directory).

    Its id, the run id (its keys), the algorithm, and what it draws its own frame
    and clock from: its own generator's seed ``rng_seed`` (``[run seed, robot_id]``:
    the frame first, then the clock), the unit range and the clock ranges. Never a
    position, never another robot's data: what the robot sees of the swarm comes
    from the world's Look replies only. Timeouts are the robot's own and do not
    depend on the run's speed (a move's duration comes with its ``move_ack``).
    """

    run_id: str
    robot_id: int
    rng_seed: tuple[int, int]
    algorithm: str = "gathering3d"
    unit_range: tuple[float, float] = (0.1, 10.0)
    clock: ClockSpec = field(default_factory=ClockSpec)
    lease_s: float = lease_s_for(DEFAULT_UNREACHABLE_S)
    """The Zenoh lease of the robot's session (:func:`lease_s_for` of the run's ``unreachable_s``)."""

    def __post_init__(self) -> None:
        RunKeys(self.run_id)
        if isinstance(self.robot_id, bool) or not isinstance(self.robot_id, int) or self.robot_id < 0:
            raise ConfigError(f"robot_id must be an int >= 0, got {self.robot_id!r}")
        seed = self.rng_seed
        if (
            not isinstance(seed, tuple | list)
            or len(seed) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in seed)
        ):
            raise ConfigError(f"rng_seed must be [seed, robot_id] (ints >= 0), got {seed!r}")
        _range("unit_range", self.unit_range, allow_zero=False)
        lease = _number("lease_s", self.lease_s)
        low, high = lease_s_for(MIN_UNREACHABLE_S), lease_s_for(MAX_UNREACHABLE_S)
        if not (math.isfinite(lease) and low <= lease <= high):
            raise ConfigError(f"lease_s must be a number of seconds in [{low:g}, {high:g}], got {self.lease_s!r}")

    @classmethod
    def for_robot(cls, config: RunConfig, robot_id: int) -> RobotSpec:
        """Robot ``robot_id``'s share of ``config``."""
        if not 0 <= robot_id < config.n_robots:
            raise ConfigError(f"robot {robot_id} is not a robot of this run (0..{config.n_robots - 1})")
        return cls(
            run_id=config.run_id,
            robot_id=robot_id,
            rng_seed=(config.seed, robot_id),
            algorithm=config.algorithm,
            unit_range=config.unit_range,
            clock=config.clock,
            lease_s=lease_s_for(config.unreachable_s),
        )

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(asdict(self)))  # type: ignore[no-any-return]

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RobotSpec:
        """Inverse of :meth:`to_dict`; unknown or missing fields raise ConfigError."""
        if not isinstance(data, dict):
            raise ConfigError("robot spec must be an object")
        unknown = sorted(set(data) - set(cls.__dataclass_fields__))
        if unknown:
            raise ConfigError(f"unknown robot spec field(s): {', '.join(unknown)}")
        d = dict(data)
        if "rng_seed" in d:
            d["rng_seed"] = tuple(_list("rng_seed", d["rng_seed"]))
        if "unit_range" in d:
            d["unit_range"] = _pair("unit_range", d["unit_range"])
        if "clock" in d:
            clock = d["clock"]
            if not isinstance(clock, dict):
                raise ConfigError(f"clock must be a table, got {clock!r}")
            d["clock"] = _build(ClockSpec, "clock", {k: _pair(f"clock.{k}", v) for k, v in clock.items()})
        spec: RobotSpec = _build(cls, "robot spec", d)
        return spec

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")

    @staticmethod
    def path_in(run_dir: Path, robot_id: int) -> Path:
        """Where robot ``robot_id``'s spec lives in a run directory: ``robots/robot-K.json``."""
        return run_dir / ROBOTS_DIR / f"robot-{robot_id}.json"

    @classmethod
    def save_all(cls, config: RunConfig, run_dir: Path) -> None:
        """Every robot's spec of ``config`` into ``run_dir/robots/`` (made if missing)."""
        (run_dir / ROBOTS_DIR).mkdir(parents=True, exist_ok=True)
        for k in range(config.n_robots):
            cls.for_robot(config, k).save(cls.path_in(run_dir, k))

    @classmethod
    def load(cls, path: Path) -> RobotSpec:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"no robot spec at {path}") from None
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read it ({exc.strerror})") from None
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
        try:
            return cls.from_dict(data)
        except ConfigError as exc:
            raise ConfigError(f"{path}: {exc}") from None
