"""The robot's two clocks, passed to its loop instead of being branched on.

Lockstep: the world's sensing is the step clock; a robot computes as soon as its inputs for
(step, round) are in and waits for them as long as it takes (the world's stall timeout ends a
run that hangs). Realtime: the world ticks every dt of wall time; a robot computes as soon as
every neighbour's state for the period is in, and at three quarters of the period goes on with
the latest ones it has (counted as stale inputs).

A clock answers what differs between the two: how long the loop may wait for the next message,
whether the inputs of the current step are ready, which neighbours the step waits for, the
latest step a message may honestly carry, and how a lost neighbour is noticed. It reads its
robot through `RobotPort` and counts what it notices itself (stale inputs, late ticks).
"""

from __future__ import annotations

import time
from collections.abc import Collection
from typing import Any, Protocol

from faults.receiving_stage import ReceivingStage
from protocol.rules.inputs import Inputs, LockstepInputs, RealtimeInputs
from protocol.rules.realtime import ANSWER_FRACTION, LATE_FRACTION
from protocol.wire.admission import realtime_latest_step, realtime_slack_steps
from protocol.wire.messages import Sense

IDLE_WAIT_S = 1.0
"""Realtime: how long the loop may wait with no sensing waiting for its inputs (the loop's
own checks wake it sooner)."""


class RobotPort(Protocol):
    """What a clock reads of its robot process, and the one thing it asks it to do."""

    step: int
    """The step of the newest sensing taken (-1 before the first)."""
    round: int
    synced: bool
    """Whether the robot knows the step the run is at (a robot joining a running fleet learns
    it from its first sensing)."""
    sensed_at: float
    """When the newest sensing was taken (monotonic)."""
    start_wall: float | None
    """The run's start on the orchestrator's clock (None until known)."""
    nbr_ids: list[str]
    lost: Collection[str]
    """The neighbours the world counts out of this step."""
    alive: Collection[str]
    """Whose liveliness token this robot sees."""
    departed: Collection[str]
    """Neighbours whose token this robot saw go, until the world's word on them."""
    inputs: Any
    """The inputs it holds (`protocol.rules.inputs`)."""

    def pending(self) -> bool:
        """A sensing has come whose (step, round) is not computed yet."""
        ...

    def next_due(self) -> float | None:
        """When the receiving stage releases its next held message (monotonic)."""
        ...

    def now(self) -> float:
        """The orchestrator's clock, as this host's session reads it."""
        ...

    def take_one(self, timeout: float) -> None:
        """Wait up to `timeout` for the next message and take it."""
        ...


class LockstepRobotClock:
    realtime = False
    blocking = True
    """Publishers wait for room: a lost message would stall the step."""
    join_grace_s = 3.0
    """A joining robot waits this long for its neighbours' tokens (some may be gone): it needs
    them connected before it is let back, a state lost in transit would stall the step."""
    takes_rounds = True
    watches_departures = True
    """A neighbour whose token goes in the middle of a step is not waited for until the world's
    word on it (its host may be gone with it)."""

    def make_inputs(self, receiver: str, neighbours: list[tuple[str, float]],
                    stage: ReceivingStage, initial: Sense) -> LockstepInputs:
        return LockstepInputs(receiver, neighbours, stage.schedule, lambda: stage.tracker, stage,
                              initial)

    stale_inputs = 0
    late_ticks = 0
    """A lockstep robot waits for its inputs as long as it takes: none is stale or late."""

    def begin(self, robot: RobotPort) -> None:
        pass

    def resume(self, robot: RobotPort) -> None:
        pass

    def wait_s(self, robot: RobotPort) -> float:
        return 1.0

    def latest_allowed(self, robot: RobotPort, ahead: int, received: float) -> int | None:
        """At most `ahead` steps past the robot's own once it knows it (a neighbour may have
        taken the next sensing first); any step before (it joined a running fleet). A message
        that came at wall time `received` is judged the same at any time."""
        return robot.step + ahead if robot.synced else None

    def counts_in(self, robot: RobotPort, nid: str) -> bool:
        """A neighbour the world counts in (not `lost`) that has not left since: membership
        comes from the world, so that every process agrees on the step it changes."""
        return nid not in robot.lost and nid not in robot.departed

    def inputs(self, robot: RobotPort) -> Inputs | None:
        if not robot.pending():
            return None
        # every neighbour counts in unless the world or its token says otherwise: asked of
        # each only then (every message's turn asks this)
        counted = None if not robot.lost and not robot.departed else \
            lambda nid: self.counts_in(robot, nid)
        return robot.inputs.ready(robot.step, robot.round, counted)


