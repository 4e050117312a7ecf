"""The ``async`` scheduler's run as one compiled pass: robots' loops, the world's requests and the log's records.

:class:`sim.schedulers.AsyncScheduler` drives a run through Python objects
(the robot loop's generator, :class:`world.core.WorldCore`, the event writer),
some 380 Python calls a robot cycle. This module runs the same run in one
function, :func:`run_pass`, that numba compiles
(:func:`sim.compiled_async.compiled_async_pass`): the robots' Look -> Compute
-> Move cycles on their own clocks, the world's Look, Move, move ends,
planned crashes and gathering judgement, and the log's records, on arrays.
It calls the very functions the interpreted engines call, compiled: the
world's arithmetic (:mod:`world.rules`), where the robots are
(:func:`gather3d.motion.positions_at`), the frame maps
(:mod:`gather3d.frames`) and the rule's kernel (:func:`gather3d.kernel.decide`);
the random draws come from the same generators (numba's ``Generator`` methods
draw what numpy's do, from the same state).

What it does not share is the bookkeeping around those functions: the order
in which :class:`world.model.WorldModel`, :class:`world.core.WorldCore`,
:func:`robot_agent.loop.robot_loop` and the scheduler act. That order is
written a second time here, and pinned to the interpreted engine's by
``tests/unit/test_async_pass.py``: both write the same event log, byte for
byte, over sizes, truncation policies, crash plans, time limits and runs past
gathering.

The pass returns to Python (:class:`sim.compiled_async.CompiledAsyncRun`) whenever it needs it:
its record buffer is full, a robot's clock needs more doubles from its
generator, every :data:`sim.engine.PROGRESS_EVERY` Looks (the progress
callback), and at the run's end. Python then writes the records with the
log's own writer (:meth:`gather3d.eventlog.EventLogWriter.append_records`),
refills, and calls it again; the state lives in arrays that both sides hold.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gather3d.frames import local_from_world_rows, world_from_local_vector
from gather3d.kernel import NOT_FINITE
from gather3d.kernel import decide as kernel_decide
from gather3d.motion import positions_at, same_bits, same_point
from world.rules import gathered_at, move_length, snap_index, stop_point, truncated_length

# ---------------------------------------------------------------- layout shared with the Python side

# Return codes of run_pass: the run's end, or what Python must do before calling again.
END_GATHERED = 1
END_NO_LIVE = 2
END_STOPPED = 3
END_TIME_LIMIT = 4
NEED_FLUSH = 10
NEED_DOUBLES = 11
NEED_PROGRESS = 12
ERROR_RULE = 20
ERROR_WORLD = 21
ERROR_GATHERED_CAP = 22

END_REASONS = {END_GATHERED: "gathered", END_NO_LIVE: "no_live_robot", END_STOPPED: "stopped",
               END_TIME_LIMIT: "time_limit"}  # fmt: skip

# Record rows (float64, RECORD_WIDTH columns); column 0 is the code, 1 is t_s.
REC_LOOK = 3
REC_LOOK_HERE = 14
REC_MOVE = 11
REC_MOVE_HERE = 15
REC_MOVE_END = 6
REC_CRASH = 7
REC_REJECTED = 8
REC_GATHERED = 9
RECORD_WIDTH = 21

# Integer state (iv) and float state (fv) slots.
I_EPOCH = 0
I_LIVE = 1
I_TRUNCATED = 2
I_LOOKS = 3
I_MOVES = 4
I_REFUSALS = 5
I_REJECTED = 6
I_ORDER = 7
I_NQ = 8
I_NARMED = 9
I_NPLAN = 10
I_NGATHERED = 11
I_NREC = 12
I_REFILL = 13
I_PROGRESS = 14
I_NNOTICE = 15
I_PROGRESS_EVERY = 16
I_MAX_LOOKS = 17
I_UNTIL_GATHERED = 18
I_TRUNCATION = 19
I_COCIRCLE = 20
I_SIZE = 21

F_CLOCK = 0
F_MODEL_NOW = 1
F_FIRST_GATHERED = 2
F_START = 3
F_LIMIT = 4
F_DELTA = 5
F_SPEED = 6
F_TOL = 7
F_REL_TOL = 8
F_MAX_MOVE = 9
F_SIZE = 10

LOOK = 1
MOVE = 2
MIN_DOUBLES = 2
"""A robot draws at most two waits between two returns to Python: it is refilled below this."""

# ---------------------------------------------------------------- the compiled part


def _next_due(moving: NDArray[np.bool_], t1: NDArray[np.float64], armed_t: NDArray[np.float64], n_armed: int) -> float:
    """The next move end or armed crash (inf: none), as ``WorldModel.next_due_s``."""
    due = math.inf
    for k in range(len(t1)):
        if moving[k] and t1[k] < due:
            due = t1[k]
    if n_armed > 0 and armed_t[0] < due:
        due = armed_t[0]
    return due


def _record(recs: NDArray[np.float64], iv: NDArray[np.int64], code: int, t_s: float) -> int:
    row = int(iv[I_NREC])
    iv[I_NREC] = row + 1
    recs[row, 0] = code
    recs[row, 1] = t_s
    return row


def _arm(armed_t: NDArray[np.float64], armed_r: NDArray[np.int64], iv: NDArray[np.int64], due: float, r: int) -> None:
    """A crash of robot ``r`` at ``due``, kept sorted by (due, robot) as ``WorldModel._arm``."""
    n = iv[I_NARMED]
    at = n
    while at > 0 and (armed_t[at - 1] > due or (armed_t[at - 1] == due and armed_r[at - 1] > r)):
        armed_t[at] = armed_t[at - 1]
        armed_r[at] = armed_r[at - 1]
        at -= 1
    armed_t[at] = due
    armed_r[at] = r
    iv[I_NARMED] = n + 1


def _notice(notices: NDArray[np.float64], iv: NDArray[np.int64], r: int, msg: int, t_s: float) -> None:
    i = iv[I_NNOTICE]
    iv[I_NNOTICE] = i + 1
    notices[i, 0] = r
    notices[i, 1] = msg
    notices[i, 2] = t_s


def _judge(world: Any, crashes: Any, gathered: NDArray[np.float64], recs: NDArray[np.float64],
           iv: NDArray[np.int64], fv: NDArray[np.float64], t: float, ended: int) -> bool:  # fmt: skip
    """``WorldModel._judge``: False when the gathered points' room is full (the run cannot go on)."""
    pos = world[0]
    moving = world[4]
    alive = world[8]
    null_epoch = world[10]
    armed_t, armed_r, plan_at, plan_r = crashes
    if ended >= 0 and null_epoch[ended] != iv[I_EPOCH]:
        return True
    first = gathered_at(pos, alive, moving, null_epoch, iv[I_EPOCH], fv[F_TOL])
    if first < 0:
        return True
    x, y, z = pos[first, 0], pos[first, 1], pos[first, 2]
    for i in range(iv[I_NGATHERED]):
        if same_point(gathered[i, 0], gathered[i, 1], gathered[i, 2], x, y, z):
            return True
    g = iv[I_NGATHERED]
    if g == len(gathered):
        return False
    gathered[g, 0], gathered[g, 1], gathered[g, 2] = x, y, z
    iv[I_NGATHERED] = g + 1
    if math.isnan(fv[F_FIRST_GATHERED]):
        fv[F_FIRST_GATHERED] = t
        for i in range(iv[I_NPLAN]):
            _arm(armed_t, armed_r, iv, t + plan_at[i], plan_r[i])
        iv[I_NPLAN] = 0
    row = _record(recs, iv, REC_GATHERED, t - fv[F_START])
    recs[row, 2], recs[row, 3], recs[row, 4] = x, y, z
    return True


