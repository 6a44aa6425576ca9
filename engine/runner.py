"""In-process reference run: the whole fleet stepped with the same pure functions.

This is the oracle for the distributed runtime and the engine for fast sweeps. One step k at
t_k = k dt follows the lockstep protocol of the fleet:

1. world: control points alpha_k from the poses, sensing (robot frame) for every robot;
2. agents: each computes alpha_v = alpha - z, reads its neighbours' alpha_v (step k) and
   alpha_dot (step k-1 when `delayed`; exchange rounds until settled when `exact`), runs the
   law and maps alpha_dot to (v, omega);
3. world: takes each robot's delivered command (the loss policy's for a lost one), saturates
   it, records it as applied and integrates every unicycle exactly over dt.

The per-robot functions (`model.law`, `compiled.sensing.nearest_obstacle`,
`compiled.kinematics`) are compiled here with numba from the very source the robot and world
processes run as Python, so both evaluate the same IEEE operations in the same order. Arrays
recorded at step k describe the state before integration; a run of T steps records T rows.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import re
import time
import types
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from functools import cached_property
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from model import law
from model.reference import evaluate as reference_at
from faults.base import Link
from faults.schedule import DeliveryTracker, VelocityHistory
from faults.sensor import faulty_reading
from engine import kernel_records
from engine.kernel_records import (MOVE, ROUND, SENSE, SENSE_AND_MOVE, VIEW, CalmInputs,
                                   Carry, History, Measured, RunRows, Settings, SharedSteps,
                                   StepInputs, StepOutputs, Team)
from engine.metrics import RunningMetrics
from engine.threads import SlicedStep
from model.arrays import NeighbourTable, ScenarioArrays
from model.trajectory import Trajectory
from protocol.scenario.errors import ScenarioError
from protocol.scenario.spec import Scenario
from protocol.rules import control_point as rules_control_point
from protocol.rules import commands as rules_commands
from protocol.rules import exchange as rules_exchange
from protocol.rules.inputs import held_state
from protocol.rules.sizes import fault_schedule
from protocol.rules.membership import (LossPolicy, Membership, events_by_step, is_leaving,
                                       keeps_memory, unsent_links)
from model import compiled
from model import contacts, kinematics, neighbours, sensing

# Compiled once and cached on disk. numba keys a cached function on its own source file and
# bytecode only, so the kernels below, which call these leaves, also close over a fingerprint of
# the leaves' source: editing the law invalidates the cached kernels instead of running stale code.
_control_point = compiled.jit(law.control_point)
_reading_to_world = compiled.jit(law.reading_to_world)
_settled = compiled.jit(rules_exchange.settled)
_delivered = compiled.jit(rules_commands.delivered)

# Set in each law's own namespace of these kernels (`kernels_for`), never here.
_robot_command: Any = None
_AGENTS_STEP: Any = None
_STEP_VIEW: Any = None
_STEP_SENSE: Any = None
_STEP_MOVE: Any = None
_STEP_BODY: Any = None


_KERNEL_SOURCES = tuple(Path(module.__file__) for module in (law, sensing, kinematics, compiled,
                                                             neighbours, contacts,
                                                             rules_control_point,
                                                             rules_exchange, rules_commands,
                                                             kernel_records))
"""The source files the kernels are compiled from (this module's own aside)."""


def _leaf_fingerprint(robot_command: law.Law) -> int:
    """The leaves' sources and the law's (its file and name): a change to any recompiles."""
    digest = hashlib.sha256()
    for source in (*_KERNEL_SOURCES, _law_source(robot_command)):
        digest.update(source.read_bytes())
    digest.update(f"{robot_command.__module__}:{robot_command.__qualname__}".encode())
    return int.from_bytes(digest.digest()[:7], "little") | 1    # never 0


def _law_source(robot_command: law.Law) -> Path:
    return Path(inspect.getsourcefile(robot_command) or __file__)


def _build_agents_step(fingerprint: int):
    def agents_step(team, settings, seen, step, history, nbr_velocity, out, first, end):
        """The law of agents first..end-1 for one round. Neighbours' states are this step's
        positions and `nbr_velocity`; under faults, the held messages named by
        `step.src_state` (step per neighbour slot, -1: none) and `step.src_velocity` (the step
        of the state whose carried velocity to use, -1: zero) in `history`. Writes alpha_dot,
        cmd, new_tau and h."""
        if fingerprint == 0:   # never true: puts the fingerprint into the cache key
            return
        alpha, alpha_v = seen.alpha, seen.alpha_v
        nbr_index, nbr_weight, nbr_count = team.nbr_index, team.nbr_weight, team.nbr_count
        src_state, src_velocity = step.src_state, step.src_velocity
        tau_prev, m, m_dot = step.tau_prev, step.m, step.m_dot
        alpha_dot, cmd, tau, h = out.alpha_dot, out.cmd, out.new_tau, out.h
        faulty = settings.faulty
        width = nbr_index.shape[1]
        nbr_vx = np.empty(width)
        nbr_vy = np.empty(width)
        nbr_dx = np.empty(width)
        nbr_dy = np.empty(width)
        nbr_w = np.empty(width)
        gains = law.Gains(settings.gains[0], settings.gains[1], settings.gains[2],
                          settings.gains[3], settings.gains[4], settings.literal,
                          settings.release_paper)
        for i in range(first, end):
            if not step.live[i]:                 # a lost robot computes nothing
                alpha_dot[i, 0] = 0.0
                alpha_dot[i, 1] = 0.0
                cmd[i, 0] = 0.0
                cmd[i, 1] = 0.0
                tau[i] = tau_prev[i]
                h[i] = 0.0
                continue
            for j in range(nbr_count[i]):
                other = nbr_index[i, j]
                if not faulty:
                    nbr_vx[j] = alpha_v[other, 0]
                    nbr_vy[j] = alpha_v[other, 1]
                    nbr_dx[j] = nbr_velocity[other, 0]
                    nbr_dy[j] = nbr_velocity[other, 1]
                    nbr_w[j] = nbr_weight[i, j]
                elif src_state[i, j] < 0:       # nothing delivered from it yet: left out
                    nbr_vx[j] = 0.0
                    nbr_vy[j] = 0.0
                    nbr_dx[j] = 0.0
                    nbr_dy[j] = 0.0
                    nbr_w[j] = 0.0
                else:
                    nbr_vx[j] = history.alpha_v[src_state[i, j], other, 0]
                    nbr_vy[j] = history.alpha_v[src_state[i, j], other, 1]
                    if src_velocity[i, j] >= 0:
                        nbr_dx[j] = history.velocity[src_velocity[i, j], other, 0]
                        nbr_dy[j] = history.velocity[src_velocity[i, j], other, 1]
                    else:
                        nbr_dx[j] = 0.0
                        nbr_dy[j] = 0.0
                    nbr_w[j] = nbr_weight[i, j]
            out_i = _robot_command(
                law.Own(alpha[i, 0], alpha[i, 1], alpha_v[i, 0], alpha_v[i, 1], seen.cos_t[i],
                        seen.sin_t[i]),
                law.Neighbours(nbr_vx, nbr_vy, nbr_dx, nbr_dy, nbr_w, nbr_count[i]),
                law.Reference(team.is_leader[i], m[0], m[1], m_dot[0], m_dot[1]),
                law.Reading(seen.obstacle[i, 0], seen.obstacle[i, 1], seen.inside[i],
                            seen.sigma[i], seen.valid[i]),
                tau_prev[i], gains)
            alpha_dot[i, 0] = out_i[0]
            alpha_dot[i, 1] = out_i[1]
            cmd[i, 0] = out_i[2]
            cmd[i, 1] = out_i[3]
            tau[i] = out_i[4]
            h[i] = out_i[5]

    return agents_step


def _build_step_parts(fingerprint: int):
    def step_view(team, settings, step, out, seen, first, end):
        """The start of a step for robots first..end-1, which needs nothing of the others:
        the world's control points (`out.alpha`) and the recorded alpha_v; each agent's own
        control point, alpha_v and heading, from the pose it measures (`seen`)."""
        if fingerprint == 0:   # never true: puts the fingerprint into the cache key
            return
        pose, z, d = step.pose, team.z, settings.gains[3]
        compiled.control_points(pose, d, out.alpha, first, end)
        belief_pose = step.belief_pose
        for i in range(first, end):
            # recorded: the truth, from the world's control point (as the world records it)
            out.alpha_v[i, 0] = out.alpha[i, 0] - z[i, 0]
            out.alpha_v[i, 1] = out.alpha[i, 1] - z[i, 1]
            ax, ay, c, s = _control_point(belief_pose[i, 0], belief_pose[i, 1],
                                          belief_pose[i, 2], d)
            seen.alpha[i, 0] = ax
            seen.alpha[i, 1] = ay
            seen.alpha_v[i, 0] = ax - z[i, 0]
            seen.alpha_v[i, 1] = ay - z[i, 1]
            seen.cos_t[i] = c
            seen.sin_t[i] = s

    def step_sense(team, field, settings, step, history, out, seen, sensed, grid, first, end):
        """Robots first..end-1's sensing (robot frame, into `sensed` and `seen`), every
        robot's control point being in `out.alpha` (`step_view`) and `grid` their
        `compiled.robot_grid`; their readings in the world frame, and their law's first round,
        which reads the neighbours' `seen`."""
        if fingerprint == 0:
            return
        into = (sensed, seen.inside, seen.sigma, seen.valid, out.clearance)
        if settings.brute_force:
            compiled.sense_robots_brute_force(step.pose, settings.robot_sigma, field, out.alpha,
                                              into, first, end)
        else:
            compiled.sense_robots(step.pose, settings.robot_sigma, field, out.alpha, into, grid,
                                  first, end)
        if step.use_sensed:
            sensed[first:end] = step.sensed_offset[first:end]
            seen.inside[first:end] = step.sensed_inside[first:end]
            seen.sigma[first:end] = step.sensed_sigma[first:end]
            seen.valid[first:end] = step.sensed_valid[first:end]
        for i in range(first, end):
            wx, wy = _reading_to_world(sensed[i, 0], sensed[i, 1], seen.cos_t[i], seen.sin_t[i])
            seen.obstacle[i, 0] = wx
            seen.obstacle[i, 1] = wy
        _AGENTS_STEP(team, settings, seen, step, history, step.alpha_dot_prev, out, first, end)

    def step_move(settings, step, history, out, commands, first, end):
        """The end of a step for robots first..end-1: the command each body gets, then the
        step every engine shares (`compiled.move_robots`: saturate, record as applied,
        integrate over dt)."""
        if fingerprint == 0:
            return
        for i in range(first, end):
            v, w = out.cmd[i, 0], out.cmd[i, 1]
            if not step.live[i]:        # the loss policy: hold the last command, or stop
                v, w = step.hold_cmd[i, 0], step.hold_cmd[i, 1]
            elif settings.faulty:       # the command the world holds: the newest delivered
                v, w = _delivered(step.src_cmd[i], history.cmd, i)
            commands[i, 0] = v
            commands[i, 1] = w
        out.new_pose[first:end] = step.pose[first:end]
        compiled.move_robots(out.new_pose, commands, settings.limits[0], settings.limits[1],
                             settings.dt, out.cmd_applied, first, end)

    return step_view, step_sense, step_move


def _build_step_body(fingerprint: int):
    def step_body(team, field, settings, step, history, out):
        """One lockstep step of the whole fleet; returns the exchange rounds used. Takes the
        records of `engine.kernel_records` and `field`, `ObstacleField.arrays()`. The
        agents work from `step.belief_pose` and publish `out.belief_alpha_v`; `out.alpha_v`
        records the truth. The parts each take a slice of the robots (`engine.threads` runs
        them on several threads): here, every robot at once."""
        if fingerprint == 0:   # never true: puts the fingerprint into the cache key
            return -1
        n = step.pose.shape[0]
        seen = Measured(np.empty((n, 2)), out.belief_alpha_v, np.empty(n), np.empty(n),
                        np.empty((n, 2)), np.empty(n, dtype=np.bool_), np.empty(n),
                        np.empty(n, dtype=np.bool_))
        _STEP_VIEW(team, settings, step, out, seen, 0, n)
        grid = compiled.robot_grid(out.alpha, settings.robot_sigma)
        _STEP_SENSE(team, field, settings, step, history, out, seen, np.empty((n, 2)), grid, 0,
                    n)
        rounds = 1
        if settings.exact:
            previous = np.empty((n, 2))
            while rounds < settings.exact_max_rounds:
                previous[:, :] = out.alpha_dot
                _AGENTS_STEP(team, settings, seen, step, history, previous, out, 0, n)
                rounds += 1
                if _settled(out.alpha_dot, previous, team.is_leader, settings.exact_tolerance):
                    break
        _STEP_MOVE(settings, step, history, out, np.empty((n, 2)), 0, n)
        return rounds

    return step_body


def _build_slice_step(fingerprint: int):
    def slice_step(part, team_fields, field, settings_fields, step_fields, history_fields,
                   out_fields, seen_fields, sensed, commands, grid, nbr_velocity, first, end):
        """One part of a step (`VIEW` ...) for robots first..end-1, the records as plain
        tuples (`fleet_step`'s), `seen_fields` `Measured`'s, `grid` the step's
        `compiled.robot_grid` once `VIEW` is done; Python calls it from its threads. One
        kernel for every part: compiled once, not once each."""
        if fingerprint == 0:   # never true: puts the fingerprint into the cache key
            return
        team, settings, step, history, out, seen = (
            Team(*team_fields), Settings(*settings_fields), StepInputs(*step_fields),
            History(*history_fields), StepOutputs(*out_fields), Measured(*seen_fields))
        if part == VIEW:
            _STEP_VIEW(team, settings, step, out, seen, first, end)
        if part == SENSE or part == SENSE_AND_MOVE:
            _STEP_SENSE(team, field, settings, step, history, out, seen, sensed, grid, first,
                        end)
        if part == ROUND:
            _AGENTS_STEP(team, settings, seen, step, history, nbr_velocity, out, first, end)
        if part == MOVE or part == SENSE_AND_MOVE:
            _STEP_MOVE(settings, step, history, out, commands, first, end)

    return slice_step


def _build_fleet_step(fingerprint: int):
    def fleet_step(team_fields, field, settings_fields, step_fields, history_fields,
                   out_fields):
        """One step (`step_body`), its records as plain tuples (`engine.kernel_records`),
        for runs whose inputs Python works out per step (faults, a range finder)."""
        if fingerprint == 0:   # never true: puts the fingerprint into the cache key
            return -1
        return _STEP_BODY(Team(*team_fields), field, Settings(*settings_fields),
                          StepInputs(*step_fields), History(*history_fields),
                          StepOutputs(*out_fields))

    return fleet_step


def _build_fleet_steps(fingerprint: int):
    def fleet_steps(team_fields, field, settings_fields, calm_fields, rows_fields, carry_fields,
                    first, end, first_slot):
        """Steps first..end-1 (`step_body`), in rows first_slot.. of `rows`, for a run whose
        inputs need no Python between steps (no faults, no range finder): the whole loop in
        one call saves the call's cost per step, most of a small fleet's step. `calm` holds
        what such a step takes for its faults' inputs, `carry` the pose, the velocity computed
        at the step before and the phase, updated in place for the next call."""
        if fingerprint == 0:   # never true: puts the fingerprint into the cache key
            return
        team, settings = Team(*team_fields), Settings(*settings_fields)
        calm, rows, carry = CalmInputs(*calm_fields), RunRows(*rows_fields), \
            Carry(*carry_fields)
        history = History(rows.published_alpha_v, rows.velocity, rows.cmd)
        pose, tau = carry.pose, carry.tau
        alpha_dot_prev = carry.alpha_dot_prev.copy()
        for k in range(first, end):
            slot = first_slot + k - first
            rows.pose[slot] = pose
            rows.velocity[slot] = alpha_dot_prev
            step = StepInputs(pose, alpha_dot_prev, tau, rows.reference[k],
                              rows.reference_dot[k], False, calm.sensed_offset,
                              calm.sensed_inside, calm.sensed_sigma, calm.sensed_valid, pose,
                              calm.live, calm.hold_cmd, calm.src_state, calm.src_velocity,
                              calm.src_cmd)
            out = StepOutputs(rows.alpha[slot], rows.alpha_v[slot], rows.alpha_dot[slot],
                              rows.cmd[slot], rows.h[slot], rows.clearance[slot],
                              rows.cmd_applied[slot], np.empty_like(pose), np.empty_like(tau),
                              rows.published_alpha_v[slot])
            rows.exact_rounds[slot] = _STEP_BODY(team, field, settings, step, history, out)
            pose, tau = out.new_pose, out.new_tau
            alpha_dot_prev = rows.alpha_dot[slot].copy()
        carry.pose[:, :] = pose
        carry.tau[:] = tau
        carry.alpha_dot_prev[:, :] = alpha_dot_prev

    return fleet_steps


def _step_records(calm, rows, carry, shared, first, first_slot, j):
    """Step first + j's records in `shared_steps`: it starts from parity j % 2 of `shared`
    and writes the other parity's pose and phase, and its rows in slot first_slot + j."""
    k, slot, now, then = first + j, first_slot + j, j % 2, (j + 1) % 2
    alpha_dot_prev = carry.alpha_dot_prev if j == 0 else rows.alpha_dot[slot - 1]
    pose = shared.pose[now]
    step = StepInputs(pose, alpha_dot_prev, shared.tau[now], rows.reference[k],
                      rows.reference_dot[k], False, calm.sensed_offset, calm.sensed_inside,
                      calm.sensed_sigma, calm.sensed_valid, pose, calm.live, calm.hold_cmd,
                      calm.src_state, calm.src_velocity, calm.src_cmd)
    out = StepOutputs(rows.alpha[slot], rows.alpha_v[slot], rows.alpha_dot[slot],
                      rows.cmd[slot], rows.h[slot], rows.clearance[slot],
                      rows.cmd_applied[slot], shared.pose[then], shared.tau[then],
                      rows.published_alpha_v[slot])
    seen = Measured(shared.seen_alpha[now], out.belief_alpha_v, shared.seen_cos_t[now],
                    shared.seen_sin_t[now], shared.seen_obstacle[now], shared.seen_inside[now],
                    shared.seen_sigma[now], shared.seen_valid[now])
    return step, out, seen


_step_records = compiled.jit(_step_records, nogil=True)

FIRST_VIEW_TICKETS = 2
"""The ticket set (`compiled.next_slice`) of a call's first view; the steps alternate between
sets 0 and 1."""


def _build_shared_steps(fingerprint: int):
    def shared_steps(team_fields, field, settings_fields, calm_fields, rows_fields,
                     carry_fields, shared_fields, first, end, first_slot, thread):
        """`fleet_steps` (without exchange rounds) run by several threads at once, each its
        own call (`engine.threads.SlicedStep.calm_steps`, `thread` its index): the robots are
        handed out a slice at a time (`compiled.next_slice`) and the threads meet once a step inside the call
        (`compiled.meet`). A slice's part of a step is its sensing, law and move, then its
        view of the next step, which needs nothing of the other robots; after the meeting
        each thread builds the robots' grid itself (the same grid: none waits for another to
        build it). Steps from `shared`'s parity 0 and `carry.alpha_dot_prev`; what step `end`
        starts from is left in parity (end - first) % 2 and the last slot's alpha_dot.
        False if the meeting was aborted (another thread failed)."""
        if fingerprint == 0:   # never true: puts the fingerprint into the cache key
            return False
        team, settings = Team(*team_fields), Settings(*settings_fields)
        calm, rows, carry = CalmInputs(*calm_fields), RunRows(*rows_fields), \
            Carry(*carry_fields)
        shared = SharedSteps(*shared_fields)
        history = History(rows.published_alpha_v, rows.velocity, rows.cmd)
        state, n, steps = shared.meeting, team.z.shape[0], end - first
        if steps <= 0:
            return True
        for j in range(-1, steps):
            # step j's sensing, law and move (none before the first), then step j + 1's view
            ticket = FIRST_VIEW_TICKETS if j < 0 else j % 2
            step, out, seen = _step_records(calm, rows, carry, shared, first, first_slot,
                                            max(j, 0))
            # before the first step, a stand-in the type of a grid (nothing senses)
            grid = compiled.robot_grid(out.alpha if j >= 0 else np.zeros((1, 2)),
                                       settings.robot_sigma)
            view = j + 1 < steps
            next_step, next_out, next_seen = _step_records(calm, rows, carry, shared, first,
                                                           first_slot, min(j + 1, steps - 1))
            a, b = compiled.next_slice(state, ticket, n, thread)
            while a < b:
                if j >= 0:
                    _STEP_SENSE(team, field, settings, step, history, out, seen,
                                shared.sensed, grid, a, b)
                    _STEP_MOVE(settings, step, history, out, shared.commands, a, b)
                if view:
                    slot = first_slot + j + 1
                    rows.pose[slot, a:b] = next_step.pose[a:b]
                    rows.velocity[slot, a:b] = next_step.alpha_dot_prev[a:b]
                    rows.exact_rounds[slot] = 1
                    _STEP_VIEW(team, settings, next_step, next_out, next_seen, a, b)
                a, b = compiled.next_slice(state, ticket, n, thread)
            if not compiled.meet(state, ticket):
                return False
        return True

    return shared_steps


class SliceKernels(NamedTuple):
    """A step's parts over a slice of the robots, which `engine.threads` runs on several
    threads."""

    step: Callable[..., None]
    """`slice_step`"""
    grid: Callable[..., tuple]
    """`compiled.robot_grid`"""
    settled: Callable[..., bool]
    """Whether the exchange rounds have settled (`protocol.rules.exchange.settled`)."""


class Kernels(NamedTuple):
    """The engine's compiled steps around one law."""

    fleet_step: Callable[..., int]
    fleet_steps: Callable[..., None]
    shared_steps: Callable[..., bool]
    """`fleet_steps` on several threads at once (`engine.threads`)"""
    slices: SliceKernels
    sources: tuple[Path, ...]
    """What they are compiled from (`compiled.compiling_notice`)."""


@functools.cache
def kernels_for(law_spec: str) -> Kernels:
    """The kernels around the law `law_spec` names (`controller.law`), built once a process.
    They call the law and each other through globals (a compiled function held in a closure
    cell would change the cache key in every process): each law's kernels get a namespace of
    their own, this module's globals with the law's compiled function, and a fingerprint of
    the law in their closure, which keys numba's cache per law."""
    robot_command = law.load_law(law_spec)
    fingerprint = _leaf_fingerprint(robot_command)
    namespace = dict(globals())
    namespace["_robot_command"] = _compiled_law(law_spec, robot_command)
    tag = _law_tag(law_spec)

    def build(builder: Callable[[int], Any]) -> Any:
        """The builder's kernel (or tuple of them), compiled; every one releases the GIL."""
        made = types.FunctionType(builder.__code__, namespace, builder.__name__)(fingerprint)
        kernels = tuple(compiled.jit(_renamed(kernel, f"{kernel.__name__}_{tag}"), nogil=True)
                        for kernel in (made if isinstance(made, tuple) else (made,)))
        return kernels if isinstance(made, tuple) else kernels[0]

    namespace["_AGENTS_STEP"] = build(_build_agents_step)
    namespace["_STEP_VIEW"], namespace["_STEP_SENSE"], namespace["_STEP_MOVE"] = \
        build(_build_step_parts)
    namespace["_STEP_BODY"] = build(_build_step_body)
    slices = SliceKernels(build(_build_slice_step), compiled.robot_grid, _settled)
    return Kernels(build(_build_fleet_step), build(_build_fleet_steps),
                   build(_build_shared_steps), slices,
                   (*_KERNEL_SOURCES, _law_source(robot_command), Path(__file__)))


def _law_tag(law_spec: str) -> str:
    """A name part of the law's own: each law's kernels are compiled under names of their own.
    numba names a compiled function by its qualified name and a counter of the process that
    compiled it, so the same-named kernels of two laws, loaded from the disk cache into one
    process, could share a symbol and one law's step run the other's (it did, in a test)."""
    return re.sub(r"\W", "_", law_spec)


def _renamed(function: Callable[..., Any], name: str) -> Callable[..., Any]:
    """A copy of `function` under another name (its code, globals and closure unchanged)."""
    copy = types.FunctionType(function.__code__, function.__globals__, name,
                              function.__defaults__, function.__closure__)
    copy.__qualname__ = name
    copy.__module__ = function.__module__
    return copy


def _compiled_law(law_spec: str, robot_command: law.Law) -> Any:
    """The law compiled with numba, tried once on the types the kernel gives it: a law numba
    cannot compile, or that returns anything but 7 values, is refused here, naming
    `controller.law`, rather than deep inside a kernel's compilation."""
    compiled_law = compiled.jit(_renamed(robot_command, f"law_{_law_tag(law_spec)}"))
    none = np.zeros(1)
    try:
        with compiled.compiling_notice((_law_source(robot_command),)), \
                compiled.loading_kernels():
            out = compiled_law(law.Own(0.0, 0.0, 0.0, 0.0, 1.0, 0.0),
                               law.Neighbours(none, none, none, none, none, np.int64(0)),
                               law.Reference(np.bool_(True), 0.0, 0.0, 0.0, 0.0),
                               law.Reading(0.0, 0.0, np.bool_(False), 0.0, np.bool_(False)),
                               0.0, law.Gains(1.0, 1.0, 1.0, 0.1, 0.1, False, False))
    except Exception as why:    # noqa: BLE001 (numba's errors, whatever the law does)
        reason = next((line.strip() for line in str(why).splitlines() if line.strip()),
                      type(why).__name__)
        raise ScenarioError("controller.law", f"{law_spec} does not compile with numba "
                            f"(`fleet sim` runs it compiled): {reason}") from None
    if not isinstance(out, tuple) or len(out) != 7:
        raise ScenarioError("controller.law", f"{law_spec} returns {out!r}, not the 7 values "
                            "(alpha_dot_x, alpha_dot_y, v, omega, tau, h, wanted)")
    return compiled_law


class FaultSources:
    """Per step, which message each receiver holds under the scenario's network faults: the
    step of each neighbour's state (-1: none yet), of the state whose velocity to use (-1:
    zero), of each robot's command the world applies (-1: none yet), and of the sensing each
    robot measures with (-1: none yet: its configured start pose, no reading); and who takes
    part in the step. The robot and world processes make the same calls (`protocol.rules.inputs`,
    `protocol.rules.membership`)."""

    def __init__(self, s: Scenario, table: NeighbourTable) -> None:
        self.schedule = fault_schedule(s)
        self.active = bool(self.schedule) or bool(s.process_events)
        self.sensing = any("sense" in spec.kinds for spec, _ in self.schedule.entries)
        self.scenario = s
        self.events_at = events_by_step(s)
        self.faulted = sorted({s.index_of(e.robot) for e in s.process_events})
        self.members = Membership(LossPolicy.from_scenario(s))
        self.frozen_velocity = np.zeros((len(s.robots), 2))
        self.thawing: list[int] = []
        self.rejoining: list[int] = []
        self.live = np.ones(len(s.robots), dtype=bool)
        self.hold = np.zeros((len(s.robots), 2))
        self.last_applied = np.zeros((len(s.robots), 2))
        self.ids = s.robot_ids
        self.table = table
        self.deliveries = DeliveryTracker(self.schedule)
        self.velocities = VelocityHistory()
        self.first_step = np.zeros(len(self.ids), dtype=np.int64)   # of each robot's process
        shape = table.index.shape
        self.none = (np.zeros(shape, dtype=np.int64), np.zeros(shape, dtype=np.int64),
                     np.zeros(len(self.ids), dtype=np.int64))

    # Each robot's links, made when a faulty run first asks for them: a run without faults
    # never does (10,000 robots have 60,000 links, 0.2 s to make).
    @cached_property
    def sense_links(self) -> list[Link]:
        return [Link("sense", "world", rid) for rid in self.ids]

    @cached_property
    def cmd_links(self) -> list[Link]:
        return [Link("cmd", rid, "world") for rid in self.ids]

    @cached_property
    def state_links(self) -> list[list[Link]]:
        index, count = self.table.index, self.table.count
        return [[Link("state", self.ids[index[i, slot]], rid) for slot in range(count[i])]
                for i, rid in enumerate(self.ids)]

    def membership(self, k: int, hist_alpha_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Who takes part in step k, and the command the world applies to each lost body
        (the loss policy), as the world process does. A killed or frozen robot is lost; a
        restarted one rejoins afresh, a thawed one with the memory it had (its session is
        rebuilt, so both hold no message from before)."""
        self.rejoining, self.thawing = [], []
        for i, action in self.events_at.get(k, []):
            if not self.members.changes(action, i):
                continue
            if is_leaving(action):
                self.members.lose(i, k, (self.last_applied[i, 0], self.last_applied[i, 1]))
                self.live[i] = False
                if k > 0:          # what it will say in its first state after a thaw
                    self.frozen_velocity[i] = hist_alpha_dot[k - 1, i]
                continue
            self.members.rejoin(i)
            self.live[i] = True
            (self.thawing if keeps_memory(action) else self.rejoining).append(i)
            self.first_step[i] = k
            for link in [link for link in self.velocities.used if link.receiver == self.ids[i]]:
                del self.velocities.used[link]
        for i in self.faulted:
            if self.live[i]:
                continue
            self.hold[i] = self.members.lost_command(i, k)
            # a lost robot sends nothing: no receiver may hold a message of it from this step
            for link in unsent_links([self.ids[i]], self.scenario.neighbour_ids):
                self.deliveries.mark_unsent(link, k)
        return self.live, self.hold

    def applied(self, k: int, src_cmd: np.ndarray, hist_cmd: np.ndarray) -> None:
        """Remember what the world applied to each live robot at step k (for `hold`)."""
        for i in self.faulted:
            if not self.live[i]:
                continue
            source = src_cmd[i] if self.schedule else k     # the held command under faults
            self.last_applied[i] = hist_cmd[source, i] if source >= 0 else 0.0

    def at(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if not self.active:
            return self.none
        src_state = np.full(self.table.index.shape, -1, dtype=np.int64)
        src_velocity = np.full(self.table.index.shape, -1, dtype=np.int64)
        for i in range(len(self.ids)):
            for slot in range(self.table.count[i]):
                held = held_state(self.deliveries, self.schedule, self.velocities,
                                  self.state_links[i][slot], k, int(self.first_step[i]),
                                  bool(self.live[self.table.index[i, slot]]))
                if held is not None:
                    src_state[i, slot], src_velocity[i, slot] = held
        src_cmd = np.array([-1 if (m := self.deliveries.newest(link, k)) is None else m
                            for link in self.cmd_links], dtype=np.int64)
        return src_state, src_velocity, src_cmd

    def sensed(self, k: int, initial_pose: np.ndarray, hist_pose: np.ndarray,
               hist_sensed: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
        """What each robot measures at step k (as `agent.process.Agent.on_sense`): the pose
        and reading of the newest sensing its link delivered, through the sensor fault."""
        n = len(self.ids)
        pose = initial_pose.copy()
        offset, inside = np.zeros((n, 2)), np.zeros(n, dtype=bool)
        sigma, valid = np.zeros(n), np.zeros(n, dtype=bool)
        for i in range(n):
            if not self.live[i]:
                continue
            held = self.deliveries.newest(self.sense_links[i], k, int(self.first_step[i]))
            if held is None:
                continue
            pose[i] = hist_pose[held, i]
            reading = faulty_reading(self.schedule.decide(self.sense_links[i], held),
                                     (hist_sensed[0][held, i, 0], hist_sensed[0][held, i, 1]),
                                     bool(hist_sensed[1][held, i]),
                                     bool(hist_sensed[3][held, i]))
            offset[i], inside[i], valid[i] = reading
            sigma[i] = hist_sensed[2][held, i]
        return pose, offset, inside, sigma, valid


def _team_and_settings(s: Scenario, arrays: ScenarioArrays, brute_force: bool, faulty: bool
                       ) -> tuple[Team, Settings]:
    p = law.LawParams.from_scenario(s)
    table = arrays.neighbours
    team = Team(arrays.z, table.index, table.weight, table.count, arrays.is_leader)
    settings = Settings(np.array([p.gamma, p.lam, p.k, p.d, p.ramp_rate]), p.literal_transition,
                        p.release_paper, s.controller.neighbour_velocity == "exact",
                        s.controller.exact_tolerance, s.controller.exact_max_rounds,
                        arrays.limits_array, s.dt, s.robot_security_distance, brute_force,
                        faulty)
    return team, settings


class _Rows:
    """The recording's rows: every step's, or K of them reused (`record_every` K without faults:
    nothing then reads an older step than the last)."""

    def __init__(self, s: Scenario, size: int) -> None:
        n, steps = len(s.robots), s.steps
        self.pose = np.empty((size, n, 3))
        self.alpha = np.empty((size, n, 2))
        self.alpha_v = np.empty((size, n, 2))
        self.alpha_dot = np.empty((size, n, 2))
        self.cmd = np.empty((size, n, 2))
        self.cmd_applied = np.empty((size, n, 2))
        self.h = np.empty((size, n))
        self.clearance = np.empty((size, n))
        self.exact_rounds = np.ones(size, dtype=np.int64)
        self.live = np.ones((size, n), dtype=bool)
        self.reference = np.empty((steps, 2))
        self.reference_dot = np.empty((steps, 2))
        for k in range(steps):
            self.reference[k], self.reference_dot[k] = reference_at(s.reference, k * s.dt)
        # what each robot published (alpha_v from the pose it measured) and the velocity its
        # state of each step carried: what neighbours read under faults
        self.history = History(np.empty((size, n, 2)), np.zeros((size, n, 2)), self.cmd)

    def buffers(self) -> tuple[np.ndarray, ...]:
        """In the order `Trajectory` takes them (`_add_rows` too)."""
        return (self.pose, self.alpha, self.alpha_v, self.alpha_dot, self.cmd, self.cmd_applied,
                self.h, self.clearance, self.exact_rounds, self.live)

    def run_rows(self) -> RunRows:
        return RunRows(self.pose, self.alpha, self.alpha_v, self.alpha_dot, self.cmd,
                       self.cmd_applied, self.h, self.clearance, self.exact_rounds,
                       self.history.alpha_v, self.history.velocity, self.reference,
                       self.reference_dot)

    def outputs(self, slot: int, new_pose: np.ndarray, new_tau: np.ndarray) -> StepOutputs:
        return StepOutputs(self.alpha[slot], self.alpha_v[slot], self.alpha_dot[slot],
                           self.cmd[slot], self.h[slot], self.clearance[slot],
                           self.cmd_applied[slot], new_pose, new_tau,
                           self.history.alpha_v[slot])


class _Stepper:
    """One step of the fleet: membership and the held messages (`FaultSources`), the sensing
    each robot measures with, then the compiled step (on `threads` threads: close the stepper,
    `with`, to end them)."""

    def __init__(self, s: Scenario, arrays: ScenarioArrays, sources: FaultSources, rows: _Rows,
                 brute_force: bool, threads: int = 1) -> None:
        n = arrays.n
        self.scenario, self.sources, self.rows = s, sources, rows
        team, settings = _team_and_settings(s, arrays, brute_force, sources.active)
        self.kernels = kernels_for(s.controller.law)
        self.threads = min(threads, max(n, 1))
        self.fleet_step = self.kernels.fleet_step if self.threads == 1 else \
            SlicedStep(self.kernels.slices, n, self.threads)
        # the kernel's records as plain tuples (`engine.kernel_records`)
        self.team, self.settings = tuple(team), tuple(settings)
        self.history = tuple(rows.history)
        self.field = arrays.field
        self.field_arrays = self.field.arrays()
        self.range_finder = s.sensing.mode == "range_finder"
        self.rng = np.random.default_rng(s.sensing.seed)
        self.no_sensed = (np.zeros((n, 2)), np.zeros(n, bool), np.zeros(n), np.zeros(n, bool))
        self.initial_pose = arrays.start_pose
        # each step's sensing, for robots whose sensing link holds an older one
        steps = s.steps
        self.hist_sensed = ((np.zeros((steps, n, 2)), np.zeros((steps, n), bool),
                             np.zeros((steps, n)), np.zeros((steps, n), bool))
                            if sources.sensing else None)

    def step(self, k: int, slot: int, pose: np.ndarray, alpha_dot_prev: np.ndarray,
             tau: np.ndarray, out: StepOutputs) -> int:
        """Step k into `out` (its rows in slot `slot`: k unless buffered); the rounds used."""
        sources, rows = self.sources, self.rows
        live, hold = sources.membership(k, rows.alpha_dot)
        rows.live[slot] = live
        for i in sources.rejoining:          # a restarted robot starts afresh
            tau[i] = 0.0
        if sources.thawing:                  # a thawed one says what it last computed
            alpha_dot_prev = alpha_dot_prev.copy()
            for i in sources.thawing:
                alpha_dot_prev[i] = sources.frozen_velocity[i]
        use_sensed, sensed, belief_pose = self._sensing(k, slot, pose)
        src_state, src_velocity, src_cmd = sources.at(k)
        rows.history.velocity[slot] = alpha_dot_prev
        inputs = StepInputs(pose, alpha_dot_prev, tau, rows.reference[k], rows.reference_dot[k],
                            use_sensed, *sensed, belief_pose, live, hold, src_state,
                            src_velocity, src_cmd)
        rounds = self.fleet_step(self.team, self.field_arrays, self.settings, tuple(inputs),
                                 self.history, tuple(out))
        sources.applied(k, src_cmd, rows.cmd)
        return rounds

    @property
    def calm(self) -> bool:
        """Whether the run's steps need no Python in between (no faults, no range finder)."""
        return not self.sources.active and not self.range_finder

    @property
    def many_steps(self) -> bool:
        """Whether the run's steps can be taken many in a call: calm, and on one thread or
        without exchange rounds (which the threads' kernel does not run: a round's end would
        be a meeting and a vote of the threads)."""
        return self.calm and (self.threads == 1 or not Settings(*self.settings).exact)

    def warm_up(self, calm: bool, pose: np.ndarray, alpha_dot_prev: np.ndarray,
                tau: np.ndarray) -> None:
        """The kernels compiled (or loaded) on a throw-away step, if the run's state allows
        one (a step of a run with faults or a range finder changes it): `calm` for the
        many-steps kernel, else the one-step kernel."""
        n = len(self.scenario.robots)
        if calm:
            self.calm_steps(0, 0, 0, Carry(pose, alpha_dot_prev, tau))
        elif self.calm:
            scratch = StepOutputs(np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 2)),
                                  np.empty((n, 2)), np.empty(n), np.empty(n), np.empty((n, 2)),
                                  np.empty_like(pose), np.empty_like(tau), np.empty((n, 2)))
            self.step(0, 0, pose, alpha_dot_prev, tau, scratch)

    def __enter__(self) -> "_Stepper":
        return self

    def __exit__(self, *_: object) -> None:
        if isinstance(self.fleet_step, SlicedStep):
            self.fleet_step.close()

    def calm_steps(self, first: int, end: int, first_slot: int, carry: Carry) -> None:
        """Steps first..end-1 of a calm run in one call, into rows first_slot..; `carry`:
        what step `first` starts from, updated to what step `end` starts from."""
        n = len(self.scenario.robots)
        none_state, none_velocity, none_cmd = self.sources.none
        calm = CalmInputs(*self.no_sensed, np.ones(n, dtype=bool), np.zeros((n, 2)),
                          none_state, none_velocity, none_cmd)
        records = (self.team, self.field_arrays, self.settings, tuple(calm),
                   tuple(self.rows.run_rows()))
        if isinstance(self.fleet_step, SlicedStep):
            self.fleet_step.calm_steps(self.kernels.shared_steps, records, carry, first, end,
                                       first_slot)
        else:
            self.kernels.fleet_steps(*records, tuple(carry), first, end, first_slot)

    def _sensing(self, k: int, slot: int, pose: np.ndarray
                 ) -> tuple[bool, tuple[np.ndarray, ...], np.ndarray]:
        """Whether the step takes the sensing given (else the kernel's ideal one), that sensing,
        and the pose each robot measures: a range finder's scan; under sensing faults the
        newest sensing each link delivered."""
        s, n, d = self.scenario, len(self.scenario.robots), self.scenario.control_point_distance
        if self.range_finder:
            alpha = np.array([compiled.control_point(x, y, th, d)[:2] for x, y, th in pose])
            scan = sensing.scenario_scan(s, self.field, alpha, pose, self.rng, compiled.beam_hits)
            sensed = (scan.offset_robot, scan.inside, scan.sigma, scan.valid)
        else:
            sensed = self.no_sensed
        if self.hist_sensed is None:
            return self.range_finder, sensed, pose
        if not self.range_finder:
            sensed = (np.empty((n, 2)), np.empty(n, bool), np.empty(n), np.empty(n, bool))
            compiled.sense_all(pose, d, s.robot_security_distance, self.field_arrays,
                               np.empty((n, 2)), (*sensed, np.empty(n)))
        for earlier, now in zip(self.hist_sensed, sensed):
            earlier[slot] = now
        belief_pose, *reading = self.sources.sensed(k, self.initial_pose, self.rows.pose,
                                                    self.hist_sensed)
        return True, tuple(reading), belief_pose


