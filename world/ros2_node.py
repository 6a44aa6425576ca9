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
