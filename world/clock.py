"""The world's two clocks: how the commands of step k are collected and how process faults land.

The loop is the same for both (`world.process.World.loop`): process faults -> sensing out ->
collect the commands -> integrate -> frame. Each clock is the one place where its part of a
step reads top to bottom, and talks to its world through `WorldPort`:

- lockstep: the world waits at step k for the nemesis' events of that step, then for every live
  robot's command for (k, round) (and runs the exchange rounds with exact neighbour
  velocities); each command is taken where Zenoh delivers it, and the world's thread is woken
  once, by the delivery that completes the step;
- realtime: a tick every dt of wall time. The latest command of each robot when the next tick
  comes is applied (a missing or late one is counted); a robot rejoins on its ready token from
  the next tick on, and the clock waits for no process fault. Over bodies with clocks of their
  own (ROS 2) the ticks keep their period and move to just after the newest odometry
  (`world.tick_phase`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from functools import partial
from typing import Any, Protocol

from protocol.rules.exchange import settled
from protocol.rules.realtime import ANSWER_FRACTION, LATE_FRACTION
from protocol.scenario.spec import Scenario
from protocol.wire.messages import Command
from model.trajectory import Trajectory
from world.tick_phase import TickPhase

STALL_TIMEOUT_S = 10.0
"""A lockstep step that waits this long for commands ends the run with an error naming who."""


class RunAborted(Exception):
    """The run cannot go on (a robot died, a stop was requested, a stall)."""


class WorldPort(Protocol):
    """What a clock works with in its world process: the parts it reads and writes directly
    (the inbox, the trajectory being recorded, who is counted out, the session) and the five
    things only the world does (hold, land process faults, record a command, hand a command
    to the bodies at once, publish a round). Nothing here forwards to something else."""

    scenario: Scenario
    ids: Sequence[str]
    index: dict[str, int]
    sensed_at: float | None
    """When the sensing of the current step went out (monotonic)."""
    inbox: Any
    """`world.inbox.WorldInbox`: `poll` (the next item, a dropped token asked about first),
    `take` (bookkeeping for one item; the commands that arrived)."""
    transport: Any
    """The session: `deliver_to`, `run_locked`, `wake`, `now`."""
    trajectory: Trajectory
    members: Any
    """`protocol.rules.membership.Membership`: `since` holds the robots counted out."""
    stage: Any
    """The receiving stage (`next_due`: when its delay line releases the next message)."""
    control: Any
    """The orchestrator's control (`start_wall`: the run's start on its clock)."""
    phases: Any
    """`world.step_phases.StepPhases`: where the step's time goes."""

    def wait_while_held(self, k: int) -> None: ...

    def land_process_faults(self, k: int, wait: bool) -> None:
        """Ask the nemesis for the process faults due at step k; with `wait`, until each has
        happened."""
        ...

    def record(self, k: int, i: int, c: Command) -> None:
        """Robot i's command for step k."""
        ...

    def command_in(self, k: int, i: int, c: Command) -> None:
        """Robot i's command for step k has come (realtime, `answer_early`): bodies that move
        by themselves may carry it out at once."""
        ...

    def publish_round(self, k: int, round_: int) -> None: ...


