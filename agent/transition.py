"""The smooth task transition h(t) (paper Sec. 4, PAPER-NOTES 4).

The transition is driven by a phase tau in [0, 1] that rises at 1/t_d while the avoidance task
is wanted and falls at 1/t_d while it is not; h = (1 - cos(pi tau))/2. Because a reversal
continues from the current tau, h is continuous whatever the sensing does, and it takes exactly
t_d to go from 0 to 1. Arrays of shape [B] (one entry per robot).
"""

from __future__ import annotations

import numpy as np


def advance(tau: np.ndarray, wanted: np.ndarray, dt: float, transition_time: float) -> np.ndarray:
    """Phase after one sampling period dt [s]; `wanted` is a boolean array."""
    rate = dt / transition_time
    return np.clip(tau + np.where(wanted, rate, -rate), 0.0, 1.0)


def blend(tau: np.ndarray) -> np.ndarray:
    """h = (1 - cos(pi tau)) / 2: 0 at tau = 0, 1 at tau = 1, zero slope at both ends."""
    return 0.5 * (1.0 - np.cos(np.pi * tau))
