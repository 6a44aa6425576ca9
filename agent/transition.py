"""The smooth task transition h(t) (paper Sec. 4; docs/decisions.md D4).

The transition is driven by a phase tau in [0, 1] that rises at 1/t_d while the avoidance task
is wanted and falls at 1/t_d while it is not; h = (1 - cos(pi tau))/2. Because a reversal
continues from the current tau, h is continuous whatever the sensing does, and it takes exactly
t_d to go from 0 to 1. `agent.control_law.robot_command` inlines these two formulas (it must not
call other functions, to stay compilable); a test checks that both agree.
"""

from __future__ import annotations

import math


def advance(tau: float, wanted: bool, ramp_rate: float) -> float:
    """Phase after one step; ramp_rate = dt / t_d."""
    tau = tau + ramp_rate if wanted else tau - ramp_rate
    return min(max(tau, 0.0), 1.0)


def blend(tau: float) -> float:
    """h = (1 - cos(pi tau)) / 2: 0 at tau = 0, 1 at tau = 1, zero slope at both ends."""
    return 0.5 * (1.0 - math.cos(math.pi * tau))