class LockstepWorldClock:
    realtime = False
    blocking = True
    """Publishers wait for room: a lost message would stall the step."""
    rejoins_on_ready = False
    """A returning robot is let back at its event's step (the nemesis), not on its token."""

    def __init__(self, step_wall_s: float = 0.0) -> None:
        self.step_wall_s = step_wall_s
        """Paced (`--pace`): the least wall time a step takes [s] (0: none)."""
        self.due = 0.0
        self.wait_commands_s = 0.0
        # the step being collected where Zenoh delivers
        self.wanted: tuple[int, int] | None = None
        self.pending: set[int] = set()
        self.last_command = 0.0
        self.failure: BaseException | None = None
        self.is_leader: list[bool] | None = None    # by robot index, for the exchange rounds

    def begin(self, world: WorldPort) -> None:
        self.due = time.monotonic()

    def process_faults(self, world: WorldPort, k: int) -> None:
        world.wait_while_held(k)
        if self.step_wall_s:
            # not before its time, on a grid of its own (a late wake-up does not slow the
            # pace); after a hold or a step a whole period late it goes on from now, rather
            # than rushing to make up for it
            self._wait_until(world, self.due)
            world.wait_while_held(k)          # a hold asked for while it waited
            now = time.monotonic()
            start = self.due if now - self.due < self.step_wall_s else now
            self.due = start + self.step_wall_s
        world.land_process_faults(k, wait=True)

    @staticmethod
    def _wait_until(world: WorldPort, due: float) -> None:
        """Until the monotonic time `due`, taking what comes meanwhile."""
        while (left := due - time.monotonic()) > 0:
            world.inbox.take(world.inbox.poll(min(left, 0.05)))

    def collect(self, world: WorldPort, k: int) -> None:
        """Every live robot's command for step k, over as many exchange rounds as it takes."""
        t1 = time.perf_counter()
        self._collect_round(world, k, 1)
        self.wait_commands_s += time.perf_counter() - t1
        c = world.scenario.controller
        if c.neighbour_velocity != "exact":
            return
        rounds = 1
        if self.is_leader is None:          # once: the leader does not change
            self.is_leader = [rid == world.scenario.leader for rid in world.ids]
        is_leader = self.is_leader
        while rounds < c.exact_max_rounds:
            previous = world.trajectory.alpha_dot[k].copy()
            rounds += 1
            world.publish_round(k, rounds)
            self._collect_round(world, k, rounds)
            if settled(world.trajectory.alpha_dot[k], previous, is_leader, c.exact_tolerance):
                break
        world.trajectory.exact_rounds[k] = rounds

    def _collect_round(self, world: WorldPort, k: int, round_: int) -> None:
        """Wait for every live robot's command for (k, round_). Each command is taken
        (decoded, admitted, recorded) in the thread Zenoh delivers it in (`_take_delivered`),
        and this thread is woken once, by the one that completes the step, instead of once per
        command. The next step's sensings are not sent from there, as the bare-Zenoh floor
        sends them: a put from Zenoh's one thread was seen to wait forever for that thread
        (an outsider's session connecting meanwhile, `tests/test_intruders.py`), and on a
        secure run a put that waits for room in the one link to the router would wait for
        the thread it holds. It takes the liveliness changes meanwhile (a robot lost mid-step
        shrinks what the step waits for) and aborts a step that has stalled."""
        self.pending = set(range(len(world.ids))) - world.members.since.keys()
        if not self.pending:
            return
        self.wanted = (k, round_)
        self.last_command = time.monotonic()
        self.failure = None
        take = partial(self._take_delivered, world)     # no frame of its own per command
        transport = world.transport
        transport.deliver_to(take)     # what the inbox holds first, in order
        try:
            while self.wanted is not None:
                item = world.inbox.poll(0.5)    # None: woken by the step's last command
                if self.wanted is None:
                    if item is not None:        # for the world's loop, in order
                        transport.requeue(item)
                    break
                transport.run_locked(lambda: take(item))
                if self.wanted is not None and \
                        time.monotonic() - self.last_command > STALL_TIMEOUT_S:
                    missing = ", ".join(world.ids[i] for i in sorted(self.pending))
                    raise RunAborted(f"step {k} round {round_}: no command from {missing} "
                                     f"for {STALL_TIMEOUT_S:.0f} s")
        finally:
            self.wanted = None
            transport.deliver_to(None)
        if self.failure is not None:
            raise self.failure

    def _take_delivered(self, world: WorldPort, item: Any) -> None:
        """One item for the step being collected, under the transport's lock. Once the step
        is complete, items go back to the inbox for the world's loop, as they would come
        without the handler. Never raises: what ends the run is handed to the collecting
        thread."""
        if self.wanted is None:
            if item is not None:
                world.transport.requeue(item)
            return
        k, round_ = self.wanted
        try:
            began = time.perf_counter()
            arrived = world.inbox.take(item)
            taken = time.perf_counter()
            for msg in arrived:
                i = world.index[msg.sender]
                if msg.step == k and msg.round == round_ and i in self.pending:
                    world.record(k, i, msg)
                    self.pending.discard(i)
                    self.last_command = time.monotonic()
                else:
                    world.inbox.reject_stale(msg.sender)
            world.phases.admit += taken - began
            world.phases.record += time.perf_counter() - taken
            lost = world.members.since.keys()   # every robot still waited for is lost?
            done = not self.pending or (bool(lost) and self.pending <= lost)
        except BaseException as why:  # noqa: B902 (raised in the collecting thread)
            self.failure, done = why, True
        if done:
            self.wanted = None
            world.transport.wake()      # the collecting thread's poll returns

    def follow(self, k: int, newest_at: float | None) -> None:
        """Lockstep steps wait for their poses: no phase to follow."""

    def stats(self) -> dict[str, Any]:
        return {"missed_commands": 0, "missed_at": [], "response_s": [], "late_ticks": 0,
                "wait_commands_s": self.wait_commands_s}


