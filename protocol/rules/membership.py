"""Who takes part in a step, what the world does with a lost body, and what a robot brings back.

- A `kill` or `freeze` makes a robot lost from the step it lands on: its body stays in the
  world (an obstacle for the others), nobody waits for or holds a message of it from then on,
  and the world drives it with the loss policy (`LossPolicy.command`).
- A `restart` brings it back afresh (a new process: transition phase 0, no last velocity);
  a `thaw` brings it back with the controller memory it had when frozen (the stale memory is
  what a freeze is about). Either way it holds no message from before: its session is new.

The world process applies this when liveliness and ready tokens say so, the in-process engine
at the events' steps (`events_by_step`); in lockstep both land on the same step.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from faults.base import Link
from protocol.rules.steps import step_of
from protocol.scenario.spec import Scenario
from protocol.wire.keys import WORLD

Command = tuple[float, float]
STOP: Command = (0.0, 0.0)

LEAVING = ("kill", "freeze")
"""Process events that take a robot out of the run (the others bring it back)."""


def is_leaving(action: str) -> bool:
    return action in LEAVING


def keeps_memory(action: str) -> bool:
    """Whether a robot coming back from this event resumes with its controller memory."""
    return action == "thaw"


def events_by_step(s: Scenario) -> dict[int, list[tuple[int, str]]]:
    """The scenario's process events by the step they land on: (robot index, action), in the
    scenario's order."""
    out: dict[int, list[tuple[int, str]]] = {}
    for e in s.process_events:
        out.setdefault(step_of(e.at, s.dt), []).append((s.index_of(e.robot), e.action))
    return out


@dataclass(frozen=True)
class LossPolicy:
    """`on_robot_loss.command`: what the world applies to a lost robot's body."""

    command: str
    """`stop`, or `hold` the last applied command for at most `hold_s`, then stop"""
    hold_s: float
    dt: float

    @classmethod
    def from_scenario(cls, s: Scenario) -> "LossPolicy":
        return cls(s.on_robot_loss.command, s.on_robot_loss.hold_s, s.dt)

    def holds(self, since: int, k: int) -> bool:
        """Whether step k of a robot lost at step `since` still holds its last command. A robot
        lost at step 0 never applied one: it stops."""
        return self.command == "hold" and since > 0 and (k - since + 1) * self.dt <= self.hold_s

    def command_at(self, since: int, k: int, last: Command) -> Command:
        return last if self.holds(since, k) else STOP


@dataclass
class Membership:
    """The lost robots (index -> the step each was lost at) and the command each last had
    applied before it was lost."""

    policy: LossPolicy
    since: dict[int, int] = field(default_factory=dict)
    last_before_loss: dict[int, Command] = field(default_factory=dict)

    def is_lost(self, i: int) -> bool:
        return i in self.since

    def changes(self, action: str, i: int) -> bool:
        """Whether an event changes robot i's membership: a kill or freeze of a lost robot, a
        restart or thaw of one taking part, changes nothing (every engine skips it)."""
        return is_leaving(action) != self.is_lost(i)

    def lose(self, i: int, k: int, last_applied: Command) -> None:
        """Robot i is lost from step k; `last_applied` is what the world applied to it at step
        k-1 (before actuator limits), what `hold` goes on applying."""
        self.since[i] = k
        self.last_before_loss[i] = last_applied

    def rejoin(self, i: int) -> None:
        del self.since[i]

    def lost_command(self, i: int, k: int) -> Command:
        """The loss policy's command for lost robot i at step k."""
        return self.policy.command_at(self.since[i], k, self.last_before_loss[i])


def unsent_links(lost: Iterable[str], neighbours: Callable[[str], Iterable[str]],
                 receiver: str | None = None) -> list[Link]:
    """The links robots counted out of a step would have sent on: each one's state to every
    neighbour and its command to the world (with `receiver`, only those into it). It sent
    nothing of that step, so whatever the faults would have done, no receiver may hold a
    message of it from then (every receiver marks the links it receives on,
    `DeliveryTracker.mark_unsent`)."""
    links = []
    for rid in lost:
        links.extend(Link("state", rid, nid) for nid in neighbours(rid)
                     if receiver is None or nid == receiver)
        if receiver is None or receiver == WORLD:
            links.append(Link("cmd", rid, WORLD))
    return links