def _end_move(world: Any, recs: NDArray[np.float64], iv: NDArray[np.int64], fv: NDArray[np.float64],
              k: int, t: float) -> int:  # fmt: skip
    """``WorldModel._end_move`` and its ``move_end`` record; returns the move's message id."""
    pos, stop = world[0:2]
    moving, move_msg, move_null, move_look_epoch = world[4:8]
    cycles, null_epoch = world[9:11]
    logged = world[14]
    sx, sy, sz = pos[k, 0], pos[k, 1], pos[k, 2]
    x, y, z = stop[k, 0], stop[k, 1], stop[k, 2]
    null = move_null[k]
    snapped = False
    if not null and len(pos) > 1:
        best = snap_index(pos, x, y, z, moving, fv[F_TOL])
        if best >= 0:
            x, y, z = pos[best, 0], pos[best, 1], pos[best, 2]
            snapped = True
    pos[k, 0], pos[k, 1], pos[k, 2] = x, y, z
    stop[k, 0], stop[k, 1], stop[k, 2] = x, y, z
    moving[k] = False
    cycles[k] += 1
    null_epoch[k] = move_look_epoch[k] if null else -1
    if not same_point(x, y, z, sx, sy, sz):
        iv[I_EPOCH] += 1
    msg = int(move_msg[k])
    move_msg[k] = -1
    row = _record(recs, iv, REC_MOVE_END, t - fv[F_START])
    recs[row, 2] = k
    recs[row, 3] = msg
    recs[row, 4], recs[row, 5], recs[row, 6] = x, y, z
    recs[row, 7] = move_length(x - sx, y - sy, z - sz)
    recs[row, 8] = snapped
    recs[row, 9] = null
    logged[k, 0], logged[k, 1], logged[k, 2] = x, y, z
    return msg


