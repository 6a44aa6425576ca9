"""The robot's two clocks, passed to its loop instead of being branched on.

Lockstep: the world's sensing is the step clock; a robot computes as soon as its inputs for
(step, round) are in and waits for them as long as it takes (the world's stall timeout ends a
run that hangs). Realtime: the world ticks every dt of wall time; a robot computes as soon as
every neighbour's state for the period is in, and at three quarters of the period goes on with
the latest ones it has (counted as stale inputs).

A clock answers what differs between the two: how long the loop may wait for the next message,
whether the inputs of the current step are ready, which neighbours the step waits for, the
latest step a message may honestly carry, and how a lost neighbour is noticed.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

from faults.shim import ReceiveShim
from protocol.wire.admission import realtime_latest_step, realtime_slack_steps
from protocol.wire.messages import Sense
from protocol.rules.inputs import Inputs, LockstepInputs, RealtimeInputs

if TYPE_CHECKING:
    from agent.process import Agent

FALLBACK_FRACTION = 0.75
"""Realtime: the part of a period after which a robot computes with the latest states."""

LATE_FRACTION = 0.25
"""Realtime: a loop waking this part of a period past its deadline counts a late tick."""

IDLE_WAIT_S = 1.0
"""Realtime: how long the loop may wait with no sensing waiting for its inputs (the loop's
own checks wake it sooner)."""


class LockstepClock:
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
                    stage: ReceiveShim, initial: Sense) -> LockstepInputs:
        return LockstepInputs(receiver, neighbours, stage.schedule, lambda: stage.tracker, stage,
                              initial)

    def begin(self, agent: "Agent") -> None:
        pass

    def resume(self, agent: "Agent") -> None:
        pass

    def wait_s(self, agent: "Agent") -> float:
        return 1.0

    def latest_allowed(self, agent: "Agent", ahead: int, received: float) -> int | None:
        """At most `ahead` steps past the robot's own once it knows it (a neighbour may have
        taken the next sensing first); any step before (it joined a running fleet). A message
        that came at wall time `received` is judged the same at any time."""
        return agent.step + ahead if agent.synced else None

    def counts_in(self, agent: "Agent", nid: str) -> bool:
        """A neighbour the world counts in (not `lost`) that has not left since: membership
        comes from the world, so that every process agrees on the step it changes."""
        return nid not in agent.lost and nid not in agent.departed

    def inputs(self, agent: "Agent") -> Inputs | None:
        if not agent.pending():
            return None
        return agent.inputs.ready(agent.step, agent.round,
                                  lambda nid: self.counts_in(agent, nid))


class RealtimeClock:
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

    def make_inputs(self, receiver: str, neighbours: list[tuple[str, float]],
                    stage: ReceiveShim, initial: Sense) -> RealtimeInputs:
        return RealtimeInputs(receiver, neighbours, stage.schedule)

    def begin(self, agent: "Agent") -> None:
        """Take the world's tick grid (from the start, or the first sensing of a robot that
        joined a running fleet)."""
        while agent.start_wall is None:
            agent.handle(agent.t.poll(0.05))
        self.t0 = time.monotonic() - (agent.t.now() - agent.start_wall)
        self._enter(max(0, int((time.monotonic() - self.t0) / self.dt)))

    def resume(self, agent: "Agent") -> None:
        """After a freeze: go on at the current period."""
        self._enter(max(self.period + 1, int((time.monotonic() - self.t0) / self.dt)))

    def _enter(self, period: int) -> None:
        self.period = period
        self.deadline = self.t0 + (period + FALLBACK_FRACTION) * self.dt

    def wait_s(self, agent: "Agent") -> float:
        """Until the deadline, if a sensing waits for its inputs; else until the next message
        (the next sensing starts the next period): a robot that answered in time does not wake
        up for a deadline it no longer has (its own thread woke about once a period for it)."""
        now = time.monotonic()
        remaining = self.deadline - now if agent.pending() else IDLE_WAIT_S
        due = agent.stage.next_due()
        if due is not None:
            remaining = min(remaining, due - now)
        return max(0.0, remaining)

    def latest_allowed(self, agent: "Agent", ahead: int, received: float) -> int | None:
        """What the wall clock's period allows when the message came (`received`, wall time
        on the orchestrator's clock)."""
        return realtime_latest_step(received, agent.start_wall, self.dt, self.slack)

    def inputs(self, agent: "Agent") -> Inputs | None:
        """This period's states if all are in; past the deadline, the latest ones (and on to
        the next period). The neighbours waited for are those the world counts in whose token
        this robot itself still sees: one whose lease ran out is left out at once, without
        waiting for the world's word."""
        now = time.monotonic()
        pending = agent.pending()
        past = False
        if now >= self.deadline:
            # past for a sensing that came before the deadline and still waits; one that
            # came after it starts a later period (the loop did not wake up for a deadline
            # that had been answered)
            past = pending and agent.sensed_at < self.deadline
            if past and now - self.deadline > LATE_FRACTION * self.dt:
                agent.late_ticks += 1
            self._enter(max(self.period + 1, int((now - self.t0) / self.dt)))
        if not pending:
            return None
        lost, alive = agent.lost, agent.alive        # every turn asks: no call per neighbour
        active = agent.nbr_ids if not lost and alive.issuperset(agent.nbr_ids) else \
            [nid for nid in agent.nbr_ids if nid not in lost and nid in alive]
        ready = agent.inputs.ready(agent.step, active)
        if ready is None and past:
            ready = agent.inputs.fallback(active)
            agent.stale_inputs += ready is not None
        return ready
