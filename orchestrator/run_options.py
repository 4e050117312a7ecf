"""From ``gather3d run`` options (or a scenario file) to a resolved :class:`RunConfig`.

Everything random is resolved here, from the seed, into explicit values (the
starting positions, ``random:F`` crash times), so ``config.json`` reruns the
same run. Lengths are world units, times seconds. Bad input raises
:class:`ConfigError` with one line naming it.

Crash plans: ``K@S`` (robot K crashes S seconds after the start), ``K@g`` or
``K@g+S`` (S seconds after the swarm first gathers), comma-separated; or
``random:F`` / ``random:F:T`` (F distinct robots at times uniform in [0, T],
T defaulting to the time one crossing of the initial diameter takes at the run's
speed).

Scenario files (``.toml`` or ``.json``): ``positions = [[x, y, z], ...]``
(robot k starts at the k-th), optionally ``crashes`` (a plan string as above,
or a list of ``{robot_id, at_s, after_gathering}``) and ``name``.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gather3d.config import DEFAULT_UNREACHABLE_S, ClockSpec, CrashSpec, RunConfig, check_unreachable_s
from gather3d.errors import ConfigError
from gather3d.geometry import Array, diameter
from gather3d.messages import MAX_COORDINATE
from gather3d.rule import RULES
from gather3d.scenarios import SCENARIOS

DEFAULT_DELTA_SHARE = 0.1
"""Default delta: this share of the initial diameter."""
DEFAULT_CROSSING_S = 0.5
"""Default speed: one initial diameter in this many seconds (a 10-robot run gathers in a few seconds)."""
MAX_ROBOTS = 10_000
"""Largest swarm any engine accepts: resolving a run alone is quadratic in n (the initial diameter)."""
MAX_ZENOH_ROBOTS = 500
"""Largest swarm of the zenoh engine: every robot is a process of about 20 MB (docs/performance.md)."""
_CRASH_STREAM = 0x43_52_41_53  # "CRAS": random crash plans draw on their own stream of the seed

_ITEM = re.compile(r"^\s*(\d+)\s*@\s*(?:(g)(?:\s*\+\s*([0-9.eE+-]+))?|([0-9.eE+-]+))\s*$")
_RANDOM = re.compile(r"^\s*random\s*:\s*(\d+)\s*(?::\s*([0-9.eE+-]+))?\s*$")


@dataclass(frozen=True, kw_only=True)
class RunRequest:
    """The options of ``gather3d run`` before resolution (None: the default)."""

    robots: int | None = None
    scenario: str = "ball"
    seed: int = 0
    delta: float | None = None
    truncation: str = "rigid"
    speed: float | None = None
    crash: str | None = None
    time_limit_s: float = 60.0
    algorithm: str = "gathering3d"
    run_id: str | None = None
    clock_scale: float = 1.0
    """Multiplies every wait range of the default clock (0: robots never wait between phases)."""
    engine: str = "zenoh"
    scheduler: str = "async"
    chaos: str | None = None
    """Process faults for a zenoh run (:mod:`gather3d.chaos`)."""
    unreachable_s: float = DEFAULT_UNREACHABLE_S
    """How long a robot may be unreachable before it counts as crashed (``RunConfig.unreachable_s``)."""


def _float(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"{what}: {text!r} is not a number") from None
    if not math.isfinite(value) or value < 0.0:
        raise ConfigError(f"{what}: {text!r} must be a finite number >= 0")
    return value


def parse_crash_plan(text: str, *, n_robots: int, seed: int, horizon_s: float) -> tuple[CrashSpec, ...]:
    """The crash plan ``text`` (see module docstring), resolved: random picks drawn from ``seed``."""
    m = _RANDOM.match(text)
    if m:
        f = int(m.group(1))
        until = _float(m.group(2), "--crash random:F:T") if m.group(2) else horizon_s
        if f > n_robots:
            raise ConfigError(f"--crash random:{f}: there are only {n_robots} robots")
        rng = np.random.default_rng([seed, _CRASH_STREAM])
        who = sorted(int(k) for k in rng.choice(n_robots, size=f, replace=False))
        times = rng.uniform(0.0, until, size=f)
        return tuple(CrashSpec(robot_id=k, at_s=round(float(t), 6)) for k, t in zip(who, times, strict=True))
    out: list[CrashSpec] = []
    seen: set[int] = set()
    for item in text.split(","):
        if not item.strip():
            continue
        m = _ITEM.match(item)
        if not m:
            raise ConfigError(
                f"--crash: cannot read {item.strip()!r} (expected ROBOT@SECONDS, ROBOT@g, ROBOT@g+SECONDS or random:F)"
            )
        robot_id = int(m.group(1))
        if robot_id >= n_robots:
            raise ConfigError(f"--crash: robot {robot_id} is not a robot (there are {n_robots}: 0..{n_robots - 1})")
        if robot_id in seen:
            raise ConfigError(f"--crash: robot {robot_id} is listed twice")
        seen.add(robot_id)
        if m.group(2):
            at_s = _float(m.group(3), f"--crash {item.strip()}") if m.group(3) else 0.0
            out.append(CrashSpec(robot_id=robot_id, at_s=at_s, after_gathering=True))
        else:
            out.append(CrashSpec(robot_id=robot_id, at_s=_float(m.group(4), f"--crash {item.strip()}")))
    return tuple(out)


def load_scenario_file(path: Path) -> tuple[Array, Any, str]:
    """Positions (shape ``(n, 3)``), the raw crash plan (or None) and the name of a scenario file."""
    if not path.exists():
        raise ConfigError(f"scenario file {path} does not exist")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"scenario file {path}: cannot read it ({exc})") from None
    try:
        if path.suffix == ".toml":
            data: Any = tomllib.loads(text)
        elif path.suffix == ".json":
            data = json.loads(text)
        else:
            raise ConfigError(f"scenario file {path}: expected a .toml or .json file")
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"scenario file {path}: not TOML ({exc})") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"scenario file {path}: not JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"scenario file {path}: expected a table with 'positions'")
    unknown = sorted(set(data) - {"positions", "crashes", "name"})
    if unknown:
        raise ConfigError(
            f"scenario file {path}: unknown field(s) {', '.join(unknown)} (known: positions, crashes, name)"
        )
    raw = data.get("positions")
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"scenario file {path}: 'positions' must be a non-empty list of [x, y, z]")
    for k, p in enumerate(raw):
        ok = isinstance(p, list) and len(p) == 3
        ok = ok and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in p)
        if not ok:
            raise ConfigError(f"scenario file {path}: positions[{k}] must be 3 finite numbers, got {p!r}")
    positions = np.array(raw, dtype=np.float64)
    if not np.all(np.isfinite(positions)):
        raise ConfigError(f"scenario file {path}: a coordinate is too large for a float")
    if len(np.unique(positions, axis=0)) != len(positions):
        raise ConfigError(f"scenario file {path}: two robots start at the same position")
    name = data.get("name", path.stem)
    if not isinstance(name, str):
        raise ConfigError(f"scenario file {path}: 'name' must be a string")
    return positions, data.get("crashes"), name


def _file_crashes(raw: Any, *, path: str, n_robots: int, seed: int, horizon_s: float) -> tuple[CrashSpec, ...]:
    if raw is None:
        return ()
    if isinstance(raw, str):
        return parse_crash_plan(raw, n_robots=n_robots, seed=seed, horizon_s=horizon_s)
    if not isinstance(raw, list):
        raise ConfigError(f"scenario file {path}: 'crashes' must be a plan string or a list of tables")
    out: list[CrashSpec] = []
    for i, c in enumerate(raw):
        if not isinstance(c, dict) or not set(c) <= {"robot_id", "at_s", "after_gathering"}:
            raise ConfigError(f"scenario file {path}: crashes[{i}] must hold robot_id, at_s, after_gathering")
        try:
            out.append(CrashSpec(**c))
        except TypeError as exc:
            raise ConfigError(f"scenario file {path}: crashes[{i}]: {exc}") from None
        if any(prev.robot_id == out[-1].robot_id for prev in out[:-1]):
            raise ConfigError(f"scenario file {path}: crashes[{i}]: robot {out[-1].robot_id} is listed twice")
    return tuple(out)


def check_fleet_size(n_robots: int, *, engine: str) -> None:
    """Refuse a swarm too large for ``engine`` before anything is resolved or started."""
    if engine == "zenoh" and n_robots > MAX_ZENOH_ROBOTS:
        raise ConfigError(
            f"--robots {n_robots}: the zenoh engine runs at most {MAX_ZENOH_ROBOTS} robots "
            "(one ~20 MB process each); use --engine sim for more"
        )
    if n_robots > MAX_ROBOTS:
        raise ConfigError(f"--robots {n_robots}: the sim engine runs at most {MAX_ROBOTS} robots")


def scaled_clock(scale: float) -> ClockSpec:
    """The default robot clock with every wait range multiplied by ``scale`` (drift unchanged)."""
    if not (math.isfinite(scale) and scale >= 0.0):
        raise ConfigError(f"--clock-scale must be a finite number >= 0, got {scale!r}")
    base = ClockSpec()

    def times(span: tuple[float, float]) -> tuple[float, float]:
        return (span[0] * scale, span[1] * scale)

    return ClockSpec(
        drift=base.drift,
        look_to_compute_s=times(base.look_to_compute_s),
        compute_to_move_s=times(base.compute_to_move_s),
        idle_s=times(base.idle_s),
    )


def new_run_id(seed: int) -> str:
    """A fresh run id: ``run-SEED-RANDOM`` (the random part only keeps runs apart, it decides nothing)."""
    return f"run-{seed}-{uuid.uuid4().hex[:8]}"


MAX_START_COORDINATE = 1e9
"""The largest starting coordinate (absolute) a run accepts: three orders of magnitude inside the
protocol's coordinate limit (:data:`gather3d.messages.MAX_COORDINATE`), room for the rule's climbs."""


def resolve(req: RunRequest) -> RunConfig:
    """The :class:`RunConfig` for ``req``: scenario, defaults and crash plan resolved from the seed."""
    if req.robots is not None and req.robots < 1:
        raise ConfigError(f"--robots must be >= 1, got {req.robots}")
    if req.robots is not None:
        check_fleet_size(req.robots, engine=req.engine)
    if req.seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {req.seed}")
    if req.algorithm not in RULES:
        raise ConfigError(f"--algorithm must be one of {', '.join(sorted(RULES))}, got {req.algorithm!r}")
    file_crashes: Any = None
    if req.scenario in SCENARIOS:
        positions = SCENARIOS[req.scenario].positions(req.robots, seed=req.seed)
        name = req.scenario
    elif req.scenario.endswith((".toml", ".json")) or "/" in req.scenario:
        path = Path(req.scenario)
        positions, file_crashes, name = load_scenario_file(path)
        if req.robots is not None and req.robots != len(positions):
            raise ConfigError(f"--robots {req.robots} but scenario file {path} has {len(positions)} positions")
    else:
        raise ConfigError(
            f"--scenario {req.scenario!r} is neither a built-in ({', '.join(SCENARIOS)}) nor a .toml/.json file"
        )
    n = len(positions)
    check_fleet_size(n, engine=req.engine)
    widest = float(np.max(np.abs(np.asarray(positions, dtype=np.float64)))) if n else 0.0
    if not widest <= MAX_START_COORDINATE:
        raise ConfigError(
            f"--scenario {req.scenario}: a starting coordinate of {widest:.3g}; keep them within "
            f"+-{MAX_START_COORDINATE:.0e} (the protocol carries coordinates up to {MAX_COORDINATE:.0e}, "
            "and the rule may send a robot far above the swarm): scale the positions down"
        )
    with np.errstate(over="ignore", invalid="ignore"):  # an overflowing span is reported just below
        d0 = diameter(positions)
    if not math.isfinite(d0):
        raise ConfigError(f"--scenario {req.scenario}: the starting positions are too far apart for a float")
    size = d0 if d0 > 0.0 else 1.0
    if req.delta is not None and not (math.isfinite(req.delta) and req.delta > 0.0):
        raise ConfigError(f"--delta must be a finite number > 0, got {req.delta!r}")
    delta = req.delta if req.delta is not None else DEFAULT_DELTA_SHARE * size
    speed = req.speed if req.speed is not None else size / DEFAULT_CROSSING_S
    if not (math.isfinite(speed) and speed > 0.0):
        raise ConfigError(f"--speed must be a finite number > 0, got {speed!r}")
    horizon_s = size / speed
    check_unreachable_s("--unreachable-s", req.unreachable_s)
    if req.crash is not None:
        if file_crashes:  # two plans for one run: neither may silently win
            raise ConfigError(
                f"--crash {req.crash} and the crashes of scenario file {req.scenario}: give one "
                "(drop --crash, or the file's crashes)"
            )
        crashes = parse_crash_plan(req.crash, n_robots=n, seed=req.seed, horizon_s=horizon_s)
    else:
        crashes = _file_crashes(file_crashes, path=req.scenario, n_robots=n, seed=req.seed, horizon_s=horizon_s)
    run_id = req.run_id or new_run_id(req.seed)
    try:
        return RunConfig(
            run_id=run_id,
            seed=req.seed,
            positions=tuple((float(p[0]), float(p[1]), float(p[2])) for p in positions),
            delta=float(delta),
            truncation=req.truncation,
            speed=float(speed),
            crashes=crashes,
            time_limit_s=req.time_limit_s,
            clock=scaled_clock(req.clock_scale),
            scenario=name,
            algorithm=req.algorithm,
            engine=req.engine,
            scheduler=req.scheduler,
            chaos=req.chaos or "",
            unreachable_s=req.unreachable_s,
        )
    except ValueError as exc:  # RunKeys rejects a bad run id with ValueError
        raise ConfigError(f"--run-id: {exc}") from None
