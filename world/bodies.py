"""Who owns the robots' bodies: the world's one step, over two backends.

The world's step is the same whatever moves the robots (`world.process.World.loop`): measure
the poses, sense, collect the commands, apply them. `Bodies` is the part that differs:

- `SimulatedBodies`: the world integrates the unicycles itself (the compiled kernel); the pose
  of step k is the one it integrated, so `measure` has nothing to do;
- `ros2.bodies.Ros2Bodies`: real robots, or a simulator, over ROS 2: the pose of step k is
  each robot's newest odometry (in lockstep: the odometry stamped k), and applying a command
  is publishing it as the robot's velocity command.

The world keeps its pose array, its trajectory and its clocks; a backend only fills the pose in
and takes the saturated commands out.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from model import compiled
from model.bodies import Measured


class Bodies(Protocol):
    """Four things a world asks of whoever moves the robots."""

    def measure(self, k: int, pose: np.ndarray, lockstep: bool, live: Callable[[int], bool],
                idle: Callable[[], None]) -> Measured:
        """Step k's pose of every live body into `pose` [N,3] (in lockstep waiting, calling
        `idle()`, until each has one for step k), with the robots whose bodies went silent
        and why, and the bodies' own obstacle readings if they have them."""
        ...

    def apply(self, k: int, pose: np.ndarray, commands: np.ndarray,
              limits: tuple[float, float], dt: float, applied: np.ndarray | None,
              robots: tuple[int, ...] | None = None) -> None:
        """Saturate step k's `commands` [N,2] into `applied` and carry them out. With `robots`,
        only theirs, ahead of the step's own `apply` (which then leaves them out): for bodies
        that move by themselves; the world's own move at the step's `apply` only."""
        ...

    def stop(self, close: bool = False) -> None:
        """Every body told to stand still (the end of a run, whatever ended it); `close`:
        and let go of what reaches them."""
        ...

    def report(self) -> dict[str, Any]:
        """`name`, `unheard` (before the start: where the bodies not heard from yet should
        speak; the run starts once none is left) and the bodies' own counts."""
        ...


class SimulatedBodies:
    """The world's own unicycles (ground truth; the `fleet sim` kinematics): the pose of step k
    is the one they were moved to, so `measure` has nothing to do."""

    def measure(self, k: int, pose: np.ndarray, lockstep: bool, live: Callable[[int], bool],
                idle: Callable[[], None]) -> Measured:
        return Measured()

    def apply(self, k: int, pose: np.ndarray, commands: np.ndarray,
              limits: tuple[float, float], dt: float, applied: np.ndarray | None,
              robots: tuple[int, ...] | None = None) -> None:
        if robots is None:
            compiled.move_all(pose, commands, *limits, dt, applied)

    def stop(self, close: bool = False) -> None:
        """Simulated bodies stop with the world."""

    def report(self) -> dict[str, Any]:
        return {"name": "simulated", "unheard": []}
