"""The ROS 2 backend of the world's bodies: each robot's pose is its newest `nav_msgs/Odometry`,
each command goes out as its `geometry_msgs/Twist` or `TwistStamped` (`world.bodies`).

Safety comes first, since these may be real robots:
- a command leaves saturated to the scenario's `limits`;
- `stop` (every end of a run) sends every robot a zero velocity at once and again
  `STOP_REPEAT_S` later;
- an odometry that is not finite, lies outside its frame (`ODOMETRY_BOUND_M`) or holds no
  rotation is rejected and counted, never used; so is one in another frame than the
  configured one, stamped outside `ros2.stamp_window` of the world's clock (lockstep: with
  another stamp than the step's), older than the newest taken, moved farther than the robot
  can move since the last one, or sent by another publisher than the robot's driver
  (`ros2.trust`);
- a robot whose odometry topic has another publisher than its driver, or whose command topic
  has one that is not the fleet's (the ROS graph, checked every `GRAPH_CHECK_S`), or whose
  reported velocity keeps differing from the commands it was sent, is lost (`on_robot_loss`)
  for good, named with the topic and the foreign node;
- a robot whose odometry starts at zero where it is switched on has its frame's origin in the
  fleet's frame in `ros2.odom_origin` (`start`: its scenario pose);
- an odometry older than `ros2.odometry_max_age` at a step (default 2 dt) is a lost sensing of
  that step (the robot gets none; counted); one silent for `ros2.odometry_lost_after` is a lost
  robot (`on_robot_loss`), and so is one whose scans stop that long when its readings come
  from them (`ros2.sensing: scan`: it would drive blind); it rejoins (realtime) once its
  odometry (and scan) is fresh again (`Measured.back`; the world lets it back if its process
  is still there).

Lockstep (against `fleet ros2-sim --lockstep`): step k waits for every live robot's odometry
stamped k dt; while it waits, the previous step's commands are sent again every `RESEND_S`
(the first messages after discovery can be lost; the simulator ignores a stamp it has seen).
The pose's heading is read back from the quaternion and unwrapped next to the previous one.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

from model.bodies import Measured
from model.kinematics import saturate
from protocol.scenario.sections.ros2 import ros2_of
from protocol.scenario.spec import Scenario
from protocol.shell import percentiles_ms
from ros2 import cdr
from ros2.frames import (odometry_problem, stamp_of_step, step_of_stamp, to_fleet_frame,
                         unwrapped_yaw, yaw_of_quaternion)
from ros2.node import BASE_FRAME, STOPPER_PREFIX, Ros2Node, node_name, qos
from ros2.scans import Scans
from ros2.trust import UNKNOWN_NODE, Endpoint, FleetTrust, OdometryGate, VelocityGate

ODOMETRY_BOUND_M = 10_000.0
"""An odometry farther than this from its frame's origin is a fault, not a pose."""
RESEND_S = 0.2
LOCKSTEP_SILENCE_S = 10.0
"""Lockstep: a body whose odometry of the step has not come for this long is lost (wall time
means nothing to a lockstep run; a simulator that has stopped does). As the lockstep clock's
stall timeout for commands."""
STOP_REPEAT_S = 0.1
STOP_ACK_S = 0.5
"""How long the stop waits for reliable subscribers to acknowledge it."""
GRAPH_CHECK_S = 0.25
"""How often the ROS graph is read for publishers that are not the fleet's or the robot's."""


