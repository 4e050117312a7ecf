"""Sweep files: a grid of runs, each resolved from its parameters and seed into a :class:`RunConfig`.

A sweep file is TOML::

    name = "demo"                 # optional (default: the file's stem)
    workers = 2                   # sim runs in parallel (0: in this process)
    zenoh_workers = 1             # zenoh runs at once (each is 1 + n processes)
    time_limit_s = 60.0           # per run (simulated seconds on the sim engine)
    expect = "gathered"           # optional: check every row (fault campaigns)

    [grid]                        # every key a list; the runs are the product
    engine = ["sim"]              # sim | zenoh
    algorithm = ["gathering3d"]   # gather3d.RULES
    n = [10, 20]                  # robots
    f = [0, 2, "n-1"]             # crashes (an int, or "n-1")
    crash = ["random"]            # how the f crashes happen (below)
    delta = [0.1]                 # delta as a share of the initial diameter
    truncation = ["rigid"]        # rigid | random | min
    scheduler = ["async"]         # sim.SCHEDULERS (zenoh runs are async)
    scenario = ["ball"]           # gather3d.scenarios.SCENARIOS
    seeds = 3                     # a count (0, 1, 2) or a list
    chaos = ["", "kill-robot"]    # process faults of zenoh runs (gather3d run --chaos; "": none)

Crash kinds, with T the time one crossing of the initial diameter takes at
the run's speed (so crashes land while robots are moving, often mid-move):
``random`` (f distinct robots at times uniform in [0, T]), ``top`` (every
robot on the initial top plane, at times uniform in [0, T]; f ignored; when
every robot is on the top plane, the last one is spared),
``after`` (f robots at times uniform in [0, T] after the swarm first
gathers), or a literal ``gather3d run --crash`` plan (``0@0.1,3@g``).
Random picks come from the run's seed. Combinations that cannot exist (f
above n - 1, a plan naming a robot id >= n, ``zenoh`` with a synchronous
scheduler, a fixed-size scenario with another n, fewer robots than a
scenario needs, a chaos plan on the sim engine or with more robot faults
than robots) are dropped, and counted, when the grid is expanded.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gather3d.chaos import ROBOT_KINDS, parse_chaos
from gather3d.config import SCHEDULERS, RunConfig
from gather3d.errors import ConfigError
from gather3d.geometry import diameter, snapshot_scale, top_plane
from gather3d.rule import RULES
from gather3d.scenarios import SCENARIOS
from gather3d.tolerance import REL_TOL
from orchestrator.run_options import MAX_ROBOTS, MAX_ZENOH_ROBOTS, RunRequest, parse_crash_plan, resolve

GRID_KEYS = ("engine", "algorithm", "n", "f", "crash", "delta", "truncation", "scheduler", "scenario", "seeds", "chaos")
TOP_KEYS = ("name", "workers", "zenoh_workers", "time_limit_s", "expect", "grid", "description")
EXPECTATIONS = ("gathered",)
CAMPAIGN_DIR = Path(__file__).parent / "campaigns"
_CRASH_TAG = 0x53_57_43_52  # "SWCR": the sweep's crash picks, a stream of the run's seed

_DEFAULTS: dict[str, list[Any]] = {
    "engine": ["sim"],
    "algorithm": ["gathering3d"],
    "n": [10],
    "f": [0],
    "crash": ["random"],
    "delta": [0.1],
    "truncation": ["rigid"],
    "scheduler": ["async"],
    "scenario": ["ball"],
    "chaos": [""],
}


@dataclass(frozen=True, kw_only=True)
class RunParams:
    """One row of a sweep: every parameter of the run."""

    engine: str
    algorithm: str
    n: int
    f: int
    crash: str
    delta: float
    """Share of the initial diameter."""
    truncation: str
    scheduler: str
    scenario: str
    seed: int
    time_limit_s: float
    chaos: str = ""
    """Process faults (``gather3d run --chaos``), zenoh rows only; "" none."""

    @property
    def key(self) -> str:
        """A stable name for the run: the same parameters give the same key (resumption relies on it)."""
        params = asdict(self)
        if not params["chaos"]:
            del params["chaos"]  # rows without chaos keep the keys they had before chaos existed
        text = json.dumps(params, sort_keys=True)
        return "sw-" + hashlib.sha256(text.encode()).hexdigest()[:12]

    def to_dict(self) -> dict[str, Any]:
        return {"key": self.key, **asdict(self)}


@dataclass(frozen=True)
class SweepSpec:
    name: str
    workers: int
    zenoh_workers: int
    expect: str | None
    runs: list[RunParams]
    dropped: int
    """Grid points that cannot exist (see module docstring)."""
    description: str = ""
    """What the sweep is for (the file's ``description``), for ``gather3d sweep --list``."""


def _list(grid: dict[str, Any], key: str) -> list[Any]:
    if key not in grid:
        return _DEFAULTS[key]
    value = grid[key]
    if not isinstance(value, list) or not value:
        raise ConfigError(f"grid.{key} must be a non-empty list, got {value!r}")
    return value


def _choices(values: list[Any], key: str, known: tuple[str, ...] | list[str]) -> None:
    for v in values:
        if v not in known:
            raise ConfigError(f"grid.{key}: {v!r} is not one of {', '.join(known)}")


def load_sweep(path_or_name: str) -> SweepSpec:
    """The sweep file at ``path_or_name``, or the built-in campaign of that name (``orchestrator/campaigns``)."""
    path = Path(path_or_name)
    if not path.exists() and (CAMPAIGN_DIR / f"{path_or_name}.toml").exists():
        path = CAMPAIGN_DIR / f"{path_or_name}.toml"
    if not path.exists():
        known = ", ".join(builtin_campaigns())
        raise ConfigError(f"no sweep file {path_or_name!r} (built-in campaigns: {known})")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"sweep file {path}: not TOML ({exc})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"sweep file {path}: cannot read it ({exc})") from None
    return parse_sweep(data, default_name=path.stem)


def builtin_campaigns() -> list[str]:
    return sorted(p.stem for p in CAMPAIGN_DIR.glob("*.toml"))


def parse_sweep(data: dict[str, Any], *, default_name: str = "sweep") -> SweepSpec:
    """The sweep described by ``data`` (a parsed sweep file), its grid expanded."""
    unknown = sorted(set(data) - set(TOP_KEYS))
    if unknown:
        raise ConfigError(f"sweep file: unknown field(s) {', '.join(unknown)} (known: {', '.join(TOP_KEYS)})")
    grid = data.get("grid", {})
    if not isinstance(grid, dict):
        raise ConfigError("sweep file: [grid] must be a table")
    bad = sorted(set(grid) - set(GRID_KEYS))
    if bad:
        raise ConfigError(f"grid: unknown key(s) {', '.join(bad)} (known: {', '.join(GRID_KEYS)})")
    workers = data.get("workers", 2)
    zenoh_workers = data.get("zenoh_workers", 1)
    for name, v in (("workers", workers), ("zenoh_workers", zenoh_workers)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ConfigError(f"{name} must be an int >= 0, got {v!r}")
    time_limit_s = data.get("time_limit_s", 60.0)
    if (
        isinstance(time_limit_s, bool)
        or not isinstance(time_limit_s, int | float)
        or not (math.isfinite(time_limit_s) and time_limit_s > 0)
    ):
        raise ConfigError(f"time_limit_s must be a finite number > 0, got {time_limit_s!r}")
    expect = data.get("expect")
    if expect is not None and expect not in EXPECTATIONS:
        raise ConfigError(f"expect must be one of {', '.join(EXPECTATIONS)}, got {expect!r}")
    if "grid" not in data:
        raise ConfigError("sweep file: no [grid] table, so nothing to sweep (give at least one key, e.g. n = [5, 10])")

    engines = _list(grid, "engine")
    _choices(engines, "engine", ("sim", "zenoh"))
    algorithms = _list(grid, "algorithm")
    _choices(algorithms, "algorithm", sorted(RULES))
    truncations = _list(grid, "truncation")
    _choices(truncations, "truncation", ("rigid", "random", "min"))
    schedulers = _list(grid, "scheduler")
    _choices(schedulers, "scheduler", SCHEDULERS)
    scenarios = _list(grid, "scenario")
    _choices(scenarios, "scenario", list(SCENARIOS))
    ns = _list(grid, "n")
    for v in ns:
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ConfigError(f"grid.n: {v!r} is not an int >= 1")
        if v > MAX_ROBOTS:
            raise ConfigError(f"grid.n: {v} is more than the {MAX_ROBOTS} robots a run can have")
        if v > MAX_ZENOH_ROBOTS and "zenoh" in engines:
            raise ConfigError(f"grid.n: {v} is more than the {MAX_ZENOH_ROBOTS} robots of a zenoh run")
    fs = _list(grid, "f")
    for v in fs:
        if v != "n-1" and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
            raise ConfigError(f'grid.f: {v!r} is not an int >= 0 or "n-1"')
    crashes = _list(grid, "crash")
    for v in crashes:
        if not isinstance(v, str) or not (v in ("random", "top", "after") or "@" in v):
            raise ConfigError(f"grid.crash: {v!r} is not random, top, after or a plan like 0@0.1,2@g")
        if "@" in v:  # a literal plan: read now, not once per row (robots beyond n are dropped below)
            try:
                parse_crash_plan(v, n_robots=MAX_ROBOTS, seed=0, horizon_s=1.0)
            except ConfigError as exc:
                raise ConfigError(f"grid.crash: {exc}") from None
    deltas = _list(grid, "delta")
    for v in deltas:
        if isinstance(v, bool) or not isinstance(v, int | float) or not (math.isfinite(v) and v > 0):
            raise ConfigError(f"grid.delta: {v!r} is not a number > 0 (a share of the initial diameter)")
    chaos_plans = _list(grid, "chaos")
    for v in chaos_plans:
        if not isinstance(v, str):
            raise ConfigError(f'grid.chaos: {v!r} is not a plan string (gather3d run --chaos; "" for none)')
        try:
            parse_chaos(v, n_robots=MAX_ROBOTS, seed=0)
        except ConfigError as exc:
            raise ConfigError(f"grid.chaos: {exc}") from None
    seeds_raw = grid.get("seeds", 1)
    if isinstance(seeds_raw, int) and not isinstance(seeds_raw, bool) and seeds_raw >= 1:
        seeds = list(range(seeds_raw))
    elif isinstance(seeds_raw, list) and seeds_raw and all(isinstance(s, int) and s >= 0 for s in seeds_raw):
        seeds = list(seeds_raw)
    else:
        raise ConfigError(f"grid.seeds must be a count >= 1 or a list of ints >= 0, got {seeds_raw!r}")

    runs: list[RunParams] = []
    dropped = 0
    seen: set[str] = set()
    # Two products of at most six, so that each name keeps its type; the order is the flat product's.
    for (engine, alg, n, f, crash, delta), (trunc, sched, scen, seed, chaos) in itertools.product(
        itertools.product(engines, algorithms, ns, fs, crashes, deltas),
        itertools.product(truncations, schedulers, scenarios, seeds, chaos_plans),
    ):
        scenario = SCENARIOS[scen]
        f_int = n - 1 if f == "n-1" else int(f)
        if crash == "top" or "@" in crash:
            f_int = 0  # the plan says who crashes
        ok = f_int <= max(n - 1, 0)
        ok = ok and not ("@" in crash and _plan_robots(crash) > n - 1)
        ok = ok and not (engine == "zenoh" and sched != "async")
        ok = ok and (scenario.fixed_n is None or scenario.fixed_n == n) and n >= scenario.min_n
        ok = ok and not (chaos and (engine != "zenoh" or _chaos_robots(chaos) > n))
        if not ok:
            dropped += 1
            continue
        p = RunParams(
            engine=engine,
            algorithm=alg,
            n=n,
            f=f_int,
            crash=crash,
            delta=float(delta),
            truncation=trunc,
            scheduler=sched,
            scenario=scen,
            seed=int(seed),
            time_limit_s=float(time_limit_s),
            chaos=chaos,
        )
        if p.key in seen:
            continue
        seen.add(p.key)
        runs.append(p)
    name = data.get("name", default_name)
    if not isinstance(name, str):
        raise ConfigError(f"name must be a string, got {name!r}")
    if name.strip() in ("", ".", "..") or "/" in name or "\\" in name:
        # The default output is sweeps/NAME: it must be one directory of its own.
        raise ConfigError(f"name must be a non-empty directory name without / (it names sweeps/NAME), got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"description must be a string, got {description!r}")
    return SweepSpec(name=name, workers=workers, zenoh_workers=zenoh_workers, expect=expect, runs=runs,
                     dropped=dropped, description=description)  # fmt: skip


def _chaos_robots(plan: str) -> int:
    """How many robots a chaos plan's faults pick."""
    return sum(1 for f in parse_chaos(plan, n_robots=MAX_ROBOTS, seed=0) if f.kind in ROBOT_KINDS)


def _plan_robots(plan: str) -> int:
    """The largest robot id a literal crash plan names."""
    return max(c.robot_id for c in parse_crash_plan(plan, n_robots=MAX_ROBOTS, seed=0, horizon_s=1.0))


def _crash_text(p: RunParams, positions: np.ndarray[Any, Any], *, horizon_s: float) -> str | None:
    """The ``--crash`` plan for the row (None: no crashes)."""
    rng = np.random.default_rng([p.seed, _CRASH_TAG])
    if "@" in p.crash:
        return p.crash
    if p.crash == "top":
        eps = REL_TOL * snapshot_scale(positions)
        who = sorted(int(k) for k in top_plane(positions, eps=eps))
        if len(who) >= p.n:  # everyone on top (a planar swarm): keep one alive
            who = who[:-1]
        times = rng.uniform(0.0, horizon_s, size=len(who))
        return ",".join(f"{k}@{t:.6f}" for k, t in zip(who, times, strict=True)) or None
    if p.f == 0:
        return None
    if p.crash == "random":
        return f"random:{p.f}"
    who = sorted(int(k) for k in rng.choice(p.n, size=p.f, replace=False))
    times = rng.uniform(0.0, horizon_s, size=p.f)
    return ",".join(f"{k}@g+{t:.6f}" for k, t in zip(who, times, strict=True))


def resolve_run(p: RunParams) -> RunConfig:
    """The run configuration of row ``p`` (its run id is the row's key)."""
    base = resolve(
        RunRequest(
            robots=p.n,
            scenario=p.scenario,
            seed=p.seed,
            truncation=p.truncation,
            time_limit_s=p.time_limit_s,
            algorithm=p.algorithm,
            run_id=p.key,
            engine=p.engine,
            scheduler=p.scheduler,
        )
    )
    positions = np.array(base.positions, dtype=np.float64)
    d0 = diameter(positions)
    size = d0 if d0 > 0.0 else 1.0
    horizon_s = size / base.speed
    text = _crash_text(p, positions, horizon_s=horizon_s)
    crashes = () if text is None else parse_crash_plan(text, n_robots=p.n, seed=p.seed, horizon_s=horizon_s)
    data = base.to_dict()
    data["delta"] = p.delta * size
    data["crashes"] = [asdict(c) for c in crashes]
    data["chaos"] = p.chaos
    return RunConfig.from_dict(data)
