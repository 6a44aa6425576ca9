"""Unicycle kinematics (eq. 1), integrated exactly for constant (v, omega) over dt.

With constant inputs the robot moves on a circular arc; the chord form
    x' = x + v dt sinc(omega dt / 2) cos(theta + omega dt / 2)
    y' = y + v dt sinc(omega dt / 2) sin(theta + omega dt / 2)
    theta' = theta + omega dt,     sinc(a) = sin(a) / a
is exact and has no singularity at omega = 0. Scalar functions using only `math`, so the world
process can run them as Python and the reference run compiled (see model.law). The
control point (eq. 2) is `protocol.rules.control_point`, shared with the robots.
"""

from __future__ import annotations

import math

from protocol.rules.control_point import control_point  # noqa: F401  (the world's, kept here by name)


def saturate(v: float, omega: float, v_max: float, omega_max: float) -> tuple[float, float]:
    """Clip commands to actuator limits [m/s], [rad/s]; pass math.inf for no limit."""
    if v > v_max:
        v = v_max
    elif v < -v_max:
        v = -v_max
    if omega > omega_max:
        omega = omega_max
    elif omega < -omega_max:
        omega = -omega_max
    return v, omega


def integrate(x: float, y: float, theta: float, v: float, omega: float, dt: float
              ) -> tuple[float, float, float]:
    """Pose (x [m], y [m], theta [rad]) after dt [s] with constant v [m/s], omega [rad/s]."""
    half_turn = 0.5 * omega * dt
    chord = v * dt
    if half_turn != 0.0:
        chord = chord * math.sin(half_turn) / half_turn
    heading = theta + half_turn
    return x + chord * math.cos(heading), y + chord * math.sin(heading), theta + omega * dt