class RealtimeWorldClock:
    realtime = True
    blocking = False
    """Publishers drop when the link is congested: the clock does not wait."""
    rejoins_on_ready = True

    def __init__(self, dt: float, n: int, answer_early: bool = False,
                 phase: TickPhase | None = None) -> None:
        """`answer_early`: step k's commands are applied as soon as they are all in (or 3/4
        of a period after the sensing), not at the next tick; the next step waits for its
        tick. For bodies that move by themselves (robots over ROS 2): a command sent at once
        is a command that acts sooner. The world's own bodies apply them at the tick.
        `phase`: the ticks follow the bodies' odometry (`follow`)."""
        self.dt = dt
        self.answer_early = answer_early
        self.phase = phase
        self.t0 = 0.0
        self.latest: list[Command | None] = [None] * n
        self.missed_commands = 0
        self.missed_at: list[tuple[int, str]] = []
        self.response_s: list[float] = []
        self.late_ticks = 0

    def begin(self, world: WorldPort) -> None:
        """Ticks at start + k dt on the orchestrator's clock."""
        self.t0 = time.monotonic() - (world.transport.now() - world.control.start_wall)
        self._receive_until(world, self.t0, 0)

    def follow(self, k: int, newest_at: float | None) -> None:
        """With a `phase`: move the ticks from step k + 1 on (the same period) toward just
        after the newest pose the bodies reported, given when the newest used at step k
        came (monotonic; None: none came)."""
        if self.phase is None or newest_at is None:
            return
        self.t0 -= self.phase.observe(self.t0 + k * self.dt - newest_at)

    def process_faults(self, world: WorldPort, k: int) -> None:
        if self.answer_early and k > 0:         # step k begins at its tick
            if self._receive_until(world, self.t0 + k * self.dt, k - 1) > \
                    LATE_FRACTION * self.dt:
                self.late_ticks += 1
        world.land_process_faults(k, wait=False)

    def collect(self, world: WorldPort, k: int) -> None:
        """Commands until the next tick, then each robot's latest. A robot has 3/4 of a period
        of running time after its sensing went out to answer: when the world finds it woke late
        (the machine paused every process, or this one), it counts a late tick and gives the
        robots their window from then on, so a pause is not counted as robots missing their
        deadline."""
        sensed_at = world.sensed_at if world.sensed_at is not None else self.t0
        if self.answer_early:
            self._receive_until(world, sensed_at + ANSWER_FRACTION * self.dt, k, wanted_step=k)
            self._take_latest(world, k)
            return
        if self._receive_until(world, self.t0 + (k + 1) * self.dt, k) > \
                LATE_FRACTION * self.dt:
            self.late_ticks += 1
            sensed_at = time.monotonic()
        self._receive_until(world, sensed_at + ANSWER_FRACTION * self.dt, k, wanted_step=k)
        self._take_latest(world, k)

    def _receive_until(self, world: WorldPort, until: float, k: int,
                       wanted_step: int | None = None) -> float:
        """Keep the latest command of each robot until `until` (monotonic), or until every
        robot's command for `wanted_step` is in; then take what is already queued. Returns how
        long past `until` this process woke up (0 if on time)."""
        latest = self.latest
        while (remaining := until - time.monotonic()) > 0:
            if wanted_step is not None and all(c is not None and c.step >= wanted_step
                                               for c in latest):
                break
            due = world.stage.next_due()
            wait = remaining if due is None else max(0.0, min(remaining, due - time.monotonic()))
            self._keep_latest(world, world.inbox.take(world.inbox.poll(wait)), k)
        overslept = max(0.0, time.monotonic() - until)
        while world.inbox.queued():
            self._keep_latest(world, world.inbox.take(world.inbox.poll(0)), k)
        self._keep_latest(world, world.inbox.take(None), k)
        return overslept

    def _keep_latest(self, world: WorldPort, arrived: list[Command], k: int) -> None:
        for c in arrived:
            i = world.index[c.sender]
            latest = self.latest[i]
            if latest is None or c.step >= latest.step:
                self.latest[i] = c
            # how long after the sensing of its step each command arrived
            if c.step == k and world.sensed_at is not None:
                self.response_s.append(time.monotonic() - world.sensed_at)
            if c.step == k and self.answer_early:
                world.command_in(k, i, c)

    def _take_latest(self, world: WorldPort, k: int) -> None:
        """Record step k with each robot's latest command; a command that is not from step k is
        a missed period of that robot (a lost robot's body follows the loss policy)."""
        lost = world.members.since
        for i, c in enumerate(self.latest):
            if i in lost:
                continue
            if c is None or c.step != k:
                self.missed_commands += 1
                if len(self.missed_at) < 1000:
                    self.missed_at.append((k, world.ids[i]))
            if c is not None:
                world.record(k, i, c)

    def stats(self) -> dict[str, Any]:
        return {"missed_commands": self.missed_commands, "missed_at": self.missed_at,
                "response_s": self.response_s, "late_ticks": self.late_ticks,
                "wait_commands_s": 0.0,
                **({"ticks_moved_earlier_ms": 1000 * self.phase.shifted_s}
                   if self.phase is not None else {})}
