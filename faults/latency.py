"""Latency: a fixed delay plus uniform jitter, in milliseconds; whole steps in lockstep."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from faults.base import Delivery, Link, check_non_negative, register, uniform


@register
@dataclass(frozen=True)
class Latency:
    name: ClassVar[str] = "latency"
    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    """Each message gets latency_ms + U(-jitter_ms, jitter_ms), never below 0."""
    dt_s: float = 0.025
    """The run's sampling period, to convert the delay into whole steps for lockstep."""
    seed: int = 0

    def __post_init__(self) -> None:
        check_non_negative("latency_ms", self.latency_ms)
        check_non_negative("jitter_ms", self.jitter_ms)
        if not self.dt_s > 0:
            raise ValueError(f"dt_s must be > 0, got {self.dt_s}")

    def decide(self, link: Link, seq: int, step: int) -> Delivery:
        jitter = (2.0 * uniform(self.seed, link, seq, "latency") - 1.0) * self.jitter_ms
        delay_s = max(0.0, self.latency_ms + jitter) / 1000.0
        return Delivery(delay_s=delay_s, delay_steps=round(delay_s / self.dt_s))

    def horizon_steps(self, dt: float) -> int:
        # the longest delay, latency + jitter, in whole steps, and one more for the rounding
        return math.ceil((self.latency_ms + self.jitter_ms) / 1000.0 / dt) + 1
