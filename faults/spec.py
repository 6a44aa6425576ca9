"""Where and when a fault model acts, as a scenario lists it (its `faults:` section).

Fault code reads only this much of a scenario (`FaultPlan`), so faults/ imports nothing from
protocol/: the fault models are the ground floor, and the scenario schema builds on them (it
checks a fault's parameters with `faults.base.make` and keeps each fault as a `FaultSpec`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol


@dataclass(frozen=True)
class FaultSpec:
    """One fault model on a set of directed links, active over [start, stop) of sim time."""

    model: str
    """A registered fault model (see `faults`)."""
    params: tuple[tuple[str, Any], ...] = ()
    """Model parameters, sorted by name (units in their names)."""
    kinds: tuple[str, ...] = ("state", "cmd")
    """Link kinds it applies to."""
    senders: tuple[str, ...] = ()
    """Only links from these processes (empty: any)."""
    receivers: tuple[str, ...] = ()
    """Only links to these processes (empty: any)."""
    start: float = 0.0
    """[s]"""
    stop: float = math.inf
    """[s]"""


class FaultPlan(Protocol):
    """What the fault schedule reads of a run: its step, its seed and its faults (a
    `protocol.scenario.spec.Scenario` is one). Read-only properties, so a frozen dataclass
    matches."""

    @property
    def dt(self) -> float: ...

    @property
    def seed(self) -> int: ...

    @property
    def faults(self) -> tuple[FaultSpec, ...]: ...