def _crash(world: Any, recs: NDArray[np.float64], notices: NDArray[np.float64], iv: NDArray[np.int64],
           fv: NDArray[np.float64], r: int, t: float) -> None:  # fmt: skip
    """``WorldModel._crash`` (cause ``plan``) and its ``crash`` record; a mover's robot is told its move ended."""
    pos, stop, t0, t1, moving, move_msg = world[0:6]
    alive = world[8]
    logged = world[14]
    mid = moving[r]
    mm = -1
    if mid:
        mm = move_msg[r]
        here = positions_at(pos, stop, t0, t1, moving, t)[r]
        if not same_point(here[0], here[1], here[2], pos[r, 0], pos[r, 1], pos[r, 2]):
            iv[I_EPOCH] += 1
        pos[r, 0], pos[r, 1], pos[r, 2] = here[0], here[1], here[2]
        stop[r, 0], stop[r, 1], stop[r, 2] = here[0], here[1], here[2]
        moving[r] = False
        move_msg[r] = -1
    alive[r] = False
    iv[I_LIVE] -= 1
    row = _record(recs, iv, REC_CRASH, t - fv[F_START])
    recs[row, 2] = r
    recs[row, 3], recs[row, 4], recs[row, 5] = pos[r, 0], pos[r, 1], pos[r, 2]
    recs[row, 6] = mid
    recs[row, 7] = mm
    recs[row, 8] = t
    logged[r, 0], logged[r, 1], logged[r, 2] = pos[r, 0], pos[r, 1], pos[r, 2]
    if mm >= 0:
        _notice(notices, iv, r, mm, fv[F_CLOCK])


def _complete_due(world: Any, crashes: Any, gathered: NDArray[np.float64], recs: NDArray[np.float64],
                  notices: NDArray[np.float64], iv: NDArray[np.int64], fv: NDArray[np.float64],
                  t: float) -> bool:  # fmt: skip
    """``WorldModel.complete_due(t)`` with ``WorldCore._apply``: False when the run cannot go on."""
    moving = world[4]
    t1 = world[3]
    alive = world[8]
    armed_t, armed_r = crashes[0], crashes[1]
    while True:
        due = _next_due(moving, t1, armed_t, iv[I_NARMED])
        if due > t:
            break
        fv[F_MODEL_NOW] = max(fv[F_MODEL_NOW], due)
        ended = False  # move ends first, robots by id, the judgement after each; else the armed crash
        for k in range(len(t1)):
            if moving[k] and t1[k] == due:
                msg = _end_move(world, recs, iv, fv, k, due)
                _notice(notices, iv, k, msg, fv[F_CLOCK])
                if not _judge(world, crashes, gathered, recs, iv, fv, due, k):
                    return False
                ended = True
        if ended:
            continue
        r = armed_r[0]
        for i in range(1, iv[I_NARMED]):
            armed_t[i - 1] = armed_t[i]
            armed_r[i - 1] = armed_r[i]
        iv[I_NARMED] -= 1
        if alive[r]:
            _crash(world, recs, notices, iv, fv, r, due)
            if not _judge(world, crashes, gathered, recs, iv, fv, due, -1):
                return False
    fv[F_MODEL_NOW] = t
    return True


