"""Stale neighbour velocity: a robot uses a neighbour's velocity from k steps before.

The paper assumes one step (the velocity computed one sampling period earlier); this makes the
age a knob. Applies to `state` links only."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from faults.base import DELIVER, Delivery, Link, register


@register
@dataclass(frozen=True)
class StaleVelocity:
    name: ClassVar[str] = "stale_velocity"
    steps: int = 1
    """Age of the neighbour velocity used, in steps beyond the paper's one."""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.steps < 0:
            raise ValueError(f"steps must be >= 0, got {self.steps}")

    def decide(self, link: Link, seq: int, step: int) -> Delivery:
        return Delivery(velocity_age_steps=self.steps) if link.kind == "state" else DELIVER

    def horizon_steps(self, dt: float) -> int:
        return 0  # the message is on time; only the velocity it carries is old
