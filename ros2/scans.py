"""The robots' own scans over ROS 2 (`ros2.sensing: scan`): each robot's newest
`sensor_msgs/LaserScan`, read into the one obstacle reading its controller takes (the scanned
point nearest its control point, with one security distance for all: a scan does not say what
a beam hit)."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

from protocol.scenario.spec import Scenario
from ros2.frames import step_of_stamp


class Scans:
    """Each robot's newest scan reading, when it came and the step its stamp carries. Shares
    the ROS 2 world's lock (its callbacks run on rclpy's thread)."""

    def __init__(self, s: Scenario, spec: Any, lock: threading.Lock, node: Any,
                 topics: list[str], heard: Callable[[], None]) -> None:
        """`topics`: each robot's scan topic, subscribed to with `ros2.sensing: scan`;
        `heard()`: called after each scan (the world may be waiting for one)."""
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import LaserScan
        n = len(topics)
        self.scenario, self.spec, self.lock, self.heard = s, spec, lock, heard
        self.topics = topics
        self.scanned: list[tuple[tuple[float, float], float, bool] | None] = [None] * n
        self.at = np.full(n, -math.inf)
        self.step = np.full(n, -1, dtype=np.int64)
        """The step each newest scan's stamp carries (lockstep waits for the step's)."""
        self.silent_since = np.full(n, -math.inf)
        """When the newest scan of each robot counted silent had come: back only with a newer."""
        self.count = 0
        self.stale = 0
        for i, topic in enumerate(topics if spec.sensing == "scan" else []):
            node.create_subscription(LaserScan, topic, partial(self._scan, i),   # best effort:
                                     qos_profile_sensor_data)             # a lidar's QoS

    def _scan(self, i: int, msg: Any) -> None:
        from model.sensing import scan_nearest
        sigma = self.spec.scan_sigma or self.scenario.robot_security_distance
        offset, sigma, valid, _ = scan_nearest(
            np.asarray(msg.ranges, dtype=float), msg.angle_min, msg.angle_increment,
            msg.range_min, msg.range_max, self.scenario.control_point_distance, sigma,
            self.spec.scan_offset)
        stamp = msg.header.stamp
        with self.lock:
            self.scanned[i] = (offset, sigma, valid)
            self.at[i] = time.monotonic()
            self.step[i] = step_of_stamp(stamp.sec, stamp.nanosec, self.scenario.dt)
            self.count += 1
        self.heard()

    def readings(self, lockstep: bool, max_age: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Each robot's newest scan reading; one older than `max_age` (or none yet) senses
        nothing (counted as `stale`). In lockstep the step has waited for each robot's scan of
        that step: wall time means nothing."""
        n = len(self.topics)
        offset, inside = np.zeros((n, 2)), np.zeros(n, dtype=bool)
        sigma, valid = np.zeros(n), np.zeros(n, dtype=bool)
        now = time.monotonic()
        with self.lock:
            for i, reading in enumerate(self.scanned):
                if reading is None or (not lockstep and now - self.at[i] > max_age):
                    self.stale += 1
                    continue
                offset[i], sigma[i], valid[i] = reading
        return offset, inside, sigma, valid
