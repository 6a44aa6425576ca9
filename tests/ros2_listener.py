"""An independent ROS 2 subscriber for the tests: every velocity command a scenario's robots are
sent, one JSON line each on stdout as it comes ({"robot", "v", "omega", "step", "t"}: t on the
machine's monotonic clock, which every network namespace shares). It prints `listening` once
it has subscribed. Run it where the fleet runs (the same network namespace and domain id).

    python tests/ros2_listener.py CONFIG
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocol.scenario.loading import load_scenario  # noqa: E402
from protocol.scenario.sections.ros2 import ros2_of  # noqa: E402
from world.ros2_frames import step_of_stamp  # noqa: E402
from world.ros2_node import Ros2Node, command_of, qos  # noqa: E402


def main() -> int:
    from geometry_msgs.msg import Twist, TwistStamped
    s = load_scenario(sys.argv[1])
    spec = ros2_of(s)
    ros = Ros2Node("test_listener", spec.domain_id)
    lock = threading.Lock()

    def heard(rid: str, msg) -> None:
        v, omega, stamp = command_of(msg)
        line = {"robot": rid, "v": v, "omega": omega, "t": time.monotonic(),
                "step": None if stamp is None else step_of_stamp(*stamp, s.dt)}
        with lock:
            print(json.dumps(line), flush=True)
    for rid, robot in spec.robots:
        kind = TwistStamped if robot.cmd_vel_type == "TwistStamped" else Twist
        ros.node.create_subscription(kind, robot.cmd_vel_topic,
                                     lambda msg, rid=rid: heard(rid, msg), qos(spec))
    print("listening", flush=True)
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    done.wait()
    ros.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
