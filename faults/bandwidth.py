"""A bandwidth cap: a token bucket per link, in bytes per second with a burst.

Each message of the link's kind takes its size in bytes from the bucket, which refills at
`bytes_per_s` up to `burst_bytes`, one message a step at its step's time. What the bucket
cannot pay for is dropped (`mode: drop`, a policer), or queued behind what it already owes
and delivered once it is paid for (`mode: delay`, a shaper: the delay is the debt over the
rate), dropped all the same when the queue would hold it longer than `max_delay_ms`.

The bucket's level is not kept between calls: it is replayed from the fault's own past
decisions on the link, which the schedule hands it in step order (`MessageView.past`) with the
message's size on the wire, so the decision of each message is the same in every process and
in the in-process engine. Every step of the window counts as a message of the link (a lost
robot's steps too): a message is one a step, whatever its rounds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

from faults.base import DELIVER, Delivery, Link, MessageView, check_non_negative, register

DROP = Delivery(drop=True)
MODES = ("drop", "delay")


@register
@dataclass(frozen=True)
class Bandwidth:
    name: ClassVar[str] = "bandwidth"
    sees_message: ClassVar[bool] = True
    bytes_per_s: float = 10_000.0
    """The rate the bucket refills at [bytes/s]."""
    burst_bytes: float = 1_000.0
    """The bucket's size [bytes]: what may go at once after a quiet spell (full at the start)."""
    mode: str = "drop"
    """`drop` what exceeds the rate, or `delay` it until paid for."""
    max_delay_ms: float = 1_000.0
    """`delay`: a message that would wait longer than this is dropped [ms]."""
    dt_s: float = 0.025
    """The run's sampling period: the messages' times, and delays in whole steps."""
    seed: int = 0
    _levels: dict = field(default_factory=dict, compare=False, repr=False)
    """Per link: (decisions replayed, level after them, step of the last): a replay's memo."""

    def __post_init__(self) -> None:
        if not self.bytes_per_s > 0:
            raise ValueError(f"bytes_per_s must be > 0, got {self.bytes_per_s}")
        check_non_negative("burst_bytes", self.burst_bytes)
        check_non_negative("max_delay_ms", self.max_delay_ms)
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if not self.dt_s > 0:
            raise ValueError(f"dt_s must be > 0, got {self.dt_s}")

    def decide(self, link: Link, seq: int, step: int, message: MessageView) -> Delivery:
        level = self._refilled(self._level(link, message), step)
        if self.mode == "drop":
            return DELIVER if message.size <= level else DROP
        owed = message.size - level
        if owed <= 0.0:
            return DELIVER
        delay_s = owed / self.bytes_per_s
        if delay_s * 1000.0 > self.max_delay_ms:
            return DROP
        return Delivery(delay_s=delay_s, delay_steps=math.ceil(delay_s / self.dt_s))

    def _level(self, link: Link, message: MessageView) -> tuple[float, int | None]:
        """The bucket after the link's earlier messages (negative: owed, `delay`), and the
        step of the last one (None: none yet, the bucket is full)."""
        done, level, last = self._levels.get(link, (0, self.burst_bytes, None))
        if done > len(message.past):           # another schedule's replay: start over
            done, level, last = 0, self.burst_bytes, None
        for k, decision in message.past[done:]:
            level = self._refilled((level, last), k)
            if not decision.drop:
                level -= message.size
            last = k
        self._levels[link] = (len(message.past), level, last)
        return level, last

    def _refilled(self, state: tuple[float, int | None], step: int) -> float:
        level, last = state
        if last is None:
            return level
        return min(self.burst_bytes, level + self.bytes_per_s * (step - last) * self.dt_s)

    def horizon_steps(self, dt: float) -> int:
        return math.ceil(self.max_delay_ms / 1000.0 / dt) + 1 if self.mode == "delay" else 0
