"""Pure conversions between the world's numbers and ROS 2 messages' fields (no rclpy here).

- A pose (x, y, theta) travels as a position and a unit quaternion about z (REP-103: x
  forward, z up, theta counter-clockwise): q = (0, 0, sin(theta/2), cos(theta/2)).
- Yaw read back is wrapped to (-pi, pi]; `unwrapped_yaw` puts it next to the previous one, so
  a recorded heading stays continuous (odometry of a real robot wraps, the world's does not).
- Lockstep stamps carry the step: stamp = k dt as (sec, nanosec), read back by rounding.
"""

from __future__ import annotations

import math

NANOSECONDS = 1_000_000_000


def quaternion_of_yaw(theta: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by theta about z."""
    return 0.0, 0.0, math.sin(theta / 2), math.cos(theta / 2)


def yaw_of_quaternion(x: float, y: float, z: float, w: float) -> float:
    """The heading of a rotation (its yaw, ZYX convention), in (-pi, pi]; any unit quaternion,
    not only one about z."""
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def unwrapped_yaw(yaw: float, previous: float) -> float:
    """`yaw` plus the multiple of 2 pi that puts it within pi of `previous`."""
    return previous + math.remainder(yaw - previous, 2 * math.pi)


def stamp_of_step(k: int, dt: float) -> tuple[int, int]:
    """(sec, nanosec) of the time k dt, as a header stamp carries it."""
    total = round(k * dt * NANOSECONDS)
    return total // NANOSECONDS, total % NANOSECONDS


def step_of_stamp(sec: int, nanosec: int, dt: float) -> int:
    """The step whose time a stamp carries (`stamp_of_step`'s inverse)."""
    return round((sec * NANOSECONDS + nanosec) / (dt * NANOSECONDS))


def odometry_problem(x: float, y: float, qx: float, qy: float, qz: float, qw: float,
                     bound: float) -> str | None:
    """Why an odometry's pose must not be used (None if it may): a number that is not finite,
    a position farther than `bound` from the frame's origin, or no rotation quaternion."""
    values = (x, y, qx, qy, qz, qw)
    if not all(math.isfinite(v) for v in values):
        return "not finite"
    if math.hypot(x, y) > bound:
        return f"out of the frame (farther than {bound:g} m from its origin)"
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if not 0.5 < norm < 1.5:
        return f"not a rotation (quaternion of norm {norm:.3g})"
    return None



def to_fleet_frame(origin: tuple[float, float, float], x: float, y: float, yaw: float
                   ) -> tuple[float, float, float]:
    """A pose in a robot's odometry frame, in the fleet's frame (`origin`: the odometry
    frame's origin there)."""
    ox, oy, otheta = origin
    c, s = math.cos(otheta), math.sin(otheta)
    return ox + c * x - s * y, oy + s * x + c * y, otheta + yaw


def to_odometry_frame(origin: tuple[float, float, float], x: float, y: float, theta: float
                      ) -> tuple[float, float, float]:
    """`to_fleet_frame`'s inverse: a fleet-frame pose in the robot's odometry frame."""
    ox, oy, otheta = origin
    c, s = math.cos(otheta), math.sin(otheta)
    dx, dy = x - ox, y - oy
    return c * dx + s * dy, -s * dx + c * dy, theta - otheta