CALM_CHUNK_STEPS = 2000
"""Steps per call of the many-steps kernel when every row is kept: between calls Python can
take a Ctrl-C."""


def simulate(s: Scenario, brute_force_sensing: bool = False, record_every: int = 1,
             stepwise: bool = False, threads: int = 1) -> Trajectory:
    """Run the scenario in process. `brute_force_sensing` has every robot look at every other
    one for its nearest obstacle, not through the grid search (the same results, O(N^2) a step:
    the reference the grid is tested against).

    `record_every` K > 1 keeps steps 0, K, 2K, ... in the arrays (the same values as a full
    run's rows) and every step's metrics in `Trajectory.running`; without faults the engine
    then holds only K steps at a time (with faults it needs every step's history: it keeps all
    and thins them at the end).

    A run without faults or a range finder runs many steps per compiled call
    (`fleet_steps`); `stepwise` has it take them one call each, as every other run does (the
    test that holds the two equal).

    `threads` > 1 steps slices of the fleet on that many threads (`engine.threads`; at most
    one per robot): a calm run without exchange rounds many steps a call on every thread,
    any other one step a call; the same results bit for bit, faster for large fleets
    (`engine.threads.threads_for`)."""
    n, steps, dt = len(s.robots), s.steps, s.dt
    every = max(1, int(record_every))
    arrays = ScenarioArrays.of(s)
    sources = FaultSources(s, arrays.neighbours)
    buffered = every > 1 and not sources.active
    size = min(every, steps) if buffered else steps
    # a thinned run on threads: rows for K steps and the K before them (`_thinned_calm_steps`)
    halves = 2 if buffered and threads > 1 and n > 1 else 1
    rows = _Rows(s, size * halves)
    stepper = _Stepper(s, arrays, sources, rows, brute_force_sensing, threads)
    buffers = rows.buffers()
    kept = np.arange(0, steps, every)
    recorded = tuple(np.empty((len(kept), *b.shape[1:]), dtype=b.dtype) for b in buffers) \
        if buffered else buffers
    calm = stepper.many_steps and not stepwise
    beside = calm and halves == 2       # the collisions counted where the rows are taken
    running = RunningMetrics(s, 1 if beside else stepper.threads,
                             background=stepper.threads > 1 and not beside,
                             true_clearance=stepper.calm) if every > 1 else None

    take = functools.partial(_take_rows, running, dt, buffers, rows.reference, size, every,
                             recorded)
    pose = arrays.start_pose.copy()
    alpha_dot_prev = np.zeros((n, 2))
    tau = np.zeros(n)
    with compiled.compiling_notice(stepper.kernels.sources), stepper:
        # Compile (or load) the kernels on a throw-away step so the timing below is stepping
        # only (runs with faults or a range finder cannot: a step changes their state).
        started = time.perf_counter()
        with compiled.loading_kernels():
            stepper.warm_up(calm, pose, alpha_dot_prev, tau)
        compile_s = time.perf_counter() - started
        started = time.perf_counter()
        if calm and not buffered:
            carry = Carry(pose, alpha_dot_prev, tau)
            for first in range(0, steps, CALM_CHUNK_STEPS):
                stepper.calm_steps(first, min(first + CALM_CHUNK_STEPS, steps), first, carry)
        elif calm:
            _thinned_calm_steps(stepper, Carry(pose, alpha_dot_prev, tau), steps, size, take,
                                beside)
        else:
            for k in range(steps):
                slot = k % size if buffered else k
                rows.pose[slot] = pose
                out = rows.outputs(slot, np.empty_like(pose), np.empty_like(tau))
                rows.exact_rounds[slot] = stepper.step(k, slot, pose, alpha_dot_prev, tau, out)
                pose, tau, alpha_dot_prev = out.new_pose, out.new_tau, rows.alpha_dot[slot]
                if buffered and (slot == size - 1 or k == steps - 1):
                    take(k - slot, k + 1, 0)  # k - slot: a multiple of K, the step kept
        if running is not None:           # the collisions counted beside the stepping
            running.finish()
        wall = time.perf_counter() - started
    if running is not None and not buffered:
        _add_rows(running, dt, 0, steps, buffers, rows.reference)
        recorded = tuple(b[kept] for b in buffers)
    pose_k, alpha_k, alpha_v_k, alpha_dot_k, cmd_k, applied_k, h_k, clear_k, rounds_k, live_k = \
        recorded
    return Trajectory(kept * dt, s.robot_ids, pose_k, alpha_k, alpha_v_k, alpha_dot_k, cmd_k,
                      applied_k, h_k, clear_k, rows.reference[kept], rounds_k, live_k, wall,
                      compile_s, every, running, true_clearance=stepper.calm)


