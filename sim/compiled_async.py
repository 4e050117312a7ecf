"""The Python side of the sim's compiled async pass (:mod:`sim.async_pass`): its state, its records, its returns.

:class:`CompiledAsyncRun` builds the pass's arrays from a started
:class:`~sim.engine.SimEngine` (the model's own arrays are shared: the pass
changes them in place; the rest of the model's, the world core's and the
robots' state is copied in), calls the pass until the run ends, and on each
return does what the pass asked: writes its records with the log's writer,
refills a robot's clock from its generator, calls the progress callback. It
writes the state back into the model, the world core and the engine, so that
``engine.stop`` and the summary see what the interpreted engine would. It is
the one place outside ``world/model.py`` that reads and writes the model's
private bookkeeping (open Looks, armed crashes, gathered points, the move-end
heap) and the robots' clocks' draws; ``tests/unit/test_async_pass.py`` pins
the result to the interpreted engine's, byte for byte.
"""

from __future__ import annotations

import contextlib
import importlib.util
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from gather3d.compiled import cache_dir, compiled_decide, compiled_kernel_function, jit_functions
from gather3d.compiled import will_compile as kernel_will_compile
from sim.async_pass import (
    END_REASONS,
    ERROR_GATHERED_CAP,
    ERROR_RULE,
    ERROR_WORLD,
    F_CLOCK,
    F_DELTA,
    F_FIRST_GATHERED,
    F_LIMIT,
    F_MAX_MOVE,
    F_MODEL_NOW,
    F_REL_TOL,
    F_SIZE,
    F_SPEED,
    F_START,
    F_TOL,
    I_COCIRCLE,
    I_EPOCH,
    I_LIVE,
    I_LOOKS,
    I_MAX_LOOKS,
    I_MOVES,
    I_NARMED,
    I_NGATHERED,
    I_NPLAN,
    I_NQ,
    I_NREC,
    I_ORDER,
    I_PROGRESS_EVERY,
    I_REFILL,
    I_REFUSALS,
    I_REJECTED,
    I_SIZE,
    I_TRUNCATED,
    I_TRUNCATION,
    I_UNTIL_GATHERED,
    LOOK,
    MIN_DOUBLES,
    NEED_DOUBLES,
    NEED_FLUSH,
    NEED_PROGRESS,
    REC_CRASH,
    REC_GATHERED,
    REC_LOOK,
    REC_LOOK_HERE,
    REC_MOVE,
    REC_MOVE_END,
    REC_MOVE_HERE,
    REC_REJECTED,
    RECORD_WIDTH,
)
from world.model import crashed_refusal

if TYPE_CHECKING:
    from sim.engine import SimEngine

_RECORD_CAP_MIN = 8192
_GATHERED_CAP = 4096
"""Points at which one run can be judged gathered (each a new one): beyond, the pass stops with an error."""
_DOUBLES_CAP = 2 * 256


def _case_names() -> list[str]:
    from gather3d.rule import CASES_BY_CODE

    return [case.value for case in CASES_BY_CODE]


@dataclass
class _Arrays:
    world: tuple[Any, ...]
    crashes: tuple[Any, ...]
    gathered: NDArray[np.float64]
    robots: tuple[Any, ...]
    clocks: tuple[Any, ...]
    queue: NDArray[np.float64]
    recs: NDArray[np.float64]
    notices: NDArray[np.float64]
    iv: NDArray[np.int64]
    fv: NDArray[np.float64]