class Ros2Bodies:
    name = "ros2"

    def __init__(self, s: Scenario, run: str, wake: Callable[[], None],
                 lockstep: bool = False) -> None:
        """`wake()`: called from rclpy's thread when an odometry comes while the world waits
        for one (it puts a marker in the world's inbox)."""
        from geometry_msgs.msg import Twist, TwistStamped
        from nav_msgs.msg import Odometry
        self.scenario = s
        self.spec = ros2_of(s)
        self.robots = [self.spec.robot(rid) for rid in s.robot_ids]
        self.dt = s.dt
        self.max_age = self.spec.max_age(s.dt)
        self.wake = wake
        n = len(self.robots)
        self.lock = threading.Lock()
        self.pose = np.array([r.pose for r in s.robots], dtype=float)
        """The newest accepted pose of each robot (its heading unwrapped)."""
        self.step = np.full(n, -1, dtype=np.int64)
        """The step each newest odometry's stamp carries."""
        self.heard_at = np.full(n, -math.inf)
        """When each newest odometry came (monotonic) [s]."""
        self.rejected: Counter[str] = Counter()
        self.stale = 0
        self.sent = 0
        self.waiting = False
        self.last: tuple[int, np.ndarray] | None = None     # the newest step's commands
        self.stopped = False
        self.silent_for = self.spec.odometry_lost_after
        self.used_heard_at = np.full(n, math.nan)    # when the poses of this step came
        self.latency_s: list[float] = []
        """Per robot-step: from its odometry's arrival to its command's publication."""
        self.silent_since = np.full(n, -math.inf)
        """When the newest odometry of each robot counted silent had come: it is back only
        with a newer one."""
        self.sent_early: list[tuple[int, tuple[float, float]] | None] = [None] * n
        """Each robot's command `apply(..., robots=...)` sent ahead last, with its step."""
        self.ros = Ros2Node(node_name("fleet_world", run), self.spec.domain_id)
        profile = qos(self.spec)
        self.lockstep = lockstep
        self.expected_step = 0
        """Lockstep: the step whose odometry the world takes next (any other is rejected)."""
        self.scan = Scans(s, self.spec, self.lock, self.ros.node,
                          [r.scan_topic for r in self.robots], self._woken)
        self.trust = _trust(s, self.spec, self.robots, {      # before the first odometry
            self.ros.node.get_fully_qualified_name(), "/" + node_name(STOPPER_PREFIX, run)})
        self.publishers = []
        for i, robot in enumerate(self.robots):
            self.ros.node.create_subscription(Odometry, robot.odom_topic,     # as bytes
                                              partial(self._odometry, i), profile, raw=True)
            kind = TwistStamped if robot.cmd_vel_type == "TwistStamped" else Twist
            self.publishers.append(self.ros.node.create_publisher(kind, robot.cmd_vel_topic,
                                                                  profile))
        self.ros.node.create_timer(GRAPH_CHECK_S, self._check_graph)

    # --- from rclpy's thread ------------------------------------------------------------------

    def _odometry(self, i: int, data: bytes, info: dict) -> None:
        if self.stopped:
            return      # the run is over: a lockstep simulator has gone on with the stop
        try:
            o = cdr.odometry_of(data)
        except cdr.CdrError:
            with self.lock:
                self.rejected["unreadable"] += 1
            return
        problem = odometry_problem(o.x, o.y, o.qx, o.qy, o.qz, o.qw, ODOMETRY_BOUND_M)
        gid = info.get("publisher_gid")
        now, stamp_ns = time.monotonic(), o.stamp[0] * 1_000_000_000 + o.stamp[1]
        with self.lock:
            if problem is None:
                problem = self.trust.sender_problem(i, gid and bytes(gid["data"]))
            if problem is None:
                fx, fy, yaw = to_fleet_frame(self.robots[i].odom_origin, o.x, o.y,
                                             yaw_of_quaternion(o.qx, o.qy, o.qz, o.qw))
                problem = self.trust.odometry[i].check(
                    o.frame, stamp_ns, (fx, fy, yaw), None if self.lockstep else time.time_ns(),
                    self.expected_step if self.lockstep else None)
            if problem is not None:
                if problem not in ("repeat", "unconfirmed"):   # a resend; before the start
                    self.rejected[problem.split(" (")[0]] += 1
                return
            self.trust.odometry[i].take(stamp_ns, (fx, fy, yaw))
            self.trust.took(i, now)
            if (velocity := self.trust.velocity[i]) is not None and (why := velocity.check(
                    o.v, o.omega, now, step_of_stamp(*o.stamp, self.dt) if self.lockstep
                    else None)) is not None:
                self.trust.lose(i, why)
            self.pose[i] = (fx, fy, unwrapped_yaw(yaw, self.pose[i, 2]))
            self.step[i] = step_of_stamp(*o.stamp, self.dt)
            self.heard_at[i] = now
        if self.waiting:
            self.wake()

    def _check_graph(self) -> None:
        """Every robot's odometry and command publishers, from the ROS graph."""
        listed = {topic: _endpoints(self.ros.node.get_publishers_info_by_topic(topic))
                  for pair in self.trust.topics for topic in pair}
        with self.lock:
            self.trust.graph(listed, time.monotonic())

    def _woken(self) -> None:
        if self.waiting:
            self.wake()

    # --- the world's side ---------------------------------------------------------------------

    def _readings(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        """`ros2.sensing: scan`: each robot's newest scan reading; one older than
        `odometry_max_age` (or none yet) senses nothing (counted as `scan_stale`). In lockstep
        the step has waited for each robot's scan of that step: wall time means nothing."""
        if self.spec.sensing != "scan":
            return None
        return self.scan.readings(self.lockstep, self.max_age)

    def _unheard(self) -> list[str]:
        """What keeps the run from starting: odometry topics nothing has come on yet, and
        command topics nobody subscribes to yet (a robot that would not hear its commands;
        before discovery has matched them, the first commands would be lost)."""
        with self.lock:
            silent = [f"no odometry on {r.odom_topic}"    # (one not to trust: lost at once)
                      for i, (r, t) in enumerate(zip(self.robots, self.heard_at))
                      if t == -math.inf and i not in self.trust.untrusted]
            if self.spec.sensing == "scan":
                silent += [f"no scan on {r.scan_topic}"
                           for r, t in zip(self.robots, self.scan.at) if t == -math.inf]
        deaf = [f"no subscriber on {r.cmd_vel_topic}"
                for r, publisher in zip(self.robots, self.publishers)
                if publisher.get_subscription_count() == 0]
        return silent + deaf

    def _silence(self, i: int) -> str:
        robot = self.robots[i]
        with self.lock:
            if i in self.trust.untrusted:
                return self.trust.untrusted[i]
        if self.spec.sensing == "scan" and self.scan.at[i] < self.heard_at[i] and \
                time.monotonic() - self.scan.at[i] > self.silent_for:
            return f"no scan on {robot.scan_topic} for {self.silent_for:g} s"
        return f"no odometry on {robot.odom_topic} for {self.silent_for:g} s"

    def measure(self, k: int, pose: np.ndarray, lockstep: bool, live: Callable[[int], bool],
                idle: Callable[[], None]) -> Measured:
        measured = Measured()
        scans = self.spec.sensing == "scan"
        self.lockstep = lockstep
        self.silent_for = LOCKSTEP_SILENCE_S if lockstep else self.spec.odometry_lost_after
        robots = [i for i in range(len(self.robots)) if live(i)]
        with self.lock:     # a robot the fleet cannot trust is lost, not waited for
            measured.silent |= {i for i in robots if i in self.trust.untrusted}
            self.expected_step = k
        robots = [i for i in robots if i not in measured.silent]
        if lockstep:
            self._wait_for_step(k, robots, measured, idle)
        now = time.monotonic()
        with self.lock:
            self.expected_step = k + 1
            for i in robots:
                age = now - self.heard_at[i]
                # a robot that reads its scans is blind without them: lost as if silent
                blind = scans and now - self.scan.at[i] > self.spec.odometry_lost_after
                if i in measured.silent or (not lockstep and (
                        age > self.spec.odometry_lost_after or blind)):
                    measured.silent.add(i)
                elif not lockstep and age > self.max_age:
                    measured.stale.add(i)
                else:
                    pose[i] = self.pose[i]
            for i in measured.silent:
                self.silent_since[i] = self.heard_at[i]
                self.scan.silent_since[i] = self.scan.at[i]
            if not lockstep:    # bodies counted out that speak again: their poses are news
                for i in range(len(self.robots)):
                    if not live(i) and i not in self.trust.untrusted and \
                            self._heard_again(i, now, scans):
                        pose[i] = self.pose[i]
                        measured.back.add(i)
            self.used_heard_at[:] = math.nan
            fresh = [i for i in robots if i not in measured.stale and i not in measured.silent]
            self.used_heard_at[fresh] = self.heard_at[fresh]
            if fresh:
                measured.newest_at = float(self.heard_at[fresh].max())
        self.stale += len(measured.stale)
        measured.why = {i: self._silence(i) for i in measured.silent}
        measured.readings = self._readings()
        return measured

    def _heard_again(self, i: int, now: float, scans: bool) -> bool:
        """Robot i, counted silent, has a fresh odometry newer than the one it went silent
        with (and a scan as fresh and new, if its readings come from scans). Under the lock."""
        def again(at: float, since: float) -> bool:
            return now - at <= self.max_age and at > since
        return again(self.heard_at[i], self.silent_since[i]) and \
            (not scans or again(self.scan.at[i], self.scan.silent_since[i]))

    def _last_heard(self, i: int, k: int, scans: bool) -> float:
        """When robot i was last heard of for lockstep step k: its odometry, or its scan if
        that is what step k still waits for. Under the lock."""
        if scans and self.scan.step[i] < k:
            return min(self.heard_at[i], self.scan.at[i])
        return self.heard_at[i]

    def _wait_for_step(self, k: int, robots: list[int], measured: Measured,
                       idle: Callable[[], None]) -> None:
        resent = time.monotonic()
        scans = self.spec.sensing == "scan"
        self.waiting = True
        try:
            while True:
                now = time.monotonic()
                with self.lock:
                    missing = [i for i in robots if self.step[i] < k or
                               (scans and self.scan.step[i] < k)]
                    silent = {i for i in missing
                              if now - self._last_heard(i, k, scans) > LOCKSTEP_SILENCE_S}
                if not missing or set(missing) <= silent:
                    measured.silent |= silent
                    return
                if now - resent > RESEND_S and self.last is not None:
                    self._publish(*self.last)
                    resent = now
                idle()
        finally:
            self.waiting = False

    def _send_now(self, k: int, i: int, v: float, omega: float,
                  limits: tuple[float, float]) -> None:
        """Robot i's command of step k published as it comes, not once every robot's has:
        a robot's command does not wait for the slowest robot's."""
        sent = self.sent_early[i]
        if (sent is not None and sent[0] == k) or (self.last is not None and self.last[0] >= k):
            return          # sent already, or its step is over (a late command)
        command = saturate(v, omega, *limits)
        self.stopped = False
        self._publish_one(i, k, command)
        self.sent_early[i] = (k, command)
        self._count_latency([i])

    def apply(self, k: int, pose: np.ndarray, commands: np.ndarray,
              limits: tuple[float, float], dt: float, applied: np.ndarray | None,
              robots: tuple[int, ...] | None = None) -> None:
        if robots is not None:       # these robots' commands now, ahead of the step's
            for i in robots:
                self._send_now(k, i, float(commands[i, 0]), float(commands[i, 1]), limits)
            return
        assert applied is not None
        for i, (v, omega) in enumerate(commands.tolist()):
            applied[i] = saturate(v, omega, *limits)
        self.last = (k, applied.copy())
        self.stopped = False
        # what `_send_now` has sent of this step is not sent again (a command it sent that
        # the step does not apply after all is corrected here)
        rest = [i for i in range(len(self.robots))
                if self.sent_early[i] != (k, tuple(applied[i].tolist()))]
        for i in rest:
            self._publish_one(i, k, applied[i])
        self._count_latency(rest)

    def _count_latency(self, robots: list[int]) -> None:
        if len(self.latency_s) < 1_000_000:
            now = time.monotonic()
            self.latency_s.extend(now - self.used_heard_at[i] for i in robots
                                  if not math.isnan(self.used_heard_at[i]))

    def _publish(self, k: int, commands: np.ndarray) -> None:
        for i in range(len(self.robots)):
            self._publish_one(i, k, commands[i])

    def _publish_one(self, i: int, k: int, command) -> None:  # noqa: ANN001 (v, omega)
        v, omega = float(command[0]), float(command[1])
        robot = self.robots[i]
        with self.lock:
            self.trust.sent(i, time.monotonic(), k, v, omega)
        self.publishers[i].publish(
            cdr.twist_stamped(v, omega, stamp_of_step(k, self.dt), BASE_FRAME)
            if robot.cmd_vel_type == "TwistStamped" else cdr.twist(v, omega))
        self.sent += 1

    def stop(self, close: bool = False) -> None:
        """Zeros to every robot (`_stop_all`); `close`: then the node goes."""
        self._stop_all()
        if close:
            self.ros.close()

    def _stop_all(self) -> None:
        """A zero velocity to every robot, now and again `STOP_REPEAT_S` later (stamped with
        the step after the last, so a lockstep simulator takes it too). Once is enough: a
        second call with no command since does nothing."""
        if self.stopped:
            return
        self.stopped = True
        k = self.last[0] + 1 if self.last is not None else 0
        zeros = np.zeros((len(self.robots), 2))
        self._publish(k, zeros)
        time.sleep(STOP_REPEAT_S)
        self._publish(k, zeros)
        if self.spec.reliability == "reliable":
            from rclpy.duration import Duration
            for publisher in self.publishers:
                publisher.wait_for_all_acked(Duration(seconds=STOP_ACK_S))

    def report(self) -> dict[str, Any]:
        unheard = self._unheard()
        with self.lock:
            return {"name": self.name, "unheard": unheard, "backend": self.name,
                    "odometry_rejected": dict(self.rejected),
                    **self.trust.stats(None if self.lockstep else self.dt),
                    "odometry_to_command_ms": percentiles_ms(self.latency_s),
                    "odometry_stale": self.stale, "commands_sent": self.sent,
                    **({"scans": self.scan.count, "scan_stale": self.scan.stale}
                       if self.spec.sensing == "scan" else {}),
                    "domain_id": self.ros.context.get_domain_id()}


def _trust(s: Scenario, spec: Any, robots: list, commanders: set[str]) -> FleetTrust:
    """Every robot's gates, from the scenario's limits and its `ros2` section."""
    v_max, omega_max = s.limits.v_max or math.inf, s.limits.omega_max or math.inf
    gates = [OdometryGate(spec.frame, s.dt, spec.stamp_window, spec.jump_tolerance, v_max,
                          omega_max) for _ in robots]
    velocity = [None if spec.velocity_tolerance is None else
                VelocityGate(spec.velocity_tolerance, spec.mismatch_lost_after, s.dt)
                for _ in robots]
    return FleetTrust(s.robot_ids, [(r.odom_topic, r.cmd_vel_topic) for r in robots], gates,
                      velocity, commanders)


def _endpoints(infos: list) -> list[Endpoint]:
    """rclpy's `TopicEndpointInfo`s as the graph's `Endpoint`s (a node's full name)."""
    out = []
    for info in infos:
        name = info.node_name
        if name and name != UNKNOWN_NODE:
            name = info.node_namespace.rstrip("/") + "/" + name
        out.append(Endpoint(name or UNKNOWN_NODE, bytes(info.endpoint_gid)))
    return out