def _advance_to(world: Any, crashes: Any, gathered: NDArray[np.float64], recs: NDArray[np.float64],
                notices: NDArray[np.float64], iv: NDArray[np.int64], fv: NDArray[np.float64],
                t: float) -> bool:  # fmt: skip
    """``SimEngine.advance_to(t)``: every tick due by ``t`` at its own time; the move ends told are in
    ``notices`` (from row 0)."""
    moving = world[4]
    t1 = world[3]
    armed_t = crashes[0]
    iv[I_NNOTICE] = 0
    while True:
        due = _next_due(moving, t1, armed_t, iv[I_NARMED])
        if due > t:
            break
        fv[F_CLOCK] = max(fv[F_CLOCK], due)
        if not _complete_due(world, crashes, gathered, recs, notices, iv, fv, max(fv[F_CLOCK], fv[F_MODEL_NOW])):
            return False
    fv[F_CLOCK] = t
    return True


def _q_push(queue: NDArray[np.float64], iv: NDArray[np.int64], t: float, k: int) -> None:
    """The scheduler's heap of (due time, order, robot): robot ``k``'s next request is due at ``t``."""
    i = iv[I_NQ]
    iv[I_NQ] = i + 1
    order = iv[I_ORDER]
    iv[I_ORDER] = order + 1
    while i > 0:
        parent = (i - 1) // 2
        if queue[parent, 0] < t or (queue[parent, 0] == t and queue[parent, 1] < order):
            break
        queue[i, 0], queue[i, 1], queue[i, 2] = queue[parent, 0], queue[parent, 1], queue[parent, 2]
        i = parent
    queue[i, 0], queue[i, 1], queue[i, 2] = t, order, k


def _q_pop(queue: NDArray[np.float64], iv: NDArray[np.int64]) -> tuple[float, int]:
    t, k = queue[0, 0], int(queue[0, 2])
    n = iv[I_NQ] - 1
    iv[I_NQ] = n
    if n > 0:
        lt, lo, lk = queue[n, 0], queue[n, 1], queue[n, 2]
        i = 0
        while True:
            child = 2 * i + 1
            if child >= n:
                break
            if child + 1 < n and (
                queue[child + 1, 0] < queue[child, 0]
                or (queue[child + 1, 0] == queue[child, 0] and queue[child + 1, 1] < queue[child, 1])
            ):
                child += 1
            if lt < queue[child, 0] or (lt == queue[child, 0] and lo < queue[child, 1]):
                break
            queue[i, 0], queue[i, 1], queue[i, 2] = queue[child, 0], queue[child, 1], queue[child, 2]
            i = child
        queue[i, 0], queue[i, 1], queue[i, 2] = lt, lo, lk
    return t, k


def _draw(clocks: Any, iv: NDArray[np.int64], k: int, which: int) -> float:
    """``RobotClock``'s next wait of kind ``which`` (0 look->compute, 1 compute->move, 2 idle)."""
    doubles, used, filled, drift, spans = clocks
    u = doubles[k, used[k]]
    used[k] += 1
    if filled[k] - used[k] < MIN_DOUBLES:
        iv[I_REFILL] = 1
    lo, hi = spans[k, 2 * which], spans[k, 2 * which + 1]
    wait: float = drift[k] * (lo + (hi - lo) * u)
    return wait