class CompiledAsyncRun:
    """One started :class:`~sim.engine.SimEngine` run driven by the compiled pass (see module docstring).

    The model's arrays are shared with the pass (it changes them in place); the rest of the model's,
    the world core's and the engine's state is copied in here and written back at every return, so
    that a progress callback, ``engine.stop`` and the summary see what the interpreted engine would.
    """

    def __init__(self, engine: SimEngine, run: Any) -> None:
        from gather3d.tolerance import REL_TOL
        from world.rules import TRUNCATION_CODES

        self._engine = engine
        self._run = run
        m = engine.model
        core = engine.core
        n = m.n_robots
        if core.start_t is None:
            raise RuntimeError("the compiled pass drives a started run")
        open_msg = np.full(n, -1, dtype=np.int64)
        open_epoch = np.full(n, -1, dtype=np.int64)
        open_pos = np.zeros((n, 3))
        for k, look in m._open_look.items():
            open_msg[k], open_epoch[k], open_pos[k] = look.msg_id, look.epoch, look.pos_in_world
        logged = np.zeros((n, 3))
        for k in range(n):
            logged[k] = core.event_log.writer.positions.at(k)
        world = (m._pos, m._stop, m._t0, m._t1, m._moving, m._move_msg, m._move_null, m._move_look_epoch,
                 m._alive, m._cycles, m._null_epoch, open_msg, open_epoch, open_pos, logged)  # fmt: skip
        n_crashes = len(engine.config.crashes) + 1
        armed_t, armed_r = np.zeros(n_crashes), np.zeros(n_crashes, dtype=np.int64)
        for i, (due, r) in enumerate(m._armed):
            armed_t[i], armed_r[i] = due, r
        plan_at, plan_r = np.zeros(n_crashes), np.zeros(n_crashes, dtype=np.int64)
        for i, c in enumerate(m._plan):
            if not c.after_gathering:
                raise RuntimeError("a crash planned at a time that the start did not arm")
            plan_at[i], plan_r[i] = c.at_s, c.robot_id
        gathered = np.zeros((_GATHERED_CAP, 3))
        for i, point in enumerate(m._gathered_points):
            gathered[i] = point
        frames = np.zeros((n, 5))
        spans = np.zeros((n, 6))
        drift = np.zeros(n)
        for k, robot in enumerate(engine.robots):
            frames[k, :4] = robot.frame.rotation_terms
            frames[k, 4] = robot.frame.unit_length
            spec = robot.clock._spec
            spans[k] = (*spec.look_to_compute_s, *spec.compute_to_move_s, *spec.idle_s)
            drift[k] = robot.clock.drift
        next_id = np.ones(n, dtype=np.int64)  # robot_loop's first Look is message 1
        due_kind = np.full(n, LOOK, dtype=np.int64)
        due_msg = np.ones(n, dtype=np.int64)
        robots = (frames, next_id, due_kind, due_msg, np.zeros(n, dtype=np.int64), np.zeros((n, 3)),
                  np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.bool_), np.full(n, -1, dtype=np.int64),
                  np.zeros(n, dtype=np.bool_))  # fmt: skip
        doubles = np.zeros((n, _DOUBLES_CAP))
        clocks = (doubles, np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64), drift, spans)
        queue = np.zeros((n + 1, 3))
        for k in range(n):  # every robot's first Look at the start, in robot order
            queue[k] = (0.0, k, k)
        iv = np.zeros(I_SIZE, dtype=np.int64)
        iv[I_EPOCH], iv[I_LIVE], iv[I_TRUNCATED] = m._epoch, m.live_count, m._truncated_moves
        iv[I_LOOKS], iv[I_MOVES], iv[I_REFUSALS] = engine.stats.looks, engine.stats.moves, engine.stats.refusals
        iv[I_REJECTED], iv[I_ORDER], iv[I_NQ] = core.rejected, n, n
        iv[I_NARMED], iv[I_NPLAN], iv[I_NGATHERED] = len(m._armed), len(m._plan), len(m._gathered_points)
        from sim.engine import PROGRESS_EVERY

        iv[I_PROGRESS_EVERY], iv[I_MAX_LOOKS] = PROGRESS_EVERY, engine.max_looks
        iv[I_UNTIL_GATHERED] = engine.until_gathered
        iv[I_TRUNCATION] = TRUNCATION_CODES[m.truncation]
        iv[I_COCIRCLE] = engine.config.algorithm == "gathering3d"
        fv = np.zeros(F_SIZE)
        first = m._first_gathered_t
        fv[F_CLOCK], fv[F_MODEL_NOW] = engine.clock.t_s, m.now_s
        fv[F_FIRST_GATHERED] = math.nan if first is None else first
        fv[F_START], fv[F_LIMIT] = core.start_t, engine.time_limit_s
        fv[F_DELTA], fv[F_SPEED], fv[F_TOL] = m.delta, m.speed, m.contact_tol
        fv[F_REL_TOL], fv[F_MAX_MOVE] = REL_TOL, m.max_move
        self._a = _Arrays(world, (armed_t, armed_r, plan_at, plan_r), gathered, robots, clocks, queue,
                          np.zeros((max(_RECORD_CAP_MIN, 8 * n + 64), RECORD_WIDTH)), np.zeros((2 * n + 8, 3)),
                          iv, fv)  # fmt: skip
        self._cases = _case_names()
        self._written = 0  # rows of the record buffer already written (see _write_records)
        self._refill()

    def drive(self) -> str:
        """Run to the end; returns the end reason for ``run_end`` (the state written back to the engine).

        Whatever ends it early (Ctrl-C, a failed write) leaves the log and the engine as the pass left
        them at its last return: the records it made are written, the state is written back, so that
        ``engine.stop`` ends a whole log.
        """
        try:
            return self._drive()
        except BaseException:
            with contextlib.suppress(Exception):  # the log may be what failed: the first error is the one
                self._write_records()
            self._sync(final=True)
            raise

    def _drive(self) -> str:
        a = self._a
        engine = self._engine
        while True:
            code = self._run(a.world, a.crashes, a.gathered, a.robots, a.clocks, a.queue, a.recs, a.notices,
                             a.iv, a.fv, engine.model._shuffle_rng, engine.model._trunc_rng)  # fmt: skip
            t0 = time.process_time()
            self._write_records()
            engine.stats.records_cpu_s += time.process_time() - t0
            if code == NEED_DOUBLES:
                self._refill()
            elif code == NEED_FLUSH:
                pass
            elif code == NEED_PROGRESS:
                if engine.on_progress is not None:
                    self._sync(final=False)
                    engine.on_progress(engine)
            else:
                self._sync(final=True)
                if code in END_REASONS:
                    return END_REASONS[code]
                what = {ERROR_RULE: "the rule gave no finite destination",
                        ERROR_WORLD: "a Look or Move the world would not serve",
                        ERROR_GATHERED_CAP: f"more than {_GATHERED_CAP} gathering points"}  # fmt: skip
                raise RuntimeError(f"the compiled async pass stopped: {what.get(code, f'code {code}')}")

    def _refill(self) -> None:
        """Every robot with fewer than two doubles left gets the next batch from its generator, after
        what it has left (the same stream as ``RobotClock``'s batches)."""
        from robot_agent.clock import DRAW_BATCH

        doubles, used, filled = self._a.clocks[0], self._a.clocks[1], self._a.clocks[2]
        for k in np.nonzero(filled - used < MIN_DOUBLES)[0].tolist():
            clock = self._engine.robots[k].clock
            left = doubles[k, used[k] : filled[k]].copy()
            if not used[k] and not filled[k]:  # the first fill: what the clock had drawn and not used
                left = np.array(clock._doubles[clock._next :], dtype=np.float64)
            doubles[k, : len(left)] = left
            doubles[k, len(left) : len(left) + DRAW_BATCH] = clock._rng.random(DRAW_BATCH)
            used[k], filled[k] = 0, len(left) + DRAW_BATCH
        self._a.iv[I_REFILL] = 0

    def _write_records(self) -> None:
        """The pass's records to the log, in order: the frequent ones packed here, the rare ones through
        the writer's own ``append`` (crash, gathered, rejected)."""
        a = self._a
        count = int(a.iv[I_NREC])
        if count == self._written:
            a.iv[I_NREC] = self._written = 0
            return
        log = self._engine.core.event_log
        cases = self._cases
        batch: list[list[Any]] = []
        events = 0
        placed: dict[int, list[float]] = {}
        # Rows before self._written are on disk: it moves on after each write, so that an interrupted
        # call, called again, writes each record once.
        for row, v in enumerate(a.recs[self._written : count].tolist(), start=self._written):
            code = int(v[0])
            if code == REC_LOOK_HERE:
                batch.append([code, v[1], int(v[2]), int(v[3]), v[7]])
                events += 1
            elif code in (REC_MOVE_HERE, REC_MOVE):
                record = [code, v[1], int(v[2]), int(v[3]), int(v[4]), cases[int(v[5])], v[6] != 0.0,
                          v[7:10], v[10:13], v[13:16], v[16], v[17], v[18] != 0.0, v[19], v[20]]  # fmt: skip
                if code == REC_MOVE_HERE:
                    del record[7]
                batch.append(record)
                events += 2
            elif code == REC_MOVE_END:
                point = v[4:7]
                batch.append([code, v[1], int(v[2]), int(v[3]), point, v[7], v[8] != 0.0, v[9] != 0.0])
                placed[int(v[2])] = point
                events += 1
            elif code == REC_LOOK:
                batch.append([code, v[1], int(v[2]), int(v[3]), v[4:7], v[7]])
                events += 1
            else:
                if batch:
                    log.put_records(batch, events=events, placed=placed)
                    batch, events, placed = [], 0, {}
                    self._written = row
                kind, t_s, fields = self._rare(code, v)
                log.put(kind, t_s=t_s, fields=fields)
                self._written = row + 1
        if batch:
            log.put_records(batch, events=events, placed=placed)
        a.iv[I_NREC] = self._written = 0

    @staticmethod
    def _rare(code: int, v: list[float]) -> tuple[str, float, dict[str, Any]]:
        """A crash, gathered or rejected record as the world core would put it: (kind, t_s, fields)."""
        if code == REC_CRASH:
            mm = int(v[7])
            fields = {"robot_id": int(v[2]), "pos": v[3:6], "cause": "plan", "mid_move": v[6] != 0.0,
                      "move_msg_id": mm if mm >= 0 else None, "tm": v[8]}  # fmt: skip
            return "crash", v[1], fields
        if code == REC_GATHERED:
            return "gathered", v[1], {"point": v[2:5]}
        if code == REC_REJECTED:
            r = int(v[2])
            refusal = crashed_refusal(r)
            request = "look" if int(v[3]) == LOOK else "move"
            return "rejected", v[1], {"robot_id": r, "code": refusal.code, "reason": refusal.reason,
                                      "request": request}  # fmt: skip
        raise RuntimeError(f"the compiled async pass wrote a record of unknown code {code}")

    def _sync(self, *, final: bool) -> None:
        """The pass's state written back into the model, the world core and the engine; ``final`` (the
        run is over) also into the robots, their clocks included (n batches of doubles: not for every
        progress call)."""
        import heapq

        from world.model import _STALE, _OpenLook, _PlannedCrash  # the model's bookkeeping, written back

        a = self._a
        engine = self._engine
        m = engine.model
        iv, fv = a.iv, a.fv
        m._epoch, m.live_count, m._truncated_moves = int(iv[I_EPOCH]), int(iv[I_LIVE]), int(iv[I_TRUNCATED])
        m._now = float(fv[F_MODEL_NOW])
        open_msg, open_epoch, open_pos = a.world[11], a.world[12], a.world[13]
        m._open_look = {
            k: _OpenLook(msg_id=int(open_msg[k]), epoch=int(open_epoch[k]), pos_in_world=tuple(open_pos[k].tolist()))
            for k in np.nonzero(open_msg >= 0)[0].tolist()
        }
        armed_t, armed_r, plan_at, plan_r = a.crashes
        m._armed = [(float(armed_t[i]), int(armed_r[i])) for i in range(int(iv[I_NARMED]))]
        m._plan = [_PlannedCrash(robot_id=int(plan_r[i]), at_s=float(plan_at[i]), after_gathering=True)
                   for i in range(int(iv[I_NPLAN]))]  # fmt: skip
        m._gathered_points = [tuple(p) for p in a.gathered[: int(iv[I_NGATHERED])].tolist()]
        first = float(fv[F_FIRST_GATHERED])
        m._first_gathered_t = None if math.isnan(first) else first
        m._ends = [(float(m._t1[k]), k) for k in np.nonzero(m._moving)[0].tolist()]
        heapq.heapify(m._ends)
        m._due_cache = _STALE
        engine.core.rejected = int(iv[I_REJECTED])
        engine.stats.looks, engine.stats.moves = int(iv[I_LOOKS]), int(iv[I_MOVES])
        engine.stats.refusals = int(iv[I_REFUSALS])
        engine.clock.t_s = float(fv[F_CLOCK])
        if not final:
            return
        next_id, done = a.robots[1], a.robots[9]
        doubles, used, filled = a.clocks[0], a.clocks[1], a.clocks[2]
        for k, robot in enumerate(engine.robots):
            robot.crashed = bool(done[k])
            robot.last_msg_id = int(next_id[k])
            robot.clock._doubles = doubles[k, used[k] : filled[k]].tolist()  # the clock continues the stream
            robot.clock._next = 0