class RealtimeRobotClock:
    realtime = True
    blocking = False
    """Publishers drop when the link is congested: the clock does not wait."""
    join_grace_s = 1.0
    takes_rounds = False
    watches_departures = False

    def __init__(self, dt: float) -> None:
        self.dt = dt
        self.slack = realtime_slack_steps(dt)
        self.t0 = 0.0
        self.period = 0
        self.deadline = 0.0
        self.stale_inputs = 0
        """Periods computed with the latest states at the deadline (some of them stale)."""
        self.late_ticks = 0
        """Loop wake-ups more than a quarter period past the deadline."""

    def make_inputs(self, receiver: str, neighbours: list[tuple[str, float]],
                    stage: ReceivingStage, initial: Sense) -> RealtimeInputs:
        return RealtimeInputs(receiver, neighbours, stage.schedule)

    def begin(self, robot: RobotPort) -> None:
        """Take the world's tick grid (from the start, or the first sensing of a robot that
        joined a running fleet)."""
        while robot.start_wall is None:
            robot.take_one(0.05)
        self.t0 = time.monotonic() - (robot.now() - robot.start_wall)
        self._enter(max(0, int((time.monotonic() - self.t0) / self.dt)))

    def resume(self, robot: RobotPort) -> None:
        """After a freeze: go on at the current period."""
        self._enter(max(self.period + 1, int((time.monotonic() - self.t0) / self.dt)))

    def _enter(self, period: int) -> None:
        self.period = period
        self.deadline = self.t0 + (period + ANSWER_FRACTION) * self.dt

    def wait_s(self, robot: RobotPort) -> float:
        """Until the deadline, if a sensing waits for its inputs; else until the next message
        (the next sensing starts the next period): a robot that answered in time does not wake
        up for a deadline it no longer has."""
        now = time.monotonic()
        remaining = self.deadline - now if robot.pending() else IDLE_WAIT_S
        due = robot.next_due()
        if due is not None:
            remaining = min(remaining, due - now)
        return max(0.0, remaining)

    def latest_allowed(self, robot: RobotPort, ahead: int, received: float) -> int | None:
        """What the wall clock's period allows when the message came (`received`, wall time
        on the orchestrator's clock)."""
        return realtime_latest_step(received, robot.start_wall, self.dt, self.slack)

    def inputs(self, robot: RobotPort) -> Inputs | None:
        """This period's states if all are in; past the deadline, the latest ones (and on to
        the next period). The neighbours waited for are those the world counts in whose token
        this robot itself still sees: one whose lease ran out is left out at once, without
        waiting for the world's word."""
        now = time.monotonic()
        pending = robot.pending()
        past = False
        if now >= self.deadline:
            # past for a sensing that came before the deadline and still waits; one that
            # came after it starts a later period (the loop did not wake up for a deadline
            # that had been answered)
            past = pending and robot.sensed_at < self.deadline
            if past and now - self.deadline > LATE_FRACTION * self.dt:
                self.late_ticks += 1
            self._enter(max(self.period + 1, int((now - self.t0) / self.dt)))
        if not pending:
            return None
        lost, alive = robot.lost, robot.alive        # every turn asks: no call per neighbour
        active = robot.nbr_ids if not lost and alive.issuperset(robot.nbr_ids) else \
            [nid for nid in robot.nbr_ids if nid not in lost and nid in alive]
        ready = robot.inputs.ready(robot.step, active)
        if ready is None and past:
            ready = robot.inputs.fallback(active)
            self.stale_inputs += ready is not None
        return ready
