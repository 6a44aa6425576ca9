"""Who owns the robots' bodies: the world's one step, over two backends.

The world's step is the same whatever moves the robots (`world.process.World.loop`): measure
the poses, sense, collect the commands, apply them. `Bodies` is the part that differs:

- `SimulatedBodies`: the world integrates the unicycles itself (the compiled kernel); the pose
  of step k is the one it integrated, so `measure` has nothing to do;
- `ros2.bodies.Ros2Bodies`: real robots, or a simulator, over ROS 2: the pose of step k is
  each robot's newest odometry (in lockstep: the odometry stamped k), and applying a command
  is publishing it as the robot's velocity command.

The world keeps its pose array, its recorder and its clocks; a backend only fills the pose in
and takes the saturated commands out.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from model import compiled
from model.bodies import Measured


class Bodies(Protocol):
    name: str

    def unheard(self) -> list[str]:
        """Before the start: where the bodies not heard from yet should speak (the run starts
        once none is left)."""
        ...

    def silence(self, i: int) -> str:
        """Why robot i's body counts as lost (`Measured.silent`)."""
        ...

    def readings(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """The bodies' own obstacle readings (offset_robot [N,2], inside, sigma, valid [N]),
        or None: the world senses the scenario's obstacles at the poses."""
        ...

    def measure(self, k: int, pose: np.ndarray, lockstep: bool, live: Callable[[int], bool],
                idle: Callable[[], None]) -> Measured:
        """Step k's pose of every live body into `pose` [N,3]; in lockstep, waits (calling
        `idle()`) until each has one for step k."""
        ...

    def apply(self, k: int, pose: np.ndarray, commands: np.ndarray,
              limits: tuple[float, float], dt: float, applied: np.ndarray) -> None:
        """Saturate `commands` [N,2] of step k into `applied` and carry them out."""
        ...

    def send_now(self, k: int, i: int, v: float, omega: float,
                 limits: tuple[float, float]) -> None:
        """Robot i's command of step k, ahead of `apply` (which then leaves it out): for
        bodies that move by themselves; the world's own bodies move at `apply` only."""
        ...

    def stop_all(self) -> None:
        """Every body told to stand still (the end of a run, whatever ended it)."""
        ...

    def close(self) -> None: ...

    def stats(self) -> dict[str, Any]: ...


class SimulatedBodies:
    """The world's own unicycles (ground truth; the `fleet sim` kinematics)."""

    name = "simulated"

    def unheard(self) -> list[str]:
        return []

    def silence(self, i: int) -> str:
        raise AssertionError("a simulated body is never silent")

    def readings(self) -> None:
        return None

    def measure(self, k: int, pose: np.ndarray, lockstep: bool, live: Callable[[int], bool],
                idle: Callable[[], None]) -> Measured:
        return Measured()

    def apply(self, k: int, pose: np.ndarray, commands: np.ndarray,
              limits: tuple[float, float], dt: float, applied: np.ndarray) -> None:
        compiled.move_all(pose, commands, *limits, dt, applied)

    def send_now(self, k: int, i: int, v: float, omega: float,
                 limits: tuple[float, float]) -> None:
        pass

    def stop_all(self) -> None:
        pass

    def close(self) -> None:
        pass

    def stats(self) -> dict[str, Any]:
        return {}