_compiled: dict[str, Callable[..., int] | None] = {}


def compiled_shared() -> dict[str, Callable[..., Any]] | None:
    """The functions the pass shares with the interpreted engines, compiled, by name: the world's
    arithmetic (:data:`world.rules.RULE_FUNCTIONS`), the frame maps (:data:`gather3d.frames.FRAME_FUNCTIONS`),
    where the robots are and how points compare (:data:`gather3d.motion.MOTION_FUNCTIONS`) and the
    kernel's ``decide`` (as ``kernel_decide``); None without numba."""
    if "shared" in _shared:
        return _shared["shared"]
    decide = compiled_kernel_function("decide")
    if decide is None:
        _shared["shared"] = None
        return None
    import numba

    from gather3d import frames, motion
    from world import rules

    shared = jit_functions(numba, rules, rules.RULE_FUNCTIONS, {"_norm3": compiled_kernel_function("_norm3")})
    functions = {name: shared[name] for name in rules.RULE_FUNCTIONS}
    frame_scope = jit_functions(numba, frames, frames.FRAME_FUNCTIONS, {})
    functions.update({name: frame_scope[name] for name in frames.FRAME_FUNCTIONS})
    motion_scope = jit_functions(numba, motion, motion.MOTION_FUNCTIONS, {})
    functions.update({name: motion_scope[name] for name in motion.MOTION_FUNCTIONS})
    functions["kernel_decide"] = decide
    _shared["shared"] = functions
    return functions


