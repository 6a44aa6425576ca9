"""A run's trajectory: every recorded step's poses, control points, commands (as commanded
and as applied), transitions, clearances and who took part. One record for every engine:
`fleet sim`'s engine returns it whole, the world process fills one row by row
(`Trajectory.empty`), and both write `trajectory.npz` through `arrays()` in the schema of
`protocol.rules.trajectory`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from model.arrays import ScenarioArrays
from protocol.rules.trajectory import ROW_KEYS, trajectory_arrays


@dataclass
class Trajectory:
    t: np.ndarray
    """[T] s"""
    robots: tuple[str, ...]
    pose: np.ndarray
    """[T,N,3] wheel-axis centre x, y [m], heading [rad]"""
    alpha: np.ndarray
    """[T,N,2] control points [m]"""
    alpha_v: np.ndarray
    """[T,N,2] virtual agents [m]"""
    alpha_dot: np.ndarray
    """[T,N,2] commanded control-point velocities [m/s]"""
    cmd: np.ndarray
    """[T,N,2] commanded (v [m/s], omega [rad/s]): what each controller asked for at step k,
    before delivery and actuator limits"""
    cmd_applied: np.ndarray
    """[T,N,2] applied (v [m/s], omega [rad/s]): what the world integrated over step k, after
    the command links' faults, the loss policy and the actuator limits"""
    h: np.ndarray
    """[T,N] transition value used for the command"""
    clearance: np.ndarray
    """[T,N] ground-truth distance to the most urgent obstacle or robot minus its sigma [m]"""
    reference: np.ndarray
    """[T,2] m(t_k) [m]"""
    exact_rounds: np.ndarray
    """[T] exchange rounds used (1 with delayed neighbour velocities)"""
    live: np.ndarray
    """[T,N] bool: the robot took part in the step (False while lost: killed or frozen)"""
    wall_s: float
    """Wall-clock time spent stepping [s]"""
    compile_s: float = 0.0
    """Wall-clock time spent compiling (or loading) the numba kernels before stepping [s]"""
    record_every: int = 1
    """The arrays hold steps 0, K, 2K, ... (`simulate(record_every=K)`)"""
    running: Any = None
    """Every step's metric aggregates (`engine.metrics.RunningMetrics`), when the arrays hold
    only some steps"""
    rows: int | None = None
    """How many rows are recorded so far, for one filled row by row (`empty`); None: all"""
    true_clearance: bool = False
    """`clearance` is what the ideal sensing found at `pose` (an engine's run without faults
    or a range finder), which counting the collisions may rely on
    (`engine.metrics.contact_events`)"""

    @classmethod
    def empty(cls, arrays: ScenarioArrays, steps: int) -> "Trajectory":
        """A whole run's rows, zero, for the world process to fill row by row."""
        n = arrays.n
        return cls(np.arange(steps) * arrays.dt, arrays.ids, np.zeros((steps, n, 3)),
                   np.zeros((steps, n, 2)), np.zeros((steps, n, 2)), np.zeros((steps, n, 2)),
                   np.zeros((steps, n, 2)), np.zeros((steps, n, 2)), np.zeros((steps, n)),
                   np.zeros((steps, n)), np.zeros((steps, 2)), np.ones(steps, dtype=np.int64),
                   np.ones((steps, n), dtype=bool), 0.0, rows=0)

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays of `trajectory.npz` (`protocol.rules.trajectory`): the rows recorded."""
        r = len(self.t) if self.rows is None else self.rows
        return trajectory_arrays(self.t[:r], self.robots,
                                 {key: getattr(self, key)[:r] for key in ROW_KEYS})