def _ended(robots: Any, clocks: Any, queue: NDArray[np.float64], notices: NDArray[np.float64],
           iv: NDArray[np.int64]) -> None:  # fmt: skip
    """The scheduler's ``ended``: each robot waiting for a move end told is resumed (idle, then a Look)."""
    next_id, due_kind, due_msg = robots[1:4]
    waiting = robots[8]
    for i in range(iv[I_NNOTICE]):
        r = int(notices[i, 0])
        if waiting[r] == int(notices[i, 1]):
            waiting[r] = -1
            idle = 0.0 + _draw(clocks, iv, r, 2)
            next_id[r] += 1
            due_kind[r] = LOOK
            due_msg[r] = next_id[r]
            _q_push(queue, iv, notices[i, 2] + idle, r)
    iv[I_NNOTICE] = 0


def _reject(robots: Any, recs: NDArray[np.float64], iv: NDArray[np.int64], fv: NDArray[np.float64],
            k: int, now: float, request: int) -> None:  # fmt: skip
    """A crashed robot's request, refused ``crashed`` (logged ``rejected``): the robot stops cycling."""
    iv[I_REJECTED] += 1
    row = _record(recs, iv, REC_REJECTED, now - fv[F_START])
    recs[row, 2] = k
    recs[row, 3] = request
    iv[I_REFUSALS] += 1
    robots[9][k] = True


def _look(world: Any, robots: Any, clocks: Any, queue: NDArray[np.float64], recs: NDArray[np.float64],
          iv: NDArray[np.int64], fv: NDArray[np.float64], shuffle_rng: Any, k: int, t: float) -> int:  # fmt: skip
    """Robot ``k``'s Look at ``t`` (``WorldCore._look``, ``WorldModel.look``), then its Compute (``plan_move``):
    its Move is due after its two waits. Returns 0, or an error code."""
    pos, stop, t0, t1, moving = world[0:5]
    alive = world[8]
    open_msg, open_epoch, open_pos, logged = world[11:15]
    frames, next_id, due_kind, due_msg, due_look, plan, plan_case, plan_null = robots[0:8]
    now = max(fv[F_CLOCK], fv[F_MODEL_NOW])
    fv[F_MODEL_NOW] = now  # complete_due(now): nothing is due by now, the scheduler advanced to it
    if not alive[k]:
        _reject(robots, recs, iv, fv, k, now, LOOK)
        return 0
    msg = due_msg[k]
    positions = positions_at(pos, stop, t0, t1, moving, now)
    order = shuffle_rng.permutation(len(pos))
    px, py, pz = positions[k, 0], positions[k, 1], positions[k, 2]
    open_msg[k] = msg
    open_epoch[k] = iv[I_EPOCH]
    open_pos[k, 0], open_pos[k, 1], open_pos[k, 2] = px, py, pz
    here = same_bits(px, py, pz, logged[k, 0], logged[k, 1], logged[k, 2])
    row = _record(recs, iv, REC_LOOK_HERE if here else REC_LOOK, now - fv[F_START])
    recs[row, 2] = k
    recs[row, 3] = msg
    recs[row, 4], recs[row, 5], recs[row, 6] = px, py, pz
    recs[row, 7] = now
    iv[I_LOOKS] += 1
    if iv[I_LOOKS] % iv[I_PROGRESS_EVERY] == 0:
        iv[I_PROGRESS] = 1
    # The robot: the snapshot relative to itself, in its own frame, through the rule.
    rel = positions[order] - positions[k]
    me = -1
    for i in range(len(rel)):
        if rel[i, 0] == 0.0 and rel[i, 1] == 0.0 and rel[i, 2] == 0.0:
            me = i
            break
    if me < 0:  # the world serves the asker as exactly 0 (p - p): a snapshot without it is no Look of its
        return ERROR_WORLD
    c, s, a, b, unit = frames[k, 0], frames[k, 1], frames[k, 2], frames[k, 3], frames[k, 4]
    local = local_from_world_rows(rel, c, s, a, b, unit)
    flat: Any = local.reshape(-1)  # compiled, the kernel takes the array
    out = kernel_decide(flat, me, iv[I_COCIRCLE] == 1, fv[F_REL_TOL])
    case, null = out[0], out[4]
    if case == NOT_FINITE or not (math.isfinite(out[1]) and math.isfinite(out[2]) and math.isfinite(out[3])):
        return ERROR_RULE
    if not math.isfinite(out[5]):
        return ERROR_RULE
    if null:
        dx, dy, dz = 0.0, 0.0, 0.0
    else:
        dx, dy, dz = world_from_local_vector(out[1], out[2], out[3], c, s, a, b, unit)
    plan[k, 0], plan[k, 1], plan[k, 2] = dx, dy, dz
    plan_case[k] = case
    plan_null[k] = null
    delay = 0.0 + _draw(clocks, iv, k, 0)
    delay += _draw(clocks, iv, k, 1)
    next_id[k] += 1
    due_kind[k] = MOVE
    due_look[k] = msg
    due_msg[k] = next_id[k]
    _q_push(queue, iv, t + delay, k)
    return 0


