"""Unicycle kinematics (eq. 1), integrated exactly for constant (v, omega) over dt.

With constant inputs the robot moves on a circular arc; the chord form
    x' = x + v dt sinc(omega dt / 2) cos(theta + omega dt / 2)
    y' = y + v dt sinc(omega dt / 2) sin(theta + omega dt / 2)
    theta' = theta + omega dt
is exact and has no singularity at omega = 0 (np.sinc(x) = sin(pi x) / (pi x)).
"""

from __future__ import annotations

import numpy as np


def saturate(v: np.ndarray, omega: np.ndarray, v_max: float | None, omega_max: float | None
             ) -> tuple[np.ndarray, np.ndarray]:
    """Clip commands to actuator limits [m/s], [rad/s]; None means unlimited."""
    if v_max is not None:
        v = np.clip(v, -v_max, v_max)
    if omega_max is not None:
        omega = np.clip(omega, -omega_max, omega_max)
    return v, omega


def integrate(pose: np.ndarray, v: np.ndarray, omega: np.ndarray, dt: float) -> np.ndarray:
    """pose [N,3] (x [m], y [m], theta [rad]) after dt [s] with constant v [N], omega [N]."""
    half_turn = 0.5 * omega * dt
    chord = v * dt * np.sinc(half_turn / np.pi)
    heading = pose[:, 2] + half_turn
    out = np.empty_like(pose)
    out[:, 0] = pose[:, 0] + chord * np.cos(heading)
    out[:, 1] = pose[:, 1] + chord * np.sin(heading)
    out[:, 2] = pose[:, 2] + omega * dt
    return out
