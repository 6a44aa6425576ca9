"""How a robot's links fare, as it reports them in every command (the dashboard draws them)
and in its statistics: the age of each message it took, and per neighbour moving averages of
the age of its states and of how often the state used was older than the sensing."""

from __future__ import annotations

from typing import Any

from protocol.shell import percentile

LINK_SMOOTHING = 0.1
"""Weight of the newest sample in the per-neighbour moving averages (about 10 samples)."""


class LinkHealth:
    def __init__(self, slot: dict[str, int]) -> None:
        self.slot = slot
        """Each neighbour's index in the averages."""
        self.ages: list[float] = []
        self.age_ms = [0.0] * len(slot)
        self.stale = [0.0] * len(slot)

    def message(self, age: float, sender: str | None = None) -> None:
        """A message `age` seconds after it was sent (a neighbour's state: `sender`)."""
        self.ages.append(age)
        if sender is not None:
            slot = self.slot[sender]
            self.age_ms[slot] += LINK_SMOOTHING * (age * 1e3 - self.age_ms[slot])

    def used(self, sender: str, stale: bool) -> None:
        """The law used `sender`'s state, older than the sensing if `stale`."""
        slot = self.slot[sender]
        self.stale[slot] += LINK_SMOOTHING * ((1.0 if stale else 0.0) - self.stale[slot])

    def age_percentiles_ms(self) -> dict[str, Any]:
        ages = sorted(self.ages) or [0.0]
        return {"p50": percentile(ages, 50) * 1e3, "p99": percentile(ages, 99) * 1e3}