def _move(world: Any, crashes: Any, gathered: NDArray[np.float64], robots: Any, clocks: Any,
          queue: NDArray[np.float64], recs: NDArray[np.float64], notices: NDArray[np.float64],
          iv: NDArray[np.int64], fv: NDArray[np.float64], trunc_rng: Any, k: int, t: float) -> int:  # fmt: skip
    """Robot ``k``'s Move at ``t`` (``WorldCore._move``, ``WorldModel.begin_move``, a null move's end), then
    the robot's next step. Returns 0, or an error code."""
    stop, t0, t1, moving, move_msg, move_null, move_look_epoch, alive = world[1:9]
    open_msg, open_epoch, open_pos, logged = world[11:15]
    next_id, due_kind, due_msg, due_look, plan, plan_case, plan_null, waiting = robots[1:9]
    now = max(fv[F_CLOCK], fv[F_MODEL_NOW])
    fv[F_MODEL_NOW] = now
    if not alive[k]:
        _reject(robots, recs, iv, fv, k, now, MOVE)
        return 0
    msg, look_msg = due_msg[k], due_look[k]
    if open_msg[k] != look_msg:
        return ERROR_WORLD  # a stale Look: the interpreted engine raises on it too
    dx, dy, dz = plan[k, 0], plan[k, 1], plan[k, 2]
    sx, sy, sz = open_pos[k, 0], open_pos[k, 1], open_pos[k, 2]
    full = move_length(dx, dy, dz)
    null = dx == 0.0 and dy == 0.0 and dz == 0.0
    tx, ty, tz = sx + dx, sy + dy, sz + dz
    if not (math.isfinite(full) and math.isfinite(tx) and math.isfinite(ty) and math.isfinite(tz)):
        return ERROR_WORLD
    if full > fv[F_MAX_MOVE]:
        return ERROR_WORLD
    actual = truncated_length(full, fv[F_DELTA], iv[I_TRUNCATION], trunc_rng)
    truncated = actual < full
    ex, ey, ez = stop_point(sx, sy, sz, dx, dy, dz, full, actual, null)
    t_end = now + actual / fv[F_SPEED]
    open_msg[k] = -1
    stop[k, 0], stop[k, 1], stop[k, 2] = ex, ey, ez
    t0[k] = now
    t1[k] = t_end
    moving[k] = True
    move_msg[k] = msg
    move_null[k] = null
    move_look_epoch[k] = open_epoch[k]
    if not same_point(ex, ey, ez, sx, sy, sz):
        iv[I_EPOCH] += 1
    if truncated:
        iv[I_TRUNCATED] += 1
    here = same_bits(sx, sy, sz, logged[k, 0], logged[k, 1], logged[k, 2])
    row = _record(recs, iv, REC_MOVE_HERE if here else REC_MOVE, now - fv[F_START])
    recs[row, 2] = k
    recs[row, 3] = msg
    recs[row, 4] = look_msg
    recs[row, 5] = plan_case[k]
    recs[row, 6] = null
    recs[row, 7], recs[row, 8], recs[row, 9] = sx, sy, sz
    recs[row, 10], recs[row, 11], recs[row, 12] = tx, ty, tz
    recs[row, 13], recs[row, 14], recs[row, 15] = ex, ey, ez
    recs[row, 16] = full
    recs[row, 17] = actual
    recs[row, 18] = truncated
    recs[row, 19] = now
    recs[row, 20] = t_end
    iv[I_NNOTICE] = 0
    if not _complete_due(world, crashes, gathered, recs, notices, iv, fv, now):  # a null move ends at once
        return ERROR_GATHERED_CAP
    iv[I_MOVES] += 1
    if plan_null[k]:
        idle = 0.0 + _draw(clocks, iv, k, 2)
        next_id[k] += 1
        due_kind[k] = LOOK
        due_msg[k] = next_id[k]
        _q_push(queue, iv, t + idle, k)
    else:
        waiting[k] = msg
    _ended(robots, clocks, queue, notices, iv)
    return 0


