"""The fleet seen from ROS 2 (`--ros2-publish`): what RViz or Foxglove needs to show a run, all in
the scenario's `ros2.frame`, with no configuration beyond that frame.

    /fleet/<id>/odom            nav_msgs/Odometry        the body's pose and applied command
    /fleet/<id>/control_point   geometry_msgs/PointStamped   alpha (eq. 2)
    /fleet/<id>/virtual_agent   geometry_msgs/PointStamped   alpha_v = alpha - z
    /fleet/reference            nav_msgs/Path            m(t) so far
    /fleet/markers              visualization_msgs/MarkerArray
        ns obstacles            each obstacle (a cylinder, or a polygon's outline)
        ns obstacle_security    each obstacle's security region's outline (sigma)
        ns robots               each body (a cylinder of robot_radius)
        ns robot_security       each control point's security circle
        ns graph                the communication graph's edges, between control points

`FleetPublisher.publish` sends one step; `publish_run` a finished run at its recorded rate or
faster (`fleet replay --ros2-publish`, `fleet sim --ros2-publish`). RViz shows it all with
`configs/rviz/fleet.rviz` (`fleet rviz`: `ros2.rviz`); no TF is sent (no `tf2_msgs` wheel on
PyPI), and none is needed: every message is stamped in the fixed frame.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from protocol.scenario.geometry import circle_outline, security_outline
from protocol.scenario.spec import CircleObstacle, Scenario

PREFIX = "/fleet"
PATH_POSES = 2000
"""The reference's path is thinned to at most this many poses."""
VIEWER_WAIT_S = 3.0
"""How long a publisher waits for discovery to match the viewers there are before it sends
(no viewer: it goes on after that)."""


class FleetPublisher:
    """The publishers of one run's view, on a node of its own (`ros2.node.Ros2Node`)."""

    def __init__(self, s: Scenario, node: Any) -> None:
        from geometry_msgs.msg import PointStamped
        from nav_msgs.msg import Odometry, Path
        from visualization_msgs.msg import MarkerArray
        from protocol.scenario.sections.ros2 import ros2_of
        from ros2.node import qos
        self.scenario = s
        self.spec = ros2_of(s)
        self.node = node
        self.frame = self.spec.frame
        profile = qos(self.spec)
        create = node.create_publisher
        self.odometry = [create(Odometry, f"{PREFIX}/{rid}/odom", profile) for rid in s.robot_ids]
        self.control_point = [create(PointStamped, f"{PREFIX}/{rid}/control_point", profile)
                              for rid in s.robot_ids]
        self.virtual_agent = [create(PointStamped, f"{PREFIX}/{rid}/virtual_agent", profile)
                              for rid in s.robot_ids]
        self.path = create(Path, f"{PREFIX}/reference", profile)
        self.markers = create(MarkerArray, f"{PREFIX}/markers", profile)
        self.edges = [(s.index_of(e.a), s.index_of(e.b)) for e in s.edges]
        self.offsets = np.array([r.z for r in s.robots], dtype=float)

    def matched(self) -> int:
        """How many of its publishers have a subscriber."""
        everyone = [*self.odometry, *self.control_point, *self.virtual_agent, self.path,
                    self.markers]
        return sum(p.get_subscription_count() > 0 for p in everyone)

    def wait_for_viewers(self, timeout: float, settled_s: float = 0.3) -> None:
        """Until discovery has matched what subscribes: the count of matched publishers has
        not grown for `settled_s` since the first match (none within `timeout`: go on)."""
        deadline = time.monotonic() + timeout
        count, since = 0, time.monotonic()
        while time.monotonic() < deadline:
            now_matched = self.matched()
            if now_matched != count:
                count, since = now_matched, time.monotonic()
            elif count and time.monotonic() - since >= settled_s:
                return
            time.sleep(0.02)

    def flush(self, timeout: float = 1.0) -> None:
        """Until what was published has been acknowledged (reliable QoS), at most `timeout`."""
        from rclpy.duration import Duration
        if self.spec.reliability == "reliable":
            self.markers.wait_for_all_acked(Duration(seconds=timeout))

    def publish(self, pose: np.ndarray, alpha: np.ndarray, applied: np.ndarray,
                reference: np.ndarray) -> None:
        """One step: pose [N,3], alpha [N,2], applied commands [N,2], m(t) so far [K,2]."""
        from geometry_msgs.msg import PointStamped
        from ros2 import cdr
        from ros2.frames import quaternion_of_yaw
        now = self.node.get_clock().now()
        stamp, seconds = now.to_msg(), now.seconds_nanoseconds()
        for i, rid in enumerate(self.scenario.robot_ids):
            x, y, theta = pose[i].tolist()
            self.odometry[i].publish(cdr.odometry(
                x, y, *quaternion_of_yaw(theta), *applied[i].tolist(), seconds, self.frame,
                f"{rid}/base_footprint"))
            for publisher, point in ((self.control_point[i], alpha[i]),
                                     (self.virtual_agent[i], alpha[i] - self.offsets[i])):
                p = PointStamped()
                p.header.stamp, p.header.frame_id = stamp, self.frame
                p.point.x, p.point.y = float(point[0]), float(point[1])
                publisher.publish(p)
        self.path.publish(self._path(reference, stamp))
        self.markers.publish(self._markers(pose, alpha, stamp))

    def _path(self, reference: np.ndarray, stamp: Any) -> Any:
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Path
        path = Path()
        path.header.stamp, path.header.frame_id = stamp, self.frame
        every = max(1, math.ceil(len(reference) / PATH_POSES))
        kept = list(reference[::every]) + ([reference[-1]] if (len(reference) - 1) % every else [])
        for x, y in kept:
            p = PoseStamped()
            p.header.stamp, p.header.frame_id = stamp, self.frame
            p.pose.position.x, p.pose.position.y = float(x), float(y)
            p.pose.orientation.w = 1.0
            path.poses.append(p)
        return path

    def _markers(self, pose: np.ndarray, alpha: np.ndarray, stamp: Any) -> Any:
        from visualization_msgs.msg import Marker, MarkerArray
        s = self.scenario
        markers: list[Any] = []

        def marker(ns: str, ident: int, kind: int, rgba: tuple[float, float, float, float]
                   ) -> Any:
            m = Marker()
            m.header.stamp, m.header.frame_id = stamp, self.frame
            m.ns, m.id, m.type, m.action = ns, ident, kind, Marker.ADD
            m.pose.orientation.w = 1.0
            m.color.r, m.color.g, m.color.b, m.color.a = rgba
            markers.append(m)
            return m

        def outline(m: Any, points: list[tuple[float, float]], width: float = 0.02) -> None:
            from geometry_msgs.msg import Point
            m.scale.x = width
            m.points = [Point(x=float(x), y=float(y), z=0.0) for x, y in points]

        for j, o in enumerate(s.obstacles):
            if isinstance(o, CircleObstacle):
                body = marker("obstacles", j, Marker.CYLINDER, (0.4, 0.4, 0.4, 1.0))
                body.pose.position.x, body.pose.position.y = o.center
                body.scale.x = body.scale.y = 2 * max(o.radius, 0.02)
                body.scale.z = 0.3
            else:
                outline(marker("obstacles", j, Marker.LINE_STRIP, (0.4, 0.4, 0.4, 1.0)),
                        [*o.vertices, o.vertices[0]], 0.04)
            outline(marker("obstacle_security", j, Marker.LINE_STRIP, (0.9, 0.5, 0.1, 0.8)),
                    security_outline(o))
        for i in range(len(s.robots)):
            body = marker("robots", i, Marker.CYLINDER, (0.1, 0.4, 0.9, 1.0))
            body.pose.position.x, body.pose.position.y = float(pose[i, 0]), float(pose[i, 1])
            body.scale.x = body.scale.y = 2 * s.robot_radius
            body.scale.z = 0.2
            outline(marker("robot_security", i, Marker.LINE_STRIP, (0.1, 0.7, 0.3, 0.6)),
                    circle_outline((float(alpha[i, 0]), float(alpha[i, 1])),
                                   s.robot_security_distance), 0.01)
        graph = marker("graph", 0, Marker.LINE_LIST, (0.6, 0.6, 0.6, 0.8))
        outline(graph, [tuple(alpha[i]) for edge in self.edges for i in edge], 0.01)
        array = MarkerArray()
        array.markers = markers
        return array