def _thinned_calm_steps(stepper: _Stepper, carry: Carry, steps: int, size: int,
                        take: Callable[[int, int, int], None], beside: bool) -> None:
    """A calm run thinned to every `size`-th step (`record_every`), `size` steps a call: each
    call's rows are taken (`take(first, end, slot)`: the metrics, the kept row) before the next
    call, or, `beside`, on a thread of their own while the next call steps into the other half
    of the rows (2 x `size` of them): the stepping threads then fill both cores instead of
    waiting for the metrics, about a tenth of a 2-thread run's time at 10,000 robots. The
    calls and the takes go in the steps' order; a take's error is raised here."""
    if not beside:
        for first in range(0, steps, size):
            end = min(first + size, steps)
            stepper.calm_steps(first, end, 0, carry)
            take(first, end, 0)
        return
    pending: list[Future[None]] = []
    with ThreadPoolExecutor(1, thread_name_prefix="rows") as taker:
        try:
            for chunk, first in enumerate(range(0, steps, size)):
                end = min(first + size, steps)
                slot = (chunk % 2) * size
                if len(pending) == 2:        # the chunk of these rows taken before stepping
                    pending.pop(0).result()
                stepper.calm_steps(first, end, slot, carry)
                pending.append(taker.submit(take, first, end, slot))
        finally:
            # every take ended (an error too) before the rows go; the first error is raised
            done = [future.exception() for future in pending]
        for error in done:
            if error is not None:
                raise error


