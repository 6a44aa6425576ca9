"""Reordering: a chosen message is held back behind later ones."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from faults.base import DELIVER, Delivery, Link, check_non_negative, check_probability
from faults.base import register, uniform


@register
@dataclass(frozen=True)
class Reordering:
    name: ClassVar[str] = "reordering"
    probability: float = 0.0
    """A message is held back with this probability..."""
    hold_ms: float = 50.0
    """...by this long [ms] (realtime) ..."""
    hold_steps: int = 2
    """...or this many steps (lockstep), so the next messages overtake it."""
    seed: int = 0

    def __post_init__(self) -> None:
        check_probability("probability", self.probability)
        check_non_negative("hold_ms", self.hold_ms)
        check_non_negative("hold_steps", self.hold_steps)

    def decide(self, link: Link, seq: int, step: int) -> Delivery:
        if uniform(self.seed, link, seq, "reorder") < self.probability:
            return Delivery(delay_s=self.hold_ms / 1000.0, delay_steps=self.hold_steps)
        return DELIVER

    def horizon_steps(self, dt: float) -> int:
        return int(self.hold_steps)  # a held message is the latest to arrive
