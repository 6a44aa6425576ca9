"""`fleet ros2-sim CONFIG`: the scenario's robots simulated behind ROS 2 topics, the stand-in for
TurtleBots or Gazebo for anyone without robots (and what the project's tests drive).

Per robot it publishes `nav_msgs/Odometry` on its odometry topic (in the robot's odometry frame,
whose origin `ros2.odom_origin` places: `start` makes it a robot switched on at its scenario
pose, whose odometry starts at zero) and takes velocity commands
(`Twist` or `TwistStamped`, as the scenario's `ros2` section says) on its command topic; it moves
the bodies with the world's own kinematics (the compiled kernel `fleet sim` uses, with the
scenario's limits).

- realtime (default): every dt of wall time each body moves with its newest command over the
  time since it last moved (more than dt when this process woke late) and its odometry goes
  out stamped with the node's clock. A body whose commands stop for
  `--command-timeout` stands still (as a robot base's watchdog does).
- `--lockstep`: the odometry of step k is stamped k dt; the bodies move from k to k+1 only when
  every robot's command stamped k has come, and the odometry of step k is sent again every
  `RESEND_S` meanwhile (discovery can lose the first messages). A stamp already taken is
  ignored, so a command sent twice moves nothing twice. Lockstep needs `TwistStamped`.

It takes commands only from a fleet's world or its orchestrator's stopper (nodes named
`fleet_world_*`, `fleet_stopper_*`, by the ROS graph), as a robot behind a velocity mux would;
any other publisher's commands are counted (by topic and node) and never applied.
`--cap-speed` and `--odometry-every` make a body misbehave on purpose (a base that saturates
lower than the scenario's limits; odometry slower than the fleet's steps), to try the world's
checks.

It runs until SIGINT or SIGTERM (or `--steps` steps), and says once per second how far it is.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np

RESEND_S = 0.2
FLEET_COMMANDERS = ("fleet_world_", "fleet_stopper_")
"""The node names whose commands the bodies take: a fleet's world and its orchestrator's."""


@dataclass(frozen=True)
class StandInOptions:
    """How `fleet ros2-sim` runs (its flags, checked: `options_of`)."""

    lockstep: bool = False
    domain_id: int | None = None
    """ROS_DOMAIN_ID (None: the scenario's `ros2.domain_id`, else the environment's)."""
    command_timeout: float = 0.5
    """Realtime: a body with no command for this long stands still [s]."""
    steps: int | None = None
    """Leave after this many steps (None: run until SIGINT or SIGTERM)."""
    silence: dict[int, tuple[int, int | None]] = field(default_factory=dict)
    """`--silence`: robot index -> (from, for) in steps after the first command (for None: for
    good) its odometry is not sent."""
    scan_silence: dict[int, tuple[int, int | None]] = field(default_factory=dict)
    """`--silence-scan`: the same for its scans."""
    scans: bool = False
    """Whether each robot's `LaserScan` is published."""
    caps: dict[int, float] = field(default_factory=dict)
    """`--cap-speed`: robot index -> the speed its base saturates at [m/s]."""
    odometry_every: int = 1
    """Realtime: odometry every this many periods."""
    quiet: bool = False


def options_of(s: Any, lockstep: bool, domain_id: int | None, command_timeout: float,
               steps: int | None, silence: list[str], silence_scan: list[str], scans: bool,
               cap_speed: list[str], odometry_every: int, quiet: bool) -> StandInOptions:
    """The flags as options; ValueError naming the flag if one is wrong for this scenario."""
    from protocol.scenario.sections.ros2 import MAX_DOMAIN_ID, lockstep_problem, ros2_of
    if domain_id is not None and not 0 <= domain_id <= MAX_DOMAIN_ID:
        raise ValueError(f"--domain-id {domain_id}: from 0 to {MAX_DOMAIN_ID}")
    if lockstep and (problem := lockstep_problem(ros2_of(s))) is not None:
        raise ValueError(problem)
    silenced = _silences(s, silence, "--silence")
    scan_silenced = _silences(s, silence_scan, "--silence-scan")
    caps = _caps(s, cap_speed)
    if odometry_every < 1:
        raise ValueError(f"--odometry-every {odometry_every}: at least 1")
    return StandInOptions(lockstep, domain_id, command_timeout, steps, silenced, scan_silenced,
                          scans or ros2_of(s).sensing == "scan" or bool(scan_silenced), caps,
                          odometry_every, quiet)