def publish_run(s: Scenario, arrays: dict[str, np.ndarray], speed: float,
                wait_for_viewer_s: float = VIEWER_WAIT_S, rate_hz: float = 20.0) -> int:
    """A finished run on ROS 2 at `speed` times its recorded rate, at most `rate_hz` steps a
    second of wall time; the steps' count published. Discovery takes a moment: it waits up to
    `wait_for_viewer_s` for the subscribers there are (RViz, Foxglove) to be matched first."""
    from protocol.scenario.sections.ros2 import ros2_of
    from ros2.node import Ros2Node, node_name
    ros = Ros2Node(node_name("fleet_publish", s.name), ros2_of(s).domain_id)
    try:
        publisher = FleetPublisher(s, ros.node)
        publisher.wait_for_viewers(wait_for_viewer_s)
        rows = len(arrays["pose"])
        every = max(1, math.ceil(speed / (s.dt * rate_hz)))      # steps skipped per message
        period = every * s.dt / speed
        started = time.monotonic()
        sent = 0
        for n, k in enumerate(list(range(0, rows, every)) + ([rows - 1] if (rows - 1) % every
                                                             else [])):
            wait = started + n * period - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            publisher.publish(arrays["pose"][k], arrays["alpha"][k], arrays["cmd_applied"][k],
                              arrays["reference"][:k + 1])
            sent += 1
        publisher.flush()                     # the last messages on their way out
        return sent
    finally:
        ros.close()


class LiveView:
    """`fleet run --ros2-publish`: the world's steps as they are done, at most `rate_hz` a
    second of wall time, on a node of its own."""

    def __init__(self, s: Scenario, run: str, rate_hz: float = 20.0) -> None:
        from protocol.scenario.sections.ros2 import ros2_of
        from ros2.node import Ros2Node, node_name
        self.ros = Ros2Node(node_name("fleet_view", run), ros2_of(s).domain_id)
        self.publisher = FleetPublisher(s, self.ros.node)
        self.publisher.wait_for_viewers(VIEWER_WAIT_S)   # before the run: its start is seen
        self.period = 1.0 / rate_hz
        self.due = 0.0

    def step(self, done: Any) -> None:
        """A sink of the world (`world.sinks.StepDone`: `k`, `pose`, `trajectory`), at most
        `rate_hz` times a second."""
        now = time.monotonic()
        if now < self.due:
            return
        self.due = now + self.period
        k, rows = done.k, done.trajectory
        self.publisher.publish(done.pose, rows.alpha[k], rows.cmd_applied[k],
                               rows.reference[:k + 1])

    def close(self) -> None:
        self.ros.close()
