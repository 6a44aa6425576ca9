"""Ticks that follow the odometry: the phase of a realtime world's clock locked to its bodies.

A world over ROS 2 takes each robot's newest odometry at its own tick. The robots (or a
simulator) publish on clocks the world does not share, so at a random phase an odometry waits
anything up to a period before the step that uses it, and that wait is part of every
command's delay. This keeps the world's period and moves its ticks (a phase, never the rate:
step k still comes one period after step k-1, so t_k = k dt holds for the robots) until each
comes `margin_s` after the newest odometry it uses.

The ticks stay within `EARLIEST_FRACTION` of a period before start + k dt and
`LATEST_FRACTION` after it. The robots keep their own deadlines on that grid (each answers
by start + (k + 3/4) dt with the neighbours' states it has): a sensing that came more than a
quarter period early would fall in the previous period's window and be answered with stale
states at once, and one that comes s late leaves them 3/4 dt - s. So a phase outside the
bounds is followed only as far as they allow (the wait of an odometry is then shorter, not
gone), and odometry at another rate than the world's, whose phase beats against the ticks,
cannot make the run's clock faster or slower by chasing it.

Pure: it is fed, per tick, how long before that tick the newest odometry it used arrived, and
says how much earlier the ticks from then on should come. The lag is taken modulo the period
(an odometry that came just after the tick shows as one that came almost a period before it,
i.e. the tick was a little early), and the median of the last `window` ticks is what is
corrected, so one late delivery or one slow wake-up does not move the clock; a correction
is at most `max_shift_fraction` of a period per tick: the lock takes a few ticks (the median
is of the ticks so far until the window is full: the first odometries' waits count in a short
run's latency).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

MARGIN_S = 0.002
"""How long after the newest odometry a tick should come [s]: the deliveries of one
simulator tick (one message per robot) spread over a millisecond or two here."""
EARLIEST_FRACTION = 0.2
"""The ticks come at most this fraction of a period before start + k dt (a quarter would
reach the robots' previous deadline)."""
LATEST_FRACTION = 0.1
"""... and at most this fraction after it (the robots' window to answer shrinks by as much)."""


def phase_error(lag_s: float, margin_s: float, period_s: float) -> float:
    """How much later than wanted the tick came [s], in [-period/2, period/2): the lag of the
    newest odometry behind the tick, less the margin, modulo the period."""
    return _wrapped(lag_s - margin_s, period_s)


def _wrapped(offset_s: float, period_s: float) -> float:
    """`offset` modulo the period, in [-period/2, period/2)."""
    return (offset_s + period_s / 2.0) % period_s - period_s / 2.0


def reachable_shift(error_s: float, period_s: float, low_s: float, high_s: float) -> float:
    """The shift in [low, high] (earlier positive; the interval narrower than a period) that
    leaves the shortest wait after the odometry: `error` itself modulo the period if that is
    within reach, else `high`, the earliest allowed (the next odometry comes a period after
    the last, so any tick before the wanted one waits less the earlier it is)."""
    wanted = low_s + (error_s - low_s) % period_s
    return wanted if wanted <= high_s else high_s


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
        wanted = reachable_shift(ordered[len(ordered) // 2], self.period_s,
                                 -LATEST_FRACTION * self.period_s - self.shifted_s,
                                 EARLIEST_FRACTION * self.period_s - self.shifted_s)
        step = self.max_shift_fraction * self.period_s
        shift = max(-step, min(step, self.gain * wanted))
        # the lags measured so far, as the moved ticks would have seen them
        self.errors = deque(_wrapped(e - shift, self.period_s) for e in self.errors)
        self.shifted_s += shift
        return shift
