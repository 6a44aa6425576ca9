"""A foreign ROS 2 node for the tests: anyone on the domain, publishing on a robot's topics.
It prints `publishing` once it has matched a subscriber, and runs until SIGINT or SIGTERM.
Run it where the fleet runs (the same network namespace and domain id).

    python tests/ros2_intruder.py CONFIG ROBOT odometry X Y [SECONDS [FRAME_BYTES [HZ]]]
        nav_msgs/Odometry on ROBOT's odometry topic at 100 Hz (or HZ), pose (X, Y), stamped
        with the clock (or SECONDS since the epoch, if not 'now'), frame `odom` (or
        FRAME_BYTES of 'x')
    python tests/ros2_intruder.py CONFIG ROBOT commands OMEGA
        ROBOT's command type on its command topic at 100 Hz, (0.1, OMEGA), stamped now
    python tests/ros2_intruder.py CONFIG ROBOT answer V
        lockstep: each odometry of ROBOT answered with a command of the same stamp, (V, 0)
"""

from __future__ import annotations

import signal
import sys
import threading
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from protocol.scenario.loading import load_scenario  # noqa: E402
from protocol.scenario.sections.ros2 import ros2_of  # noqa: E402
from ros2 import cdr  # noqa: E402
from ros2.node import BASE_FRAME, Ros2Node, qos  # noqa: E402

PERIOD_S = 0.01


def main(config: str, rid: str, mode: str, *values: str) -> None:
    from geometry_msgs.msg import Twist, TwistStamped
    from nav_msgs.msg import Odometry
    s = load_scenario(Path(config))
    spec = ros2_of(s)
    robot = spec.robot(rid)
    ros = Ros2Node("intruder", spec.domain_id)
    stopping = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stopping.set())
    clock = ros.node.get_clock()
    kind = TwistStamped if robot.cmd_vel_type == "TwistStamped" else Twist

    def command(v: float, omega: float, stamp: tuple[int, int]) -> bytes:
        return cdr.twist_stamped(v, omega, stamp, BASE_FRAME) if kind is TwistStamped \
            else cdr.twist(v, omega)

    if mode == "odometry":
        publisher = ros.node.create_publisher(Odometry, robot.odom_topic, qos(spec))
        x, y = float(values[0]), float(values[1])
        fixed = (int(values[2]), 0) if len(values) > 2 and values[2] != "now" else None
        frame = "x" * int(values[3]) if len(values) > 3 else spec.frame
        period = 1 / float(values[4]) if len(values) > 4 else PERIOD_S

        def send() -> None:
            stamp = fixed or clock.now().seconds_nanoseconds()
            publisher.publish(cdr.odometry(x, y, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, stamp,
                                                frame, BASE_FRAME))
    elif mode == "commands":
        publisher = ros.node.create_publisher(kind, robot.cmd_vel_topic, qos(spec))
        omega = float(values[0])

        def send() -> None:
            publisher.publish(command(0.1, omega, clock.now().seconds_nanoseconds()))
    elif mode == "answer":
        publisher = ros.node.create_publisher(kind, robot.cmd_vel_topic, qos(spec))
        v = float(values[0])

        def answer(data: bytes) -> None:
            publisher.publish(command(v, 0.0, cdr.pose_of(data)[6]))
        ros.node.create_subscription(Odometry, robot.odom_topic, answer, qos(spec), raw=True)

        def send() -> None:
            pass
    else:
        raise SystemExit(f"unknown mode {mode}")
    while not stopping.is_set() and publisher.get_subscription_count() == 0:
        stopping.wait(PERIOD_S)
    print("publishing", flush=True)
    while not stopping.wait(period if mode == "odometry" else PERIOD_S):
        send()
    ros.close()


if __name__ == "__main__":
    main(*sys.argv[1:])
