"""The world's record of a run: the trajectory arrays of `fleet sim`, filled row by row."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from protocol.rules.trajectory import ROW_KEYS, trajectory_arrays
from protocol.scenario.spec import Scenario


@dataclass
class Recorder:
    """The trajectory arrays of `fleet sim`, filled row by row: `cmd` is what each robot
    commanded, `cmd_applied` what the world integrated (delivered, loss policy, saturated)."""

    steps: int
    n: int
    pose: np.ndarray = field(init=False)
    alpha: np.ndarray = field(init=False)
    alpha_v: np.ndarray = field(init=False)
    alpha_dot: np.ndarray = field(init=False)
    cmd: np.ndarray = field(init=False)
    cmd_applied: np.ndarray = field(init=False)
    h: np.ndarray = field(init=False)
    clearance: np.ndarray = field(init=False)
    reference: np.ndarray = field(init=False)
    exact_rounds: np.ndarray = field(init=False)
    live: np.ndarray = field(init=False)
    rows: int = 0

    def __post_init__(self) -> None:
        t, n = self.steps, self.n
        self.pose = np.zeros((t, n, 3))
        self.alpha = np.zeros((t, n, 2))
        self.alpha_v = np.zeros((t, n, 2))
        self.alpha_dot = np.zeros((t, n, 2))
        self.cmd = np.zeros((t, n, 2))
        self.cmd_applied = np.zeros((t, n, 2))
        self.h = np.zeros((t, n))
        self.clearance = np.zeros((t, n))
        self.reference = np.zeros((t, 2))
        self.exact_rounds = np.ones(t, dtype=np.int64)
        self.live = np.ones((t, n), dtype=bool)

    def arrays(self, s: Scenario) -> dict[str, np.ndarray]:
        """The rows recorded so far, in the schema of `protocol.rules.trajectory`."""
        r = self.rows
        rows = {key: getattr(self, key)[:r] for key in ROW_KEYS}
        return trajectory_arrays(np.arange(r) * s.dt, s.robot_ids, rows)
