"""An independent ROS 2 subscriber for the tests: what `--ros2-publish` sends under /fleet, one
JSON line per message on stdout ({"topic", ...the fields a test checks}). It prints `listening`
once it has subscribed. Run it where the publisher runs (the same namespace and domain id).

    python tests/ros2_reader.py CONFIG
"""

from __future__ import annotations

import json
import signal
import sys
import threading
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocol.scenario.loading import load_scenario  # noqa: E402
from protocol.scenario.sections.ros2 import ros2_of  # noqa: E402
from world.ros2_frames import yaw_of_quaternion  # noqa: E402
from world.ros2_node import Ros2Node, qos  # noqa: E402


def main() -> int:
    from geometry_msgs.msg import PointStamped
    from nav_msgs.msg import Odometry, Path as RosPath
    from visualization_msgs.msg import MarkerArray
    s = load_scenario(sys.argv[1])
    spec = ros2_of(s)
    ros = Ros2Node("test_reader", spec.domain_id)
    lock = threading.Lock()

    def say(line: dict) -> None:
        with lock:
            print(json.dumps(line), flush=True)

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
    node = ros.node
    for rid in s.robot_ids:
        topic = f"/fleet/{rid}/odom"
        node.create_subscription(Odometry, topic, lambda m, t=topic: odometry(t, m), profile)
        for name in ("control_point", "virtual_agent"):
            topic = f"/fleet/{rid}/{name}"
            node.create_subscription(PointStamped, topic, lambda m, t=topic: point(t, m), profile)
    node.create_subscription(RosPath, "/fleet/reference", path, profile)
    node.create_subscription(MarkerArray, "/fleet/markers", markers, profile)
    print("listening", flush=True)
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    done.wait()
    ros.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