def _take_rows(running: RunningMetrics | None, dt: float, buffers: tuple[np.ndarray, ...],
               reference: np.ndarray, size: int, every: int, recorded: tuple[np.ndarray, ...],
               first: int, end: int, slot: int) -> None:
    """Steps first..end-1 of a thinned run (`first` a multiple of `every`), in rows
    slot..slot+size-1 of `buffers`, into the running metrics and their kept row into
    `recorded`."""
    part = tuple(b[slot:slot + size] for b in buffers)
    _add_rows(running, dt, first, end, part, reference)
    for kept_rows, rows_now in zip(recorded, part):
        kept_rows[first // every] = rows_now[0]


def _add_rows(running: RunningMetrics | None, dt: float, first: int, end: int,
              buffers: tuple[np.ndarray, ...], reference: np.ndarray) -> None:
    """Steps first..end-1, the first end-first rows of `buffers`, into the running metrics."""
    assert running is not None
    rows = end - first
    pose, alpha, alpha_v, _, _, applied, h, clearance, rounds, _ = (b[:rows] for b in buffers)
    running.add({"t": np.arange(first, end) * dt, "pose": pose, "alpha": alpha,
                 "alpha_v": alpha_v, "h": h, "clearance": clearance,
                 "reference": reference[first:end], "exact_rounds": rounds,
                 "applied": applied})