def _silences(s: Any, items: list[str], flag: str) -> dict[int, tuple[int, int | None]]:
    """`--silence` items, ROBOT:T[:D], as robot index -> (from, for) in steps."""
    out = {}
    for item in items:
        robot, _, times = item.partition(":")
        at, _, lasting = times.partition(":")
        try:
            if float(at) < 0 or (lasting and float(lasting) <= 0):
                raise ValueError("T >= 0 and D > 0 s")
            out[s.index_of(robot)] = (round(float(at) / s.dt),
                                      round(float(lasting) / s.dt) if lasting else None)
        except ValueError as err:
            raise ValueError(f"{flag} {item}: ROBOT:SECONDS[:SECONDS] with a robot of the "
                             f"scenario ({err})") from None
    return out


def _caps(s: Any, items: list[str]) -> dict[int, float]:
    """`--cap-speed` items, ROBOT:V, as robot index -> V."""
    out = {}
    for item in items:
        robot, _, speed = item.partition(":")
        try:
            out[s.index_of(robot)] = float(speed)
            if not out[s.index_of(robot)] >= 0:
                raise ValueError("V >= 0")
        except ValueError as err:
            raise ValueError(f"--cap-speed {item}: ROBOT:M_PER_S with a robot of the scenario "
                             f"({err})") from None
    return out


def silent(steps: int, start: int, lasting: int | None) -> bool:
    """Whether a body silenced `start` steps after the first command for `lasting` steps
    (None: for good) is silent `steps` after it."""
    return steps >= start and (lasting is None or steps < start + lasting)


