"""The receiving end of a process's links: the one place faults act on what arrives.

Every fleet process (each robot and the world) puts what it receives through a `ReceivingStage`:

- `receive` is the stage between the inbox and the step: it returns a `Verdict` on each
  decoded message (whether it arrives now, whether its content was lost, the reason the decoder
  rejected its corrupted bytes, for the process to count with its transport);
- corruption: the bits a fault flips are flipped in the received bytes and the decoder judges
  them (`corruption`); a rejected message's content is lost;
- lockstep: which message step each link holds at step k (`held`, latest value wins), with the
  steps a lost sender never sent left out (`mark_unsent`);
- realtime: a delay line that drops, delays, duplicates and reorders (`offer`, `due`);
- sensing: what the sensor fault leaves of a range reading (`with_sensor_fault`).

Decisions come from the scenario's `FaultSchedule`, a pure function of (seed, link, step), so
the in-process engine (`engine.runner.FaultSources`) makes the same ones."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

from faults.base import Delivery, Link
from faults.realtime import DelayLine
from faults.schedule import DeliveryTracker, FaultSchedule
from faults.sensor import faulty_reading


Judge = Callable[[bytes], "str | None"]
"""The decoder's reason to reject raw bytes, None if it accepts them."""


@dataclass(frozen=True)
class Verdict:
    """What the receiving stage did with one decoded message."""

    arrived: bool
    """It is this process's to apply now. Lockstep: always (a corrupted message still arrives:
    the step's barrier counts it, and the delivery tracker knows its content never came).
    Realtime: unless corrupted or held by the delay line (then it comes out of `due()`)."""
    content_lost: bool = False
    """Corrupted: the decoder rejected the flipped bytes; nothing of it may be used."""
    rejected: str | None = None
    """The decoder's reason, for the process to count as a rejection of the sample's key."""


ARRIVED = Verdict(arrived=True)


class ReceivingStage:
    def __init__(self, schedule: FaultSchedule, realtime: bool) -> None:
        self.schedule = schedule
        self.realtime = realtime
        self.tracker = DeliveryTracker(schedule)
        self.delay_line = DelayLine(schedule) if schedule and realtime else None
        self.counts: Counter[str] = Counter()

    def __bool__(self) -> bool:
        """Whether the scenario has any fault at all (without, a process skips the stage)."""
        return bool(self.schedule)

    @property
    def horizon(self) -> int:
        return self.schedule.horizon

    def decide(self, link: Link, step: int) -> Delivery:
        return self.schedule.decide(link, step)

    def count(self, what: str, n: int = 1) -> None:
        self.counts[what] += n

    # --- every clock ------------------------------------------------------------------------

    def receive(self, msg: Any, payload: bytes, link: Link, judge: Judge) -> Verdict:
        """The stage between the inbox and the step, for a message decoded intact and admitted:
        corruption first, then (realtime) the delay line."""
        if not self.schedule:
            return ARRIVED
        reason = self.corruption(link, msg.step, payload, judge)
        if reason is not None:
            return Verdict(arrived=not self.realtime, content_lost=True, rejected=reason)
        if self.realtime:
            self.offer(msg, link)
            return Verdict(arrived=False)
        return ARRIVED

    def corruption(self, link: Link, step: int, payload: bytes, judge: Judge) -> str | None:
        """If the schedule corrupts this message: flip its bits and return the decoder's verdict
        on them (the reason it rejects them, or "undetected"), counted as corrupted; else
        None."""
        reason = self.schedule.corrupted(link, step, payload, judge)
        if reason is not None:
            self.counts["corrupted"] += 1
        return reason

    def with_sensor_fault(self, link: Link, msg: Any) -> Any:
        """A sensing message as the sensor fault leaves its range reading."""
        d = self.schedule.decide(link, msg.step)
        if d.sensor_noise == (0.0, 0.0) and not d.sensor_dropout:
            return msg
        self.counts["sensor_dropout" if d.sensor_dropout else "sensor_noise"] += 1
        obstacle, inside, valid = faulty_reading(d, msg.obstacle, msg.inside, msg.valid)
        return replace(msg, obstacle=obstacle, inside=inside, valid=valid)

    # --- lockstep ---------------------------------------------------------------------------

    def held(self, link: Link, k: int, floor: int = 0) -> int | None:
        """The newest message step the link has delivered by step k (None: none yet);
        `floor`: nothing older is held (a process that joined at that step)."""
        return self.tracker.newest(link, k, floor)

    def holding(self, link: Link) -> int | None:
        """What `held` last returned for the link."""
        return self.tracker.last.get(link)

    def mark_unsent(self, link: Link, step: int) -> None:
        self.tracker.mark_unsent(link, step)

    def restart(self) -> None:
        """A new session (a rejoin after a freeze) holds nothing from before."""
        self.tracker = DeliveryTracker(self.schedule)

    # --- realtime ---------------------------------------------------------------------------

    def offer(self, msg: Any, link: Link) -> None:
        assert self.delay_line is not None
        self.delay_line.offer(msg, link, time.monotonic())

    def due(self) -> list[tuple[Any, Link]]:
        return self.delay_line.due(time.monotonic()) if self.delay_line else []

    def next_due(self) -> float | None:
        return self.delay_line.next_due() if self.delay_line else None

    def stats(self) -> dict[str, int]:
        return {**self.counts, **(self.delay_line.stats() if self.delay_line else {})}
