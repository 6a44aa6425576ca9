"""The orchestrator's stop of robots over ROS 2: a second stopper, beside the world's.

The world stops every robot at every end it lives through (`ros2.bodies.Ros2Bodies.
stop_all`), but a world that is killed (SIGKILL, the OOM killer) or frozen sends nothing, and
its robots keep their last command. So the orchestrator of a `--world ros2` run has an rclpy
node of its own (`ros2.node.STOPPER_PREFIX`), made before the processes start (discovery
takes time), with a publisher on every robot's command topic that the start waits to see
matched. It sends every robot a zero velocity, now and again `STOP_REPEAT_S` later, as soon
as it learns that the world is gone (its process exited, or its liveliness token went: frozen
or cut off), and once more after every process of the run has stopped, whatever ended it.

Stamps (TwistStamped): realtime, the node's clock; lockstep, the step of the robot's newest
odometry, the one `fleet ros2-sim --lockstep` waits for commands of (it takes no other).
`NoStop` is the same for a run whose bodies are the world's own: nothing.
"""

from __future__ import annotations

import struct
import sys
import time
from functools import partial

from protocol.scenario.sections.ros2 import ros2_of
from protocol.scenario.spec import Scenario
from ros2.frames import stamp_of_step, step_of_stamp
from ros2.node import BASE_FRAME, STOPPER_PREFIX, Ros2Node, node_name, qos

MATCH_TIMEOUT_S = 5.0
"""How long the start waits for the stopper's publishers to match every command topic's
subscribers (the world has seen them already: this is discovery catching up)."""
STOP_REPEAT_S = 0.1
STOP_ACK_S = 0.5
"""How long the last stop waits for reliable subscribers to acknowledge it."""
_HEADER_STAMP = {1: struct.Struct("<iI"), 0: struct.Struct(">iI")}
"""A stamped message's CDR bytes begin with a 4-byte encapsulation (its second byte: 1 little,
0 big endian) and the header's stamp (int32 sec, uint32 nanosec)."""


class NoStop:
    """The stopper of a run without robots over ROS 2."""

    stops = 0

    def wait_matched(self) -> None:
        pass

    def stop(self) -> None:
        pass

    def close(self) -> None:
        pass


class RobotStopper:
    """The orchestrator's node, its command publishers and (lockstep) each robot's newest
    odometry step."""

    def __init__(self, s: Scenario, run: str, lockstep: bool) -> None:
        from geometry_msgs.msg import Twist, TwistStamped
        from nav_msgs.msg import Odometry
        self.spec = ros2_of(s)
        self.robots = [self.spec.robot(rid) for rid in s.robot_ids]
        self.dt = s.dt
        self.lockstep = lockstep
        self.stops = 0
        """How many times every robot was sent its zeros (`robot_stops` in stats.json)."""
        self.steps = [0] * len(self.robots)
        """Lockstep: the step of each robot's newest odometry (0 before any)."""
        self.ros = Ros2Node(node_name(STOPPER_PREFIX, run), self.spec.domain_id)
        profile = qos(self.spec)
        self.publishers = []
        for i, robot in enumerate(self.robots):
            kind = TwistStamped if robot.cmd_vel_type == "TwistStamped" else Twist
            self.publishers.append(self.ros.node.create_publisher(kind, robot.cmd_vel_topic,
                                                                  profile))
            if lockstep:
                self.ros.node.create_subscription(Odometry, robot.odom_topic,
                                                  partial(self._odometry, i), profile, raw=True)

    def _odometry(self, i: int, data: bytes) -> None:
        layout = _HEADER_STAMP.get(data[1]) if len(data) >= 12 and data[0] == 0 else None
        if layout is not None:
            sec, nanosec = layout.unpack_from(data, 4)
            self.steps[i] = max(self.steps[i], step_of_stamp(sec, nanosec, self.dt))

    def unmatched(self) -> list[str]:
        """The command topics with a subscriber the stopper's publisher has not matched (or
        none at all)."""
        return [r.cmd_vel_topic for r, p in zip(self.robots, self.publishers)
                if p.get_subscription_count() < max(1, self.ros.node.count_subscribers(
                    r.cmd_vel_topic))]

    def wait_matched(self, timeout: float = MATCH_TIMEOUT_S) -> None:
        """Until every command topic's subscribers are matched, at most `timeout`; then says
        which are not (the run goes on: the world stops the robots at every end it lives)."""
        deadline = time.monotonic() + timeout
        while (left := self.unmatched()) and time.monotonic() < deadline:
            time.sleep(0.02)
        if left:
            print(f"fleet run: warning: the orchestrator's own stop does not reach "
                  f"{', '.join(left)} (no subscriber matched in {timeout:g} s): a world that "
                  f"dies leaves them their last command", file=sys.stderr, flush=True)

    def stop(self) -> None:
        """A zero velocity to every robot, now and again `STOP_REPEAT_S` later."""
        self._publish_zeros()
        time.sleep(STOP_REPEAT_S)
        self._publish_zeros()
        self.stops += 1

    def _publish_zeros(self) -> None:
        from geometry_msgs.msg import Twist, TwistStamped
        now = self.ros.node.get_clock().now().seconds_nanoseconds()
        for i, (robot, publisher) in enumerate(zip(self.robots, self.publishers)):
            if robot.cmd_vel_type != "TwistStamped":
                publisher.publish(Twist())
                continue
            msg = TwistStamped()
            sec, nanosec = stamp_of_step(self.steps[i], self.dt) if self.lockstep else now
            msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
            msg.header.frame_id = BASE_FRAME
            publisher.publish(msg)

    def close(self) -> None:
        """The last stop (once every process of the run has stopped), then the node goes. A
        failure here is said, not raised: the run's own outcome stands."""
        try:
            self.stop()
            if self.spec.reliability == "reliable":
                from rclpy.duration import Duration
                deadline = time.monotonic() + STOP_ACK_S
                for publisher in self.publishers:
                    left = max(0.0, deadline - time.monotonic())
                    publisher.wait_for_all_acked(Duration(seconds=left))
        except Exception as err:  # noqa: BLE001 (rclpy's: the robots may not have heard)
            print(f"fleet run: warning: the orchestrator's last stop of the robots failed: "
                  f"{type(err).__name__}: {err}", file=sys.stderr, flush=True)
        finally:
            self.ros.close()


def stopper_for(s: Scenario, run: str, bodies: str, realtime: bool) -> RobotStopper | NoStop:
    """The second stopper of a run whose robots are over ROS 2 (`bodies`), else `NoStop`."""
    return RobotStopper(s, run, lockstep=not realtime) if bodies == "ros2" else NoStop()

