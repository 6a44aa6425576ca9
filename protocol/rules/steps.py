"""Scenario times to steps: a process event, a recorded instant or a duration lands on the step
whose time t_k = k dt is nearest (half-way rounds to even, as `round` does).

One function so that the world, the nemesis and the in-process engine pick the same step for
the same event: a one-step disagreement would break the fleet's bit-for-bit equality."""

from __future__ import annotations


def step_of(t: float, dt: float) -> int:
    """The step nearest to time t [s] with period dt [s]."""
    return int(round(t / dt))
