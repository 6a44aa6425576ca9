"""The world's two clocks, passed to its loop instead of being branched on.

The loop is the same for both (`world.process.World.loop`): process faults -> sensing out ->
collect the commands (this module) -> integrate -> frame. What differs is how the commands of
step k are collected and how process faults land:

- lockstep: the world waits at step k for the nemesis' events of that step, then for every live
  robot's command for (k, round) (and runs the exchange rounds with exact neighbour velocities);
- realtime: a tick every dt of wall time. The latest command of each robot when the next tick
  comes is applied (a missing or late one is counted); a robot rejoins on its ready token from
  the next tick on, and the clock waits for no process fault.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from protocol.wire import keys
from protocol.wire.messages import Command, Round

if TYPE_CHECKING:
    from world.process import World

ANSWER_FRACTION = 0.75
"""Realtime: the part of a period a robot has, after its sensing went out, to answer."""

LATE_FRACTION = 0.25
"""Realtime: a tick this part of a period late counts as late."""


class LockstepClock:
    realtime = False
    blocking = True
    """Publishers wait for room: a lost message would stall the step."""
    rejoins_on_ready = False
    """A returning robot is let back at its event's step (`World.nemesis`), not on its token."""

    def __init__(self, step_wall_s: float = 0.0) -> None:
        self.step_wall_s = step_wall_s
        """Paced (`--pace`): the least wall time a step takes [s] (0: none)."""
        self.due = 0.0

    def begin(self, world: "World") -> None:
        self.due = time.monotonic()

    def process_faults(self, world: "World", k: int) -> None:
        world.wait_while_held(k)
        if self.step_wall_s:
            # not before its time, on a grid of its own (a late wake-up does not slow the
            # pace); after a hold or a step a whole period late it goes on from now, rather
            # than rushing to make up for it
            world.wait_until(self.due)
            world.wait_while_held(k)          # a hold asked for while it waited
            now = time.monotonic()
            start = self.due if now - self.due < self.step_wall_s else now
            self.due = start + self.step_wall_s
        world.nemesis(k)

    def collect(self, world: "World", k: int) -> None:
        """Every live robot's command for step k, over as many exchange rounds as it takes."""
        t1 = time.perf_counter()
        world.collect(k, 1)
        world.timing["wait_commands_s"] += time.perf_counter() - t1
        c = world.s.controller
        if c.neighbour_velocity != "exact":
            return
        rounds = 1
        follower = world.follower
        while rounds < c.exact_max_rounds:
            previous = world.rec.alpha_dot[k].copy()
            rounds += 1
            world.round_pub.put(Round(keys.WORLD, world.round_pub.next_seq(), world.t.now(), k,
                                      rounds))
            world.collect(k, rounds)
            change = np.max(np.abs(world.rec.alpha_dot[k][follower] - previous[follower]),
                            initial=0.0)
            if change <= c.exact_tolerance:
                break
        world.rec.exact_rounds[k] = rounds


class RealtimeClock:
    realtime = True
    blocking = False
    """Publishers drop when the link is congested: the clock does not wait."""
    rejoins_on_ready = True

    def __init__(self, dt: float, n: int) -> None:
        self.dt = dt
        self.t0 = 0.0
        self.latest: list[Command | None] = [None] * n

    def begin(self, world: "World") -> None:
        """Ticks at start + k dt on the orchestrator's clock."""
        self.t0 = time.monotonic() - (world.t.now() - world.start_wall)
        world.receive_until(self.t0, self.latest)

    def process_faults(self, world: "World", k: int) -> None:
        world.nemesis_realtime(k)

    def collect(self, world: "World", k: int) -> None:
        """Commands until the next tick, then each robot's latest. A robot has 3/4 of a period
        of running time after its sensing went out to answer: when the world finds it woke late
        (the machine paused every process, or this one), it counts a late tick and gives the
        robots their window from then on, so a pause is not counted as robots missing their
        deadline."""
        sensed_at = world.sensed_at if world.sensed_at is not None else self.t0
        if world.receive_until(self.t0 + (k + 1) * self.dt, self.latest) > LATE_FRACTION * self.dt:
            world.late_ticks += 1
            sensed_at = time.monotonic()
        world.receive_until(sensed_at + ANSWER_FRACTION * self.dt, self.latest, wanted_step=k)
        world.take_latest(k, self.latest)
