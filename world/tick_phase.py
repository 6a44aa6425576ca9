"""Ticks that follow the odometry: the phase of a realtime world's clock locked to its bodies.

A world over ROS 2 takes each robot's newest odometry at its own tick. The robots (or a
simulator) publish on clocks the world does not share, so at a random phase an odometry waits
anything up to a period before the step that uses it, and that wait is part of every
command's delay. This keeps the world's period and moves its ticks (a phase, never the rate:
step k still comes one period after step k-1, so t_k = k dt holds for the robots) until each
comes `margin_s` after the newest odometry it uses.

The ticks never move more than half a period from start + k dt (any phase is within half a
period of them), so odometry at another rate than the world's, whose phase beats against the
ticks, cannot make the run's clock faster or slower by chasing it.

Pure: it is fed, per tick, how long before that tick the newest odometry it used arrived, and
says how much earlier the ticks from then on should come. The lag is taken modulo the period
(an odometry that came just after the tick shows as one that came almost a period before it,
i.e. the tick was a little early), and the median of the last `window` ticks is what is
corrected, so one late delivery or one slow wake-up does not move the clock; a correction
is at most `max_shift_fraction` of a period per tick: from the worst phase (half a period
off) the lock takes a few ticks (the median is of the ticks so far until the window is full:
the first odometries' waits count in a short run's latency).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

MARGIN_S = 0.002
"""How long after the newest odometry a tick should come [s]: the deliveries of one
simulator tick (one message per robot) spread over a millisecond or two here."""


def phase_error(lag_s: float, margin_s: float, period_s: float) -> float:
    """How much later than wanted the tick came [s], in [-period/2, period/2): the lag of the
    newest odometry behind the tick, less the margin, modulo the period."""
    return (lag_s - margin_s + period_s / 2.0) % period_s - period_s / 2.0


@dataclass
class TickPhase:
    period_s: float
    margin_s: float = MARGIN_S
    window: int = 9
    gain: float = 0.5
    max_shift_fraction: float = 0.25
    errors: deque[float] = field(default_factory=deque)
    shifted_s: float = 0.0
    """The sum of every shift so far [s] (how far the ticks moved earlier)."""

    def observe(self, lag_s: float | None) -> float:
        """How much earlier [s] (negative: later) the next ticks should come, given how long
        before this tick its newest odometry arrived (None: no odometry was used: no change)."""
        if lag_s is None or not math.isfinite(lag_s):
            return 0.0
        self.errors.append(phase_error(lag_s, self.margin_s, self.period_s))
        if len(self.errors) > self.window:
            self.errors.popleft()
        ordered = sorted(self.errors)
        median = ordered[len(ordered) // 2]
        bound = self.max_shift_fraction * self.period_s
        shift = max(-bound, min(bound, self.gain * median))
        # within half a period of start + k dt: odometry at another rate than the world's
        # (beating phases) must not make the ticks chase it, the run's clock faster or slower
        half = self.period_s / 2.0
        shift = max(-half - self.shifted_s, min(half - self.shifted_s, shift))
        # the lags measured so far, as the moved ticks would have seen them
        self.errors = deque(phase_error(e - shift + self.margin_s, self.margin_s,
                                        self.period_s) for e in self.errors)
        self.shifted_s += shift
        return shift
