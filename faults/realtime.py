"""The receiving stage's delay line for realtime runs: drop, delay, duplicate, reorder.

`DelayLine.offer` takes a decoded message as it arrives and asks the schedule what happens to
it (decisions keyed, as in lockstep, by the message's link and step); `due(now)` hands back, in
order, the copies whose delivery time has come. Duplicated copies are applied once
(`SequenceTracker`), so the loop sees each message at most once; reordering is measured."""

from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass, field
from typing import Any

from faults.base import Link
from faults.receiver import SequenceTracker
from faults.schedule import FaultSchedule


@dataclass
class DelayLine:
    schedule: FaultSchedule
    tracker: SequenceTracker = field(default_factory=SequenceTracker)
    counts: dict[str, int] = field(default_factory=lambda: {"dropped": 0, "delayed": 0,
                                                            "duplicated": 0, "stale_velocity": 0})
    _queue: list[tuple[float, int, Any, Link]] = field(default_factory=list)
    _order: itertools.count = field(default_factory=itertools.count)

    def offer(self, msg: Any, link: Link, now: float) -> None:
        decision = self.schedule.decide(link, msg.step)
        if decision.drop:
            self.counts["dropped"] += 1
            return
        self.counts["delayed"] += decision.delay_s > 0
        self.counts["duplicated"] += decision.copies > 1
        self.counts["stale_velocity"] += decision.velocity_age_steps > 0
        for _ in range(decision.copies):
            heapq.heappush(self._queue, (now + decision.delay_s, next(self._order), msg, link))

    def next_due(self) -> float | None:
        return self._queue[0][0] if self._queue else None

    def due(self, now: float) -> list[tuple[Any, Link]]:
        out = []
        while self._queue and self._queue[0][0] <= now:
            _, _, msg, link = heapq.heappop(self._queue)
            if self.tracker.accept(f"{link.kind}/{link.sender}", msg.seq):
                out.append((msg, link))
        return out

    def stats(self) -> dict[str, int]:
        return {**self.counts, "duplicates_dropped": self.tracker.duplicates,
                "reordered": self.tracker.reordered}