_shared: dict[str, dict[str, Callable[..., Any]] | None] = {}


def compiled_async_pass() -> Callable[..., int] | None:
    """:func:`sim.async_pass.run_pass` compiled, calling the shared functions compiled
    (:func:`compiled_shared`); None without numba. Cached on disk beside the kernel
    (:mod:`gather3d.compiled`); numba compiles at the first call (:func:`warm`)."""
    if "run_pass" in _compiled:
        return _compiled["run_pass"]
    shared = compiled_shared()
    if shared is None:
        _compiled["run_pass"] = None
        return None
    import numba

    from sim import async_pass

    run: Callable[..., int] = jit_functions(numba, async_pass, async_pass.PASS_FUNCTIONS, shared)["run_pass"]
    _compiled["run_pass"] = run
    return run


def will_compile() -> bool:
    """True when the rule or the pass would be compiled now (numba is there, its cache holds neither)."""
    if "run_pass" in _compiled or importlib.util.find_spec("numba") is None:
        return False
    return kernel_will_compile() or not any(cache_dir().rglob("async_pass.run_pass-*.nbi"))


def warm(notice: Callable[[str], None]) -> None:
    """Compile the rule and the pass now, or load them from numba's cache, telling ``notice`` first when
    that takes a while (a minute, once per machine): a process about to run the sim calls it."""
    if will_compile():
        notice(f"compiling the rule and the sim engine (once per machine, about a minute; cached in {cache_dir()})")
    compiled_decide()
    if compiled_async_pass() is not None:
        warm_up()


