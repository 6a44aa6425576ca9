"""numba-compiled versions of the world's scalar functions, for the world process and the
reference run. They are compiled from the same source the tests check in plain Python.

This is the one module that imports numba (the reference run takes `jit` from here), so it is
where numba's on-disk cache is placed: `NUMBA_CACHE_DIR` if the user set it, else
`$XDG_CACHE_HOME/formation-lab` (default `~/.cache/formation-lab`), which is writable also when
the package sits in a read-only site-packages. `compiling_notice` tells the user when the
kernels are not cached yet: compiling them takes about half a minute, once. It also holds what
threads running one kernel together meet and share slices with (`meet`, `next_slice`: atomics
numba lacks, written as intrinsics).
"""

from __future__ import annotations

import contextlib
import functools
import gc
import hashlib
import math
import os
import sys
from collections.abc import Callable, Iterable, Iterator
from functools import partial
from pathlib import Path
from typing import Any, TypeVar


def cache_dir() -> Path:
    """Where numba caches the compiled kernels."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "formation-lab"


if not os.environ.get("NUMBA_CACHE_DIR"):
    os.environ["NUMBA_CACHE_DIR"] = str(cache_dir())    # read by numba when it is imported

# numba's import builds some 50,000 objects, and Python's collector walked them all once on the
# way (25 ms): off for the import
_collecting = gc.isenabled()
gc.disable()
import numba  # noqa: E402
if _collecting:
    gc.enable()

if not numba.config.CACHE_DIR:       # numba was imported before this module
    numba.config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]

import numpy as np  # noqa: E402

from protocol.rules import control_point as rules_control_point  # noqa: E402
from model import contacts, kinematics, neighbours, sensing  # noqa: E402

F = TypeVar("F", bound=Callable[..., Any])


def jit(function: F, nogil: bool = False) -> F:
    """numba.njit(cache=True): compiled on first call, then loaded from `cache_dir()`.
    `nogil`: the call lets other Python threads run meanwhile."""
    return numba.njit(cache=True, nogil=nogil)(function)  # type: ignore[no-any-return]


control_point = jit(rules_control_point.control_point)
saturate = jit(kinematics.saturate)
integrate = jit(kinematics.integrate)
nearest_obstacle = jit(sensing.nearest_obstacle)
to_robot_frame = jit(sensing.to_robot_frame)
beam_hits = jit(sensing.beam_hits)
grid_shape = jit(neighbours.grid_shape)
contact_grid_shape = jit(neighbours.contact_grid_shape)
build_grid = jit(neighbours.build_grid)
nearest_robot = jit(neighbours.nearest_robot)
touching_pairs = jit(neighbours.touching_pairs)
touches_circle = jit(contacts.touches_circle)
touches_polygon = jit(contacts.touches_polygon)

COMPILING_MESSAGE = "compiling the simulation kernels (first run only, ~30 s)..."


class compiling_notice:
    """A context around the first call of a set of kernels: if they are not in the cache yet
    (no mark for this version of their sources), it prints `COMPILING_MESSAGE` to stderr,
    and marks them cached once the block has run.

        with compiling_notice(sources):
            kernel(...)
    """

    def __init__(self, sources: Iterable[str | Path]) -> None:
        digest = hashlib.sha256(f"{numba.__version__} {sys.version}".encode())
        for source in sources:       # where they are, too: numba caches per source path
            digest.update(str(Path(source).resolve()).encode())
            digest.update(Path(source).read_bytes())
        self.mark = cache_dir() / f"kernels-{digest.hexdigest()[:16]}.cached"
        self.compiling = False

    def __enter__(self) -> "compiling_notice":
        self.compiling = not self.mark.exists()
        if self.compiling:
            print(COMPILING_MESSAGE, file=sys.stderr, flush=True)
        return self

    def __exit__(self, kind: object, error: object, trace: object) -> None:
        if self.compiling and kind is None:
            remember_cached(self.mark)


@contextlib.contextmanager
def loading_kernels() -> Iterator[None]:
    """Around a process's first calls of compiled kernels. numba's first call sets up its CPU
    target and loads (or compiles) the kernels, some 60,000 objects that live as long as the
    process, and Python's collector walked the whole heap during it (a full collection of
    60-100 ms, and again at the process's exit). It is off meanwhile, and what the process
    holds afterwards is frozen: never walked again (a cycle already garbage then stays, once)."""
    collecting = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if collecting:
            gc.freeze()
            gc.enable()


def remember_cached(mark: Path) -> None:
    """Leave `mark` (a `compiling_notice`'s) once the kernels it stands for have run."""
    if mark.exists():
        return
    try:
        mark.parent.mkdir(parents=True, exist_ok=True)
        mark.touch()
    except OSError:          # a read-only cache: numba cannot keep the kernels either
        pass


@functools.cache
def contact_kernels_mark() -> Path:
    """The mark left once the contact kernels (`contact_onsets`, what the metrics count
    collisions with) have been compiled in this cache: a process can then load them ahead of
    need, knowing it will not compile them."""
    return compiling_notice((Path(__file__), *_LEAF_SOURCES)).mark


_RING_SLACK = neighbours.RING_SLACK


@jit
def _grown(rows, used):
    """rows [M,3], twice as long if all M are used."""
    if used < rows.shape[0]:
        return rows
    more = np.empty((2 * rows.shape[0], 3), dtype=np.int64)
    more[:used] = rows[:used]
    return more

_LEAF_SOURCES = tuple(Path(module.__file__)
                      for module in (kinematics, sensing, neighbours, contacts,
                                     rules_control_point))
"""The sources of the leaves the kernels below call. numba keys a cached function on its own
file only, so the kernels close over a fingerprint of these: editing a leaf recompiles them."""


def _fingerprint() -> int:
    digest = hashlib.sha256()
    for source in _LEAF_SOURCES:
        digest.update(source.read_bytes())
    return int.from_bytes(digest.digest()[:7], "little") | 1    # never 0


def _build_sensing(fingerprint: int):
    @partial(jit, nogil=True)
    def control_points(pose, d, alpha, first, end):
        """The control points of robots first..end-1 into their rows of `alpha` [N,2]."""
        if fingerprint == 0:     # never true: puts the fingerprint into the cache key
            return
        for i in range(first, end):
            ax, ay, _, _ = control_point(pose[i, 0], pose[i, 1], pose[i, 2], d)
            alpha[i, 0] = ax
            alpha[i, 1] = ay

    @partial(jit, nogil=True)
    def robot_grid(alpha, robot_sigma):
        """The grid of every robot's control point `alpha` [N,2] that `sense_robots` searches
        the other robots on: (finite, x, y, x0, y0, cell, nx, ny, start, order, cell_x,
        cell_y), `finite` false if a point is not (a diverged run: then no grid is searched).
        Built once a step however many slices of the fleet search it."""
        if fingerprint == 0:
            raise AssertionError("never: puts the fingerprint into the cache key")
        n = alpha.shape[0]
        finite = True
        for i in range(n):
            finite = finite and math.isfinite(alpha[i, 0]) and math.isfinite(alpha[i, 1])
        x = alpha[:, 0].copy()
        y = alpha[:, 1].copy()
        x0, y0, cell, nx, ny = grid_shape(x, y, n, robot_sigma)
        start, order, cell_x, cell_y = build_grid(x, y, n, x0, y0, cell, nx, ny)
        return finite, x, y, x0, y0, cell, nx, ny, start, order, cell_x, cell_y

    @partial(jit, nogil=True)
    def sense_robots(pose, robot_sigma, field, alpha, out, grid, first, end):
        """Ideal sensing (robot frame) of robots first..end-1 into their rows of `out`, every
        robot's control point being in `alpha` already and `grid` its `robot_grid`:
        `sense_all` for a slice of the fleet. Slices read only `pose`, `alpha` and `grid` and
        write their own rows, so threads can sense theirs at once."""
        if fingerprint == 0:
            return
        cx, cy, cr, cs, vx, vy, ps, pc, psig = field
        offset_robot, inside, sigma, valid, clearance = out
        finite, x, y, x0, y0, cell, nx, ny, start, order, cell_x, cell_y = grid
        n = pose.shape[0]
        if not finite:           # a diverged run: the plain loop, which any value goes through
            _BRUTE_FORCE(pose, robot_sigma, field, alpha, out, first, end)
            return
        no_c, no_v, no_p, no_s = cx[:0], vx[:0], ps[:0], psig[:0]
        for i in range(first, end):
            # the candidates in nearest_obstacle's order (circles, robots, polygons), each
            # kind's best kept only if strictly better than the ones before it
            bx, by, bins, bsig, _, best = nearest_obstacle(i, x, y, 0, robot_sigma, cx, cy, cr,
                                                           cs, no_v, no_v, no_p, no_p, no_s)
            px, py, pins, psg, _, pbest = nearest_obstacle(i, x, y, 0, robot_sigma, no_c, no_c,
                                                           no_c, no_c, vx, vy, ps, pc, psig)
            j, rbest = nearest_robot(i, x, y, n, robot_sigma, min(best, pbest), x0, y0, cell,
                                     nx, ny, start, order, cell_x, cell_y)
            if j >= 0 and rbest < best:
                # -(a - b), not b - a: the same zero's sign as nearest_obstacle
                best, bx, by, bins, bsig = (rbest, -(x[i] - x[j]), -(y[i] - y[j]), False,
                                            robot_sigma)
            if pbest < best:
                best, bx, by, bins, bsig = pbest, px, py, pins, psg
            rx, ry = to_robot_frame(bx, by, math.cos(pose[i, 2]), math.sin(pose[i, 2]))
            offset_robot[i, 0] = rx
            offset_robot[i, 1] = ry
            inside[i] = bins
            sigma[i] = bsig
            valid[i] = best < math.inf
            clearance[i] = best

    @partial(jit, nogil=True)
    def sense_all(pose, d, robot_sigma, field, alpha, out):
        """Control points `alpha` and ideal sensing (robot frame) of every robot into `out`
        (offset_robot, inside, sigma, valid, clearance), the obstacles being `field`
        (`ObstacleField.arrays()`): exactly `sensing.nearest_obstacle` for each robot
        (`sense_all_brute_force`), with the other robots searched on a grid (O(N) a step
        instead of O(N^2))."""
        if fingerprint == 0:
            return
        n = pose.shape[0]
        _CONTROL_POINTS(pose, d, alpha, 0, n)
        _SENSE_ROBOTS(pose, robot_sigma, field, alpha, out, _ROBOT_GRID(alpha, robot_sigma), 0,
                      n)

    @partial(jit, nogil=True)
    def sense_all_brute_force(pose, d, robot_sigma, field, alpha, out):
        """`sense_all` looking at every pair (the reference the grid search is tested on)."""
        if fingerprint == 0:
            return
        n = pose.shape[0]
        _CONTROL_POINTS(pose, d, alpha, 0, n)
        _BRUTE_FORCE(pose, robot_sigma, field, alpha, out, 0, n)

    return control_points, robot_grid, sense_robots, sense_all, sense_all_brute_force


def _build_brute_force(fingerprint: int):
    @partial(jit, nogil=True)
    def brute_force(pose, robot_sigma, field, alpha, out, first, end):
        """`sensing.nearest_obstacle` of robots first..end-1 at their control points `alpha`
        (every robot's), into their rows of `out`: `sense_robots` looking at every pair."""
        if fingerprint == 0:
            return
        cx, cy, cr, cs, vx, vy, ps, pc, psig = field
        offset_robot, inside, sigma, valid, clearance = out
        n = pose.shape[0]
        for i in range(first, end):
            ox, oy, ins, sig, ok, clear = nearest_obstacle(i, alpha[:, 0], alpha[:, 1], n,
                                                           robot_sigma, cx, cy, cr, cs, vx, vy,
                                                           ps, pc, psig)
            rx, ry = to_robot_frame(ox, oy, math.cos(pose[i, 2]), math.sin(pose[i, 2]))
            offset_robot[i, 0] = rx
            offset_robot[i, 1] = ry
            inside[i] = ins
            sigma[i] = sig
            valid[i] = ok
            clearance[i] = clear

    return brute_force


def _build_contact_onsets(fingerprint: int):
    # nogil: measured while the trajectory is written (`write_run`)
    @partial(jit, nogil=True)
    def contact_onsets(pose, robot_radius, cx, cy, cr, vx, vy, ps, pc, continues, clearance,
                       apart):
        """pose [T,N,>=2] (body centres in columns 0, 1) -> the contact events [E,3] (step k,
        robot i, what it touched: robot j > i, or N + circle c, or N + C + polygon p), each a
        pair going from apart at step k-1 to touching at step k (a robot-robot contact once
        per pair); every contact at step 0 is one, unless `continues` (then row 0 is only the
        step before: the events of a trajectory cut into pieces that overlap by one row are
        the pieces' events). In step order, within a step robot pairs first.

        `clearance` [T,N] (or no rows: every robot looked at), with `apart`: a robot whose
        clearance at a step is above `apart` touches nothing then (`engine.metrics
        .contact_free_clearance`), so only the others are put on the step's grid and checked
        against the obstacles: the same events, and a calm step costs a pass over N numbers."""
        if fingerprint == 0:
            return np.empty((0, 3), dtype=np.int64)
        steps = pose.shape[0]
        n = pose.shape[1]
        hinted = clearance.shape[0] > 0
        circles = cx.shape[0]
        polygons = ps.shape[0]
        reach = 2.0 * robot_radius
        before = np.empty(0, dtype=np.int64)
        touching = np.zeros((n, circles + polygons), dtype=np.bool_)
        events = np.empty((16, 3), dtype=np.int64)
        count = 0
        near = np.arange(n)             # the robots that may touch something at this step
        near_before = np.empty(0, dtype=np.int64)
        for k in range(steps):
            m = n
            if hinted:
                for i in near_before:  # near at the step before, not now: touches nothing
                    if clearance[k, i] > apart:
                        touching[i, :] = False
                m = 0
                for i in range(n):
                    if not clearance[k, i] > apart:     # a NaN clearance is looked at
                        near[m] = i
                        m += 1
            x = np.empty(m)
            y = np.empty(m)
            for a in range(m):
                x[a] = pose[k, near[a], 0]
                y[a] = pose[k, near[a], 1]
            now = np.empty(0, dtype=np.int64)
            if m > 1:
                x0, y0, cell, nx, ny = contact_grid_shape(x, y, m, reach * (1.0 + _RING_SLACK))
                start, order, cell_x, cell_y = build_grid(x, y, m, x0, y0, cell, nx, ny)
                now = touching_pairs(x, y, m, reach, nx, ny, start, order, cell_x, cell_y)
                if m < n:      # codes among the near robots -> among all (the same order)
                    for e in range(now.shape[0]):
                        now[e] = near[now[e] // m] * n + near[now[e] % m]
            counted = k > 0 or not continues
            if counted:
                old = 0
                for code in now:           # both sorted: the pairs not touching before
                    while old < before.shape[0] and before[old] < code:
                        old += 1
                    if old == before.shape[0] or before[old] != code:
                        events = _grown(events, count)
                        events[count, 0] = k
                        events[count, 1] = code // n
                        events[count, 2] = code % n
                        count += 1
            before = now
            for a in range(m):
                i = near[a]
                for c in range(circles):
                    hit = touches_circle(x[a], y[a], robot_radius, cx[c], cy[c], cr[c])
                    if hit and counted and not touching[i, c]:
                        events = _grown(events, count)
                        events[count, 0] = k
                        events[count, 1] = i
                        events[count, 2] = n + c
                        count += 1
                    touching[i, c] = hit
                for p in range(polygons):
                    hit = touches_polygon(x[a], y[a], robot_radius, vx, vy, ps[p], pc[p])
                    if hit and counted and not touching[i, circles + p]:
                        events = _grown(events, count)
                        events[count, 0] = k
                        events[count, 1] = i
                        events[count, 2] = n + circles + p
                        count += 1
                    touching[i, circles + p] = hit
            if hinted:
                near_before = near[:m].copy()
        return events[:count]

    return contact_onsets


def _build_motion(fingerprint: int):
    @partial(jit, nogil=True)
    def move_robots(pose, commands, v_max, omega_max, dt, applied, first, end):
        """`move_all` for robots first..end-1 (their rows only: threads can move theirs at
        once)."""
        if fingerprint == 0:
            return
        for i in range(first, end):
            v, w = saturate(commands[i, 0], commands[i, 1], v_max, omega_max)
            applied[i, 0] = v
            applied[i, 1] = w
            x, y, theta = integrate(pose[i, 0], pose[i, 1], pose[i, 2], v, w, dt)
            pose[i, 0] = x
            pose[i, 1] = y
            pose[i, 2] = theta

    @partial(jit, nogil=True)
    def move_all(pose, commands, v_max, omega_max, dt, applied):
        """Every robot's command [N,2] saturated into `applied` [N,2] and its pose [N,3]
        integrated over dt in place: `saturate` then `integrate` for each robot, as the
        world did one call at a time."""
        if fingerprint == 0:
            return
        _MOVE_ROBOTS(pose, commands, v_max, omega_max, dt, applied, 0, pose.shape[0])

    return move_robots, move_all


# the kernels call each other through these module globals: a compiled function held in a
# closure cell would change the cache key in every process. Every kernel that Python calls
# releases the GIL (`nogil`): `fleet sim` runs slices of the fleet on several threads.
_BRUTE_FORCE = sense_robots_brute_force = _build_brute_force(_fingerprint())
control_points, robot_grid, sense_robots, sense_all, sense_all_brute_force = \
    _build_sensing(_fingerprint())
_CONTROL_POINTS, _ROBOT_GRID, _SENSE_ROBOTS = control_points, robot_grid, sense_robots
contact_onsets = _build_contact_onsets(_fingerprint())
move_robots, move_all = _build_motion(_fingerprint())
_MOVE_ROBOTS = move_robots


# Threads that meet inside compiled code. A kernel run by several Python threads at once (each
# its own call, the GIL released) hands out slices of the robots and waits for the others at the
# end of each step without returning to Python: a step of Python, a pool hand-off and two
# meetings per step cost the sliced step 7-19 % more CPU than the one-thread kernel. numba has
# no atomics for the CPU, so these emit LLVM's own (an intrinsic is inlined code, which numba
# caches with the kernel that calls it, where a ctypes function's address would not be).
MEET_COUNT, MEET_ROUND, MEET_ABORT, MEET_THREADS, MEET_SLICE, MEET_TICKETS = range(6)
"""The fields of a meeting's state (`meeting_state`): how many threads have arrived, the
meetings held, set nonzero to have every waiting thread give up, how many threads meet, robots
a slice, then the ticket counters: `MEET_TICKET_SETS` sets of one counter per thread."""

MEET_TICKET_SETS = 3
"""Sets of ticket counters a meeting holds (`next_slice`'s `ticket`): a set is in use from one
meeting to the next, and reset by the meeting that ends its use."""

_SPINS_BEFORE_YIELD = 200
"""Spins of a waiting thread before it gives the core back at each further one (sched_yield):
on a machine with other work the thread it waits for may need that core."""


def meeting_state(threads: int, slice_robots: int) -> np.ndarray:
    """A fresh meeting for `threads` threads handing out slices of `slice_robots` robots."""
    state = np.zeros(MEET_TICKETS + MEET_TICKET_SETS * threads, dtype=np.int64)
    state[MEET_THREADS], state[MEET_SLICE] = threads, slice_robots
    return state


def _element_pointer(context: Any, builder: Any, array_type: Any, array: Any,
                     index: Any) -> Any:
    made = context.make_array(array_type)(context, builder, array)
    return numba.core.cgutils.get_item_pointer(context, builder, array_type, made, [index])


def _int64_array(array_type: Any) -> bool:
    return isinstance(array_type, numba.types.Array) and array_type.dtype == numba.types.int64


@numba.extending.intrinsic
def _fetch_add(typing_context, array, index, value):
    """array[index] += value atomically (sequentially consistent); the value before."""
    if not _int64_array(array):
        return None

    def generate(context, builder, signature, args):
        pointer = _element_pointer(context, builder, signature.args[0], args[0], args[1])
        return builder.atomic_rmw("add", pointer, args[2], "seq_cst")
    return numba.types.int64(array, numba.types.intp, numba.types.int64), generate


@numba.extending.intrinsic
def _load_acquire(typing_context, array, index):
    """array[index], read so that what its writer wrote before it is seen too."""
    if not _int64_array(array):
        return None

    def generate(context, builder, signature, args):
        pointer = _element_pointer(context, builder, signature.args[0], args[0], args[1])
        return builder.load_atomic(pointer, "acquire", 8)
    return numba.types.int64(array, numba.types.intp), generate


@numba.extending.intrinsic
def _store_release(typing_context, array, index, value):
    """array[index] = value, seen only after everything this thread wrote before it."""
    if not _int64_array(array):
        return None

    def generate(context, builder, signature, args):
        pointer = _element_pointer(context, builder, signature.args[0], args[0], args[1])
        builder.store_atomic(args[2], pointer, "release", 8)
        return context.get_dummy_value()
    return numba.types.void(array, numba.types.intp, numba.types.int64), generate


@numba.extending.intrinsic
def _yield_core(typing_context):
    """sched_yield(2), by its symbol (resolved when the cached kernel is loaded)."""
    def generate(context, builder, signature, args):
        from llvmlite import ir
        function = numba.core.cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(ir.IntType(32), []), "sched_yield")
        return builder.call(function, [])
    return numba.types.int32(), generate


@partial(jit, nogil=True)
def meet(state, ticket_to_reset):
    """Wait until every thread of the meeting has arrived; False if it was aborted meanwhile.
    The last to arrive resets ticket set `ticket_to_reset` (one nobody takes from until the
    next meeting) before it lets the others go: what each wrote before the meeting is then
    seen by all."""
    held = _load_acquire(state, MEET_ROUND)
    threads = state[MEET_THREADS]
    if _fetch_add(state, MEET_COUNT, 1) == threads - 1:
        counters = MEET_TICKETS + ticket_to_reset * threads
        state[counters:counters + threads] = 0
        state[MEET_COUNT] = 0
        _store_release(state, MEET_ROUND, held + 1)
        return True
    spins = 0
    while _load_acquire(state, MEET_ROUND) == held:
        if _load_acquire(state, MEET_ABORT) != 0:
            return False
        spins += 1
        if spins > _SPINS_BEFORE_YIELD:
            _yield_core()
    return True


@partial(jit, nogil=True)
def next_slice(state, ticket, robots, thread):
    """The next slice (first, end) of the robots not yet taken in ticket set `ticket`, or
    (robots, robots) once all are. Each thread has a home share of the robots (thread t of T:
    the t-th of T contiguous shares), which it takes first, a slice at a time, then what is
    left of the others' (a thread the machine paused is not waited for): step after step the
    same thread mostly takes the same robots, whose rows stay in its core's cache."""
    threads, size = state[MEET_THREADS], state[MEET_SLICE]
    for turn in range(threads):
        owner = (thread + turn) % threads
        start, stop = robots * owner // threads, robots * (owner + 1) // threads
        counter = MEET_TICKETS + ticket * threads + owner
        if _load_acquire(state, counter) * size >= stop - start:
            continue                    # taken already: not one more add to its counter
        first = start + _fetch_add(state, counter, 1) * size
        if first < stop:
            return first, min(first + size, stop)
    return robots, robots
