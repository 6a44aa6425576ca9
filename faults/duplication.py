"""Duplication: a message arrives twice; the receiver must apply it once (by sequence)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from faults.base import DELIVER, Delivery, Link, check_probability, register, uniform

TWICE = Delivery(copies=2)


@register
@dataclass(frozen=True)
class Duplication:
    name: ClassVar[str] = "duplication"
    probability: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        check_probability("probability", self.probability)

    def decide(self, link: Link, seq: int, step: int) -> Delivery:
        return TWICE if uniform(self.seed, link, seq, "dup") < self.probability else DELIVER

    def horizon_steps(self, dt: float) -> int:
        return 0  # the copies arrive with the message
