"""The scenario as the arrays a step works on, built once per run: who the robots are, their
formation offsets and start poses, the actuator limits, the neighbour table and the obstacles.

Every engine (`fleet sim`'s, the world process, `fleet ros2-sim`) and every view reads these
instead of rebuilding them from the scenario's robot list. Nothing writes them (the compiled
kernels take them as they are, so they are not flagged read-only): a run that moves the robots
copies `start_pose`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model.sensing import ObstacleField
from protocol.scenario.spec import Scenario


@dataclass(frozen=True)
class NeighbourTable:
    """Neighbour slots per robot in the scenario's robot order (what each agent subscribes to)."""

    index: np.ndarray
    """[N,S] int (unused slots repeat the robot's own index)"""
    weight: np.ndarray
    """[N,S] a_ij (0 in unused slots)"""
    count: np.ndarray
    """[N] int neighbours per robot"""

    @classmethod
    def from_scenario(cls, s: Scenario) -> "NeighbourTable":
        ids = s.robot_ids
        lists = [s.neighbours(r) for r in ids]
        width = max(1, max(len(nb) for nb in lists))
        index = np.tile(np.arange(len(ids))[:, None], (1, width))
        weight = np.zeros((len(ids), width))
        for i, nb in enumerate(lists):
            for slot, (other, w) in enumerate(nb):
                index[i, slot] = s.index_of(other)
                weight[i, slot] = w
        return cls((index), (weight),
                   (np.array([len(nb) for nb in lists], dtype=np.int64)))


@dataclass(frozen=True)
class ScenarioArrays:
    """The scenario's robots, limits and obstacles as arrays (`of`)."""

    ids: tuple[str, ...]
    index: dict[str, int]
    """Robot id -> its row in every [N, ...] array"""
    leader: int
    is_leader: np.ndarray
    """[N] bool"""
    z: np.ndarray
    """[N,2] formation offsets [m]"""
    start_pose: np.ndarray
    """[N,3] x, y [m], heading [rad] at t = 0"""
    limits: tuple[float, float]
    """(v_max [m/s], omega_max [rad/s]), math.inf where the scenario sets none"""
    dt: float
    control_point_distance: float
    robot_sigma: float
    """The security distance around another robot [m]"""
    field: ObstacleField
    neighbours: NeighbourTable

    @classmethod
    def of(cls, s: Scenario) -> "ScenarioArrays":
        ids = tuple(s.robot_ids)
        return cls(ids, {rid: i for i, rid in enumerate(ids)}, ids.index(s.leader),
                   (np.array([rid == s.leader for rid in ids])),
                   (np.array([r.z for r in s.robots], dtype=float)),
                   (np.array([r.pose for r in s.robots], dtype=float)),
                   (s.limits.v_max or math.inf, s.limits.omega_max or math.inf),
                   s.dt, s.control_point_distance, s.robot_security_distance,
                   ObstacleField.from_scenario(s), NeighbourTable.from_scenario(s))

    @property
    def n(self) -> int:
        return len(self.ids)

    @property
    def limits_array(self) -> np.ndarray:
        """[2] the limits as the compiled kernels take them."""
        return np.array(self.limits)