def run_pass(world: Any, crashes: Any, gathered: NDArray[np.float64], robots: Any, clocks: Any,
             queue: NDArray[np.float64], recs: NDArray[np.float64], notices: NDArray[np.float64],
             iv: NDArray[np.int64], fv: NDArray[np.float64], shuffle_rng: Any, trunc_rng: Any) -> int:  # fmt: skip
    """The async scheduler's loop (``AsyncScheduler.drive``) from where the state stands, until the run
    ends (an ``END_*`` code) or Python must act (``NEED_*``) or something failed (``ERROR_*``)."""
    n = len(world[0])
    moving = world[4]
    t1 = world[3]
    alive = world[8]
    armed_t = crashes[0]
    due_kind = robots[2]
    room = 4 * n + 16  # the most records one step writes: every robot's move end and a judgement, a crash
    while True:
        if iv[I_REFILL] != 0:
            return NEED_DOUBLES
        if iv[I_NREC] + room > len(recs):
            return NEED_FLUSH
        if iv[I_PROGRESS] != 0:
            iv[I_PROGRESS] = 0
            return NEED_PROGRESS
        pending = iv[I_NARMED] + iv[I_NPLAN]
        settled = iv[I_UNTIL_GATHERED] == 1 and pending == 0 and iv[I_NGATHERED] > 0
        if settled and gathered_at(world[0], alive, moving, world[10], iv[I_EPOCH], fv[F_TOL]) >= 0:
            return END_GATHERED
        if iv[I_LIVE] == 0 and pending == 0:
            return END_NO_LIVE
        if iv[I_LOOKS] >= iv[I_MAX_LOOKS]:
            return END_STOPPED
        world_due = _next_due(moving, t1, armed_t, iv[I_NARMED])
        t_next = queue[0, 0] if iv[I_NQ] > 0 else math.inf
        world_first = world_due < math.inf and world_due <= t_next  # move ends before Looks at one instant
        if not world_first and iv[I_NQ] == 0:
            return END_STOPPED
        t = world_due if world_first else t_next
        if t > fv[F_LIMIT]:
            if not _advance_to(world, crashes, gathered, recs, notices, iv, fv, fv[F_LIMIT]):
                return ERROR_GATHERED_CAP
            return END_TIME_LIMIT
        k = -1
        if not world_first:
            t, k = _q_pop(queue, iv)
        if not _advance_to(world, crashes, gathered, recs, notices, iv, fv, t):
            return ERROR_GATHERED_CAP
        _ended(robots, clocks, queue, notices, iv)
        if k < 0:  # the world's own step: nobody's request was due first
            continue
        kind = due_kind[k]
        due_kind[k] = 0
        if kind == LOOK:
            err = _look(world, robots, clocks, queue, recs, iv, fv, shuffle_rng, k, t)
        else:
            err = _move(world, crashes, gathered, robots, clocks, queue, recs, notices, iv, fv, trunc_rng, k, t)
        if err != 0:
            return err


PASS_FUNCTIONS = (
    "_next_due",
    "_record",
    "_arm",
    "_notice",
    "_judge",
    "_end_move",
    "_crash",
    "_complete_due",
    "_advance_to",
    "_q_push",
    "_q_pop",
    "_draw",
    "_ended",
    "_reject",
    "_look",
    "_move",
    "run_pass",
)
"""Every function of the pass, as :func:`sim.compiled_async.compiled_async_pass` compiles them."""