class Ros2Sim:
    """The bodies, their topics and their step."""

    def __init__(self, s: Any, domain_id: int | None, lockstep: bool,
                 silence: dict[int, tuple[int, int | None]] | None = None,
                 scans: bool = False,
                 scan_silence: dict[int, tuple[int, int | None]] | None = None) -> None:
        """`silence`: robot index -> (from, for): from how many steps after the first command
        its odometry is not sent, and for how many steps (None: for good); `scan_silence` the
        same for its scans."""
        from geometry_msgs.msg import Twist, TwistStamped
        from nav_msgs.msg import Odometry
        from protocol.scenario.sections.ros2 import ros2_of
        from ros2.node import Ros2Node, node_name, qos
        self.scenario = s
        self.spec = ros2_of(s)
        self.robots = [self.spec.robot(rid) for rid in s.robot_ids]
        self.lockstep = lockstep
        self.limits = (s.limits.v_max or math.inf, s.limits.omega_max or math.inf)
        n = len(self.robots)
        self.pose = np.array([r.pose for r in s.robots], dtype=float)
        self.command = np.zeros((n, 2))
        self.applied = np.zeros((n, 2))
        self.command_step = np.full(n, -1, dtype=np.int64)   # lockstep: the stamp taken
        self.command_at = np.full(n, -math.inf)                # when the newest came
        self.step = 0
        self.silence = silence or {}
        self.scan_silence = scan_silence or {}
        self.odometry_every = 1
        self.moved_at: float | None = None
        """Realtime: when the bodies last moved (monotonic)."""
        self.moved_from: int | None = None
        """The step the first command came at (`silence` counts from there)."""
        self.lock = threading.Condition()
        self.cap = np.full(n, math.inf)
        """`--cap-speed`: each base's own speed limit [m/s]."""
        self.commanders: dict[bytes, bool] = {}
        self.names: dict[bytes, str] = {}
        """Publishers on the command topics seen so far: whether each is the fleet's."""
        self.ignored: dict[str, int] = {}
        """Commands not applied, by 'topic from node'."""
        self.move(np.zeros((n, 2)), warm_up=True)   # numba loads (or compiles) its kernel now
        domain = domain_id if domain_id is not None else self.spec.domain_id
        self.ros = Ros2Node(node_name("fleet_ros2_sim", s.name), domain)
        profile = qos(self.spec)
        self.odometry = []
        self.scans = []
        if scans:
            from rclpy.qos import qos_profile_sensor_data
            from sensor_msgs.msg import LaserScan
            from model.sensing import ObstacleField
            self.field = ObstacleField.from_scenario(s)
            self.scans = [self.ros.node.create_publisher(LaserScan, robot.scan_topic,
                                                         qos_profile_sensor_data)
                          for robot in self.robots]
        for i, robot in enumerate(self.robots):
            kind = TwistStamped if robot.cmd_vel_type == "TwistStamped" else Twist
            self.ros.node.create_subscription(kind, robot.cmd_vel_topic,         # as bytes
                                              partial(self._command, i, kind is TwistStamped),
                                              # with who sent it: (data, info)
                                              profile, raw=True)
            self.odometry.append(self.ros.node.create_publisher(Odometry, robot.odom_topic,
                                                                profile))

    def _command(self, i: int, stamped: bool, data: bytes, info: dict) -> None:
        from ros2 import cdr
        from ros2.frames import step_of_stamp
        gid = info.get("publisher_gid")
        if gid is not None and not self._from_fleet(i, bytes(gid["data"])):
            return
        try:
            v, omega, stamp = cdr.command_of(data, stamped)
        except cdr.CdrError:
            return                               # never applied
        if not (math.isfinite(v) and math.isfinite(omega)):
            return                               # never applied
        with self.lock:
            if self.lockstep:
                if stamp is None:
                    return
                step = step_of_stamp(*stamp, self.scenario.dt)
                if step != self.step or self.command_step[i] == step:
                    return                       # another step's, or a step's again
                self.command_step[i] = step
            self.command[i] = (v, omega)
            self.command_at[i] = time.monotonic()
            if self.moved_from is None:
                self.moved_from = self.step
            self.lock.notify_all()

    def _from_fleet(self, i: int, gid: bytes) -> bool:
        """Whether a command on robot i's topic comes from a fleet's node (by the graph; one
        the graph cannot name yet is not applied, and asked about again next time)."""
        if (known := self.commanders.get(gid)) is not None:
            if not known:
                self._ignore(i, self.names.get(gid, "?"))
            return known
        topic = self.robots[i].cmd_vel_topic
        for e in self.ros.node.get_publishers_info_by_topic(topic):
            if bytes(e.endpoint_gid) == gid and e.node_name not in ("", "_NODE_NAME_UNKNOWN_"):
                self.commanders[gid] = e.node_name.startswith(FLEET_COMMANDERS)
                self.names[gid] = e.node_namespace.rstrip("/") + "/" + e.node_name
                return self._from_fleet(i, gid)
        self._ignore(i, "a node the graph does not name yet")
        return False

    def _ignore(self, i: int, node: str) -> None:
        where = f"{self.robots[i].cmd_vel_topic} from {node}"
        with self.lock:
            self.ignored[where] = self.ignored.get(where, 0) + 1

    def publish(self, stamp_step: int | None) -> None:
        """Every body's odometry: stamped `stamp_step` dt, or with the node's clock (realtime,
        every `odometry_every`-th period)."""
        if stamp_step is None and self.step % self.odometry_every:
            return
        from ros2 import cdr
        from ros2.frames import quaternion_of_yaw, stamp_of_step, to_odometry_frame
        from ros2.node import BASE_FRAME
        stamp = (stamp_of_step(stamp_step, self.scenario.dt) if stamp_step is not None else
                 self.ros.node.get_clock().now().seconds_nanoseconds())
        for i, (pose, (v, omega)) in enumerate(zip(self.pose.tolist(), self.applied.tolist())):
            x, y, theta = to_odometry_frame(self.robots[i].odom_origin, *pose)
            if self._silenced(i, self.silence):
                continue
            self.odometry[i].publish(cdr.odometry(x, y, *quaternion_of_yaw(theta), v, omega,
                                                       stamp, self.spec.frame, BASE_FRAME))
        if self.scans:
            from builtin_interfaces.msg import Time
            self.publish_scans(Time(sec=stamp[0], nanosec=stamp[1]))

    def _silenced(self, i: int, silences: dict[int, tuple[int, int | None]]) -> bool:
        """Whether robot i is silent now by `silences` (`--silence`, `--silence-scan`)."""
        return self.moved_from is not None and i in silences and \
            silent(self.step - self.moved_from, *silences[i])

    def publish_scans(self, stamp: Any) -> None:
        """Every robot's scan from its body's centre (`model.sensing.body_scan`)."""
        from sensor_msgs.msg import LaserScan
        from model import compiled
        from model.sensing import body_scan
        se = self.scenario.sensing
        ranges = body_scan(self.field, self.pose, self.scenario.robot_radius, se.beams, se.max_range,
                           compiled.beam_hits)
        for i, rid in enumerate(self.scenario.robot_ids):
            if self._silenced(i, self.scan_silence):
                continue
            msg = LaserScan()
            msg.header.stamp, msg.header.frame_id = stamp, f"{rid}/base_scan"
            msg.angle_min, msg.angle_increment = 0.0, 2 * math.pi / se.beams
            msg.angle_max = msg.angle_increment * (se.beams - 1)
            msg.scan_time, msg.range_min, msg.range_max = self.scenario.dt, 0.0, se.max_range
            msg.ranges = ranges[i].tolist()
            self.scans[i].publish(msg)


    def move(self, commands: np.ndarray, warm_up: bool = False, over: float | None = None
             ) -> None:
        """The bodies over `over` seconds (default dt) with `commands` (`warm_up`: on a copy,
        nothing moves)."""
        from model import compiled
        if warm_up:
            compiled.move_all(self.pose.copy(), commands, *self.limits, self.scenario.dt,
                              np.empty_like(commands))
            return
        commands = commands.copy()      # a base that saturates lower (`--cap-speed`)
        commands[:, 0] = np.clip(commands[:, 0], -self.cap, self.cap)
        compiled.move_all(self.pose, commands, *self.limits,
                          self.scenario.dt if over is None else over, self.applied)

    def step_lockstep(self, stopping: threading.Event) -> bool:
        """Publish step k's odometry, wait for every command stamped k, move. False: stopped."""
        self.publish(self.step)
        resent = time.monotonic()
        with self.lock:
            while not (self.command_step >= self.step).all():
                if stopping.is_set():
                    return False
                self.lock.wait(timeout=0.05)
                if time.monotonic() - resent > RESEND_S:
                    self.lock.release()
                    try:
                        self.publish(self.step)
                    finally:
                        self.lock.acquire()
                    resent = time.monotonic()
            commands = self.command.copy()
            self.step += 1
        self.move(commands)
        return True

    def step_realtime(self, command_timeout: float) -> None:
        """The bodies over the wall time since they last moved, as real bodies move whenever
        this process wakes (a late wake-up on a busy machine moves them further, not by a
        period less: the robots' time and the fleet's stay one), each with its newest command;
        then their odometry."""
        now = time.monotonic()
        with self.lock:
            commands = self.command.copy()
            quiet = now - self.command_at > command_timeout
        commands[quiet] = 0.0
        elapsed = self.scenario.dt if self.moved_at is None else now - self.moved_at
        self.moved_at = now
        self.move(commands, over=min(elapsed, command_timeout))
        self.step += 1
        self.publish(None)

    def close(self) -> None:
        self.ros.close()


