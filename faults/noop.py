"""The no-op fault: every message is delivered untouched (a baseline and a test of the receiving stage)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from faults.base import DELIVER, Delivery, Link, register


@register
@dataclass(frozen=True)
class NoFault:
    name: ClassVar[str] = "noop"
    seed: int = 0

    def decide(self, link: Link, seq: int, step: int) -> Delivery:
        return DELIVER

    def horizon_steps(self, dt: float) -> int:
        return 0  # delivers everything on time