def compiled_pass_for(engine: SimEngine) -> CompiledAsyncRun | None:
    """The compiled pass for this run, or None when it cannot drive it (then the interpreted loop does):
    no numba, a rule other than the two built-in ones, telemetry asked for (the pass keeps no decisions),
    or a scripted move length pending."""
    from gather3d.rule import RULES, gathering3d, gathering3d_mec

    builtin = {"gathering3d": gathering3d, "gathering3d-mec": gathering3d_mec}
    algorithm = engine.config.algorithm
    if engine.telemetry is not None or builtin.get(algorithm) is not RULES.get(algorithm):
        return None
    if engine.model.next_move_length is not None:
        return None
    run = compiled_async_pass()
    if run is None:
        return None
    return CompiledAsyncRun(engine, run)


def warm_up() -> None:
    """Compile the pass now (or load it from numba's cache): a three-robot run of a few cycles in a
    temporary directory, through the same types as every run (numba compiles at the first call)."""
    import tempfile
    from pathlib import Path

    from gather3d.config import RunConfig
    from sim.engine import SimEngine

    points = ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.5))
    config = RunConfig(run_id="warm-up", seed=1, positions=points, delta=0.1)
    with tempfile.TemporaryDirectory(prefix="gather3d-warm-") as out:
        engine = SimEngine(config, out_dir=Path(out), max_cycles_per_robot=3)
        engine.start()
        fast = compiled_pass_for(engine)
        reason = fast.drive() if fast is not None else "stopped"
        engine.stop(reason)
