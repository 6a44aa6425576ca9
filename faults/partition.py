"""Partition: named groups that cannot hear each other (both directions)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from faults.base import DELIVER, Delivery, Link, register

DROP = Delivery(drop=True)


@register
@dataclass(frozen=True)
class Partition:
    name: ClassVar[str] = "partition"
    groups: tuple[tuple[str, ...], ...] = ()
    """Process ids per group (`world` may be in one). Ids in no group hear everyone."""
    seed: int = 0

    def __post_init__(self) -> None:
        seen: dict[str, int] = {}
        groups = tuple(tuple(g) for g in self.groups)
        object.__setattr__(self, "groups", groups)
        for k, group in enumerate(groups):
            for member in group:
                if member in seen:
                    raise ValueError(f"{member!r} is in partition groups {seen[member]} and {k}")
                seen[member] = k
        object.__setattr__(self, "_group_of", seen)

    def decide(self, link: Link, seq: int, step: int) -> Delivery:
        group_of: dict[str, int] = self._group_of  # type: ignore[attr-defined]
        a, b = group_of.get(link.sender), group_of.get(link.receiver)
        return DROP if a is not None and b is not None and a != b else DELIVER

    def horizon_steps(self, dt: float) -> int:
        return 0  # drops, never delays