def serve(s: Any, options: StandInOptions) -> int:
    """The bodies behind their topics until SIGINT or SIGTERM (or `options.steps`), saying once
    a second how far they are (unless quiet); 0."""
    stopping = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stopping.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    sim = Ros2Sim(s, options.domain_id, options.lockstep, options.silence, options.scans,
                  options.scan_silence)
    sim.odometry_every = options.odometry_every
    for i, cap in options.caps.items():
        sim.cap[i] = cap
    mode = "lockstep" if options.lockstep else "realtime"
    print(f"fleet ros2-sim: {len(s.robots)} robots of {s.name}, {mode}, dt {s.dt:g} s, domain "
          f"{sim.ros.context.get_domain_id()}; odometry on {sim.robots[0].odom_topic}, ...",
          flush=True)
    said = time.monotonic()
    try:
        due = time.monotonic()
        while not stopping.is_set() and (options.steps is None or sim.step < options.steps):
            if options.lockstep:
                if not sim.step_lockstep(stopping):
                    break
            else:
                due += s.dt
                stopping.wait(max(0.0, due - time.monotonic()))
                if time.monotonic() - due > s.dt:     # a late wake-up: no catching up
                    due = time.monotonic()
                sim.step_realtime(options.command_timeout)
            if not options.quiet and time.monotonic() - said >= 1.0:
                print(f"fleet ros2-sim: step {sim.step}", flush=True)
                said = time.monotonic()
    finally:
        sim.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print(f"fleet ros2-sim: stopped after {sim.step} steps", flush=True)
    for where, count in sorted(sim.ignored.items()):
        print(f"fleet ros2-sim: ignored {count} commands on {where}", flush=True)
    return 0
