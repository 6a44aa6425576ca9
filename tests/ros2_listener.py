"""An independent ROS 2 subscriber for the tests, one JSON line per message on stdout as it
comes. It prints `listening` once it has subscribed, and runs until SIGINT or SIGTERM. Run it
where the fleet runs (the same network namespace and domain id).

    python tests/ros2_listener.py CONFIG commands   every velocity command the robots are sent:
        {"robot", "v", "omega", "step", "t"} (t on the machine's monotonic clock, which every
        network namespace shares)
    python tests/ros2_listener.py CONFIG fleet      what `--ros2-publish` sends under /fleet:
        {"topic", ...the fields a test checks}
    python tests/ros2_listener.py CONFIG rviz FILE  every topic the RViz configuration FILE
        names, with the message type its display takes: {"topic", "frames"} (each frame id
        the message carries: its header's, its poses' or markers')
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any, Callable

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocol.scenario.loading import load_scenario  # noqa: E402
from protocol.scenario.sections.ros2 import ros2_of  # noqa: E402
from ros2.frames import step_of_stamp, yaw_of_quaternion  # noqa: E402
from ros2.node import Ros2Node, qos  # noqa: E402


def command_of(msg: Any) -> tuple[float, float, tuple[int, int] | None]:
    """(v, omega, stamp or None) of a Twist or TwistStamped, read as rclpy messages (not as
    the world's own bytes: this listener is the independent side)."""
    if hasattr(msg, "header"):
        return msg.twist.linear.x, msg.twist.angular.z, (msg.header.stamp.sec,
                                                          msg.header.stamp.nanosec)
    return msg.linear.x, msg.angular.z, None


def listen_to_commands(node: Any, s: Any, spec: Any, say: Callable[[dict], None]) -> None:
    from geometry_msgs.msg import Twist, TwistStamped

    def heard(rid: str, msg) -> None:
        v, omega, stamp = command_of(msg)
        say({"robot": rid, "v": v, "omega": omega, "t": time.monotonic(),
             "step": None if stamp is None else step_of_stamp(*stamp, s.dt)})
    for rid, robot in spec.robots:
        kind = TwistStamped if robot.cmd_vel_type == "TwistStamped" else Twist
        node.create_subscription(kind, robot.cmd_vel_topic,
                                 lambda msg, rid=rid: heard(rid, msg), qos(spec))


def listen_to_fleet(node: Any, s: Any, spec: Any, say: Callable[[dict], None]) -> None:
    from geometry_msgs.msg import PointStamped
    from nav_msgs.msg import Odometry, Path as RosPath
    from visualization_msgs.msg import MarkerArray

    def odometry(topic: str, m) -> None:
        p, q = m.pose.pose.position, m.pose.pose.orientation
        say({"topic": topic, "frame": m.header.frame_id, "x": p.x, "y": p.y,
             "yaw": yaw_of_quaternion(q.x, q.y, q.z, q.w)})

    def point(topic: str, m) -> None:
        say({"topic": topic, "frame": m.header.frame_id, "x": m.point.x, "y": m.point.y})

    def path(m) -> None:
        last = m.poses[-1].pose.position if m.poses else None
        say({"topic": "/fleet/reference", "frame": m.header.frame_id, "poses": len(m.poses),
             "last": None if last is None else [last.x, last.y]})

    def markers(m) -> None:
        count = Counter(marker.ns for marker in m.markers)
        graph = [len(marker.points) for marker in m.markers if marker.ns == "graph"]
        frames = sorted({marker.header.frame_id for marker in m.markers})
        say({"topic": "/fleet/markers", "count": dict(count), "graph_points": graph,
             "frames": frames})
    profile = qos(spec)
    for rid in s.robot_ids:
        topic = f"/fleet/{rid}/odom"
        node.create_subscription(Odometry, topic, lambda m, t=topic: odometry(t, m), profile)
        for name in ("control_point", "virtual_agent"):
            topic = f"/fleet/{rid}/{name}"
            node.create_subscription(PointStamped, topic, lambda m, t=topic: point(t, m), profile)
    node.create_subscription(RosPath, "/fleet/reference", path, profile)
    node.create_subscription(MarkerArray, "/fleet/markers", markers, profile)


RVIZ_TYPES = {"rviz_default_plugins/Odometry": ("nav_msgs.msg", "Odometry"),
              "rviz_default_plugins/PointStamped": ("geometry_msgs.msg", "PointStamped"),
              "rviz_default_plugins/Path": ("nav_msgs.msg", "Path"),
              "rviz_default_plugins/MarkerArray": ("visualization_msgs.msg", "MarkerArray")}
"""The message type each display class of the RViz configuration subscribes with."""


def listen_to_rviz(path: str) -> Callable[[Any, Any, Any, Callable[[dict], None]], None]:
    def listen(node: Any, s: Any, spec: Any, say: Callable[[dict], None]) -> None:
        import importlib

        import yaml

        def frames(m) -> list[str]:
            inner = [p.header.frame_id for p in getattr(m, "poses", [])] + \
                [marker.header.frame_id for marker in getattr(m, "markers", [])]
            return sorted({*inner, *([m.header.frame_id] if hasattr(m, "header") else [])})

        def displays(items: list[dict]) -> list[dict]:
            return [d for item in items for d in [item, *displays(item.get("Displays", []))]]
        config = yaml.safe_load(Path(path).read_text())
        for d in displays(config["Visualization Manager"]["Displays"]):
            if "Topic" not in d:
                continue
            module, name = RVIZ_TYPES[d["Class"]]
            kind = getattr(importlib.import_module(module), name)
            topic = d["Topic"]["Value"]
            node.create_subscription(
                kind, topic, lambda m, t=topic: say({"topic": t, "frames": frames(m)}),
                qos(spec))
    return listen


def main() -> int:
    s = load_scenario(sys.argv[1])
    listen = listen_to_rviz(sys.argv[3]) if sys.argv[2] == "rviz" else \
        {"commands": listen_to_commands, "fleet": listen_to_fleet}[sys.argv[2]]
    spec = ros2_of(s)
    ros = Ros2Node("test_listener", spec.domain_id)
    lock = threading.Lock()

    def say(line: dict) -> None:
        with lock:
            print(json.dumps(line), flush=True)
    listen(ros.node, s, spec, say)
    print("listening", flush=True)
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    done.wait()
    ros.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
