"""An rclpy node of our own, spun in a thread of its own, for the ROS 2 world and
`fleet ros2-sim` (and nothing else imports rclpy).

rclpy is the optional extra `[ros2]`: `ros2_missing()` says, in one line, what is not installed,
before anything starts. The node has its own context (the domain id given, or the
environment's `ROS_DOMAIN_ID`) and leaves the process's signals alone: the fleet's processes
handle SIGINT and SIGTERM themselves (every end of a run stops the robots first).
"""

from __future__ import annotations

import importlib.util
import re
import threading
from typing import Any

from protocol.scenario.spec import Ros2Spec
from world.ros2_frames import quaternion_of_yaw, stamp_of_step

EXTRA_HINT = "pip install -e '.[ros2]' (ROS 2's Python packages from PyPI)"
_NEEDED = ("rclpy", "geometry_msgs", "nav_msgs", "sensor_msgs", "visualization_msgs")
BASE_FRAME = "base_footprint"
"""The child frame of a robot's odometry and the frame of its velocity commands (REP-120)."""


def ros2_missing() -> str | None:
    """None if the ROS 2 packages import, else one line naming the extra to install."""
    absent = [name for name in _NEEDED if _absent(name)]
    if absent:
        return f"ROS 2 is not installed here (no {', '.join(absent)}): {EXTRA_HINT}"
    return None


def _absent(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is None
    except ValueError:           # in sys.modules as None: blocked
        return True


def node_name(prefix: str, run: str) -> str:
    """A valid ROS 2 node name from a prefix and a run id."""
    return re.sub(r"[^A-Za-z0-9_]", "_", f"{prefix}_{run}")[:200]


def qos(spec: Ros2Spec) -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    reliability = (ReliabilityPolicy.RELIABLE if spec.reliability == "reliable"
                   else ReliabilityPolicy.BEST_EFFORT)
    return QoSProfile(depth=spec.depth, history=HistoryPolicy.KEEP_LAST,
                      reliability=reliability, durability=DurabilityPolicy.VOLATILE)


class Ros2Node:
    """rclpy's context, one node and an executor spinning it in a daemon thread."""

    def __init__(self, name: str, domain_id: int | None) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, name="ros2", daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException, ShutdownException
        try:
            self.executor.spin()
        except (ExternalShutdownException, ShutdownException):
            pass

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()
        self.thread.join(timeout=2.0)


def command_message(kind: str, v: float, omega: float, stamp: tuple[int, int]) -> Any:
    """A `geometry_msgs/Twist` or `TwistStamped` (in the robot's frame, stamped) of (v, omega)."""
    from geometry_msgs.msg import Twist, TwistStamped
    twist = Twist()
    twist.linear.x, twist.angular.z = float(v), float(omega)
    if kind == "Twist":
        return twist
    msg = TwistStamped()
    msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
    msg.header.frame_id = BASE_FRAME
    msg.twist = twist
    return msg


def command_of(msg: Any) -> tuple[float, float, tuple[int, int] | None]:
    """(v, omega, stamp or None) of a Twist or TwistStamped."""
    if hasattr(msg, "header"):
        return msg.twist.linear.x, msg.twist.angular.z, (msg.header.stamp.sec,
                                                          msg.header.stamp.nanosec)
    return msg.linear.x, msg.angular.z, None


def odometry_message(x: float, y: float, theta: float, v: float, omega: float, frame: str,
                     k: int, dt: float) -> Any:
    """A `nav_msgs/Odometry` of a pose in `frame` and its body-frame twist, stamped k dt."""
    from nav_msgs.msg import Odometry
    msg = Odometry()
    msg.header.stamp.sec, msg.header.stamp.nanosec = stamp_of_step(k, dt)
    msg.header.frame_id = frame
    msg.child_frame_id = BASE_FRAME
    position, orientation = msg.pose.pose.position, msg.pose.pose.orientation
    position.x, position.y = float(x), float(y)
    orientation.x, orientation.y, orientation.z, orientation.w = quaternion_of_yaw(theta)
    msg.twist.twist.linear.x, msg.twist.twist.angular.z = float(v), float(omega)
    return msg


def pose_of(msg: Any) -> tuple[float, float, float, float, float, float, tuple[int, int]]:
    """(x, y, qx, qy, qz, qw, stamp) of an Odometry."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    return p.x, p.y, q.x, q.y, q.z, q.w, (msg.header.stamp.sec, msg.header.stamp.nanosec)

