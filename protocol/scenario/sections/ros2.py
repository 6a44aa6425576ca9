"""The `ros2` section: how a ROS 2 world and `fleet ros2-sim` meet the robots.

    ros2:
      domain_id: 0                 # ROS_DOMAIN_ID (default: the environment's, else 0)
      frame: odom                  # the fixed frame of odometry and published markers
      namespace: "/{id}"           # each robot's namespace; {id} is its id
      odom_topic: odom             # relative to the namespace, or absolute (/...)
      cmd_vel_topic: cmd_vel
      scan_topic: scan
      cmd_vel_type: TwistStamped   # or Twist
      reliability: reliable        # or best_effort
      depth: 10
      odometry_max_age: 0.05       # s; default 2 dt
      odometry_lost_after: 1.0     # s
      sensing: scenario            # or scan: obstacle readings from each robot's LaserScan
                                   # (default: scan with sensing.mode: range_finder)
      scan_sigma: 0.4              # scan: every scanned point's security distance (default:
                                   # robot_security_distance)
      scan_offset: [0, 0]          # scan: the scanner in the robot's frame
      odom_origin: [0, 0, 0]       # the odometry frame's origin in the fleet's frame, or
                                   # `start`: the robot's scenario pose (odometry from zero)
      tick: odometry               # realtime: the world's ticks just after the newest
                                   # odometry (same period), or clock: at start + k dt
      stamp_window: 1.0            # s; realtime: odometry stamped farther from the world's
                                   # clock is rejected (lockstep: any stamp but the step's)
      jump_tolerance: 0.05         # m; a pose that moved farther than the robot's speed
                                   # allows (plus this) since the last one is rejected
      velocity_tolerance: [0.05, 0.25]  # m/s, rad/s: the reported velocity against the
                                   # commands sent (null: odometry reports no velocity)
      mismatch_lost_after: 0.5     # s: a robot whose velocity does not fit that long is lost
      robots:                      # per-robot overrides of the six keys above
        r1: {namespace: /tb3_0, cmd_vel_type: Twist}

Every robot's topics are resolved here into absolute names (`Ros2RobotSpec`).
"""

from __future__ import annotations

import re

from protocol.scenario.errors import ScenarioError, shown
from protocol.scenario.reader import MappingReader
from protocol.scenario.spec import Ros2RobotSpec, Ros2Spec

CMD_VEL_TYPES = ("TwistStamped", "Twist")
RELIABILITY = ("reliable", "best_effort")
TICKS = ("odometry", "clock")
MAX_DOMAIN_ID = 232
"""The largest ROS_DOMAIN_ID DDS accepts (its ports are computed from it)."""
TOPIC_PATTERN = re.compile(r"/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")
"""A ROS 2 topic name: tokens of letters, digits and `_`, not starting with a digit."""
NAMESPACE_PATTERN = re.compile(r"(/[A-Za-z_][A-Za-z0-9_]*)*/?")
FRAME_PATTERN = re.compile(r"[A-Za-z_][A-Za-z0-9_/]{0,127}")
_ROBOT_KEYS = ("namespace", "odom_topic", "cmd_vel_topic", "scan_topic", "cmd_vel_type",
               "odom_origin")
DEFAULTS = {"namespace": "/{id}", "odom_topic": "odom", "cmd_vel_topic": "cmd_vel",
            "scan_topic": "scan", "cmd_vel_type": "TwistStamped", "odom_origin": [0.0, 0.0, 0.0]}


def parse_ros2(root: MappingReader, poses: dict[str, tuple[float, float, float]],
               sensing_mode: str) -> Ros2Spec | None:
    """The section, or None when the scenario has none (`ros2_of` gives its defaults).
    `poses`: every robot's scenario pose, by id, in the scenario's order; `sensing_mode`: the
    scenario's `sensing.mode`."""
    if not root.has("ros2"):
        root.used.add("ros2")
        return None
    return read_ros2(root.node("ros2"), poses, sensing_mode)


def default_sensing(sensing_mode: str) -> str:
    """A robot with a range finder reads its own scans (`scan`); else the world senses the
    scenario's obstacles at the reported poses (`scenario`)."""
    return "scan" if sensing_mode == "range_finder" else "scenario"


def read_ros2(r: MappingReader, poses: dict[str, tuple[float, float, float]],
              sensing_mode: str) -> Ros2Spec:
    ids = tuple(poses)
    domain = r.raw("domain_id", None)
    if domain is not None:
        domain = r.integer("domain_id", minimum=0, maximum=MAX_DOMAIN_ID)
    frame = r.string("frame", "odom")
    if not FRAME_PATTERN.fullmatch(frame):
        raise ScenarioError(r.sub("frame"), f"a frame id (letters, digits, '_', '/'), got "
                            f"{shown(frame)}")
    shared = {key: _robot_value(r, key, DEFAULTS[key]) for key in _ROBOT_KEYS}
    reliability = r.string("reliability", "reliable", RELIABILITY)
    depth = r.integer("depth", 10, minimum=1, maximum=1000)
    max_age = r.number("odometry_max_age", None, positive=True)
    lost_after = r.number("odometry_lost_after", 1.0, positive=True)
    sensing = r.string("sensing", default_sensing(sensing_mode), ("scenario", "scan"))
    scan_sigma = r.number("scan_sigma", None, positive=True)
    scan_offset = r.vec2("scan_offset", [0.0, 0.0])
    tick = r.string("tick", "odometry", TICKS)
    stamp_window = r.number("stamp_window", 1.0, positive=True)
    jump_tolerance = r.number("jump_tolerance", 0.05, positive=True)
    velocity_tolerance = None
    if r.raw("velocity_tolerance", [0.05, 0.25]) is not None:
        velocity_tolerance = r.vec2("velocity_tolerance", [0.05, 0.25])
        if min(velocity_tolerance) <= 0:
            raise ScenarioError(r.sub("velocity_tolerance"), "[m/s, rad/s], both positive, or "
                                f"null (odometry without velocity), got {list(velocity_tolerance)}")
    mismatch_lost_after = r.number("mismatch_lost_after", 0.5, positive=True)
    per_robot = r.node("robots")
    overrides: dict[str, dict[str, str]] = {}
    for rid in map(str, per_robot.value):
        if rid not in ids:
            raise ScenarioError(f"{per_robot.sub(rid)}", "not a robot of this scenario")
        one = per_robot.node(rid)
        overrides[rid] = {key: _robot_value(one, key, shared[key]) for key in _ROBOT_KEYS}
        one.finish()
    per_robot.finish()
    r.finish()
    robots = tuple((rid, _resolve(rid, overrides.get(rid, shared), r.sub(f"robots.{rid}")
                                  if rid in overrides else r.path, poses[rid])) for rid in ids)
    _check_distinct(robots, r.path)
    return Ros2Spec(domain, frame, reliability, depth, max_age, lost_after, robots, sensing,
                    scan_sigma, scan_offset, tick, stamp_window, jump_tolerance,
                    velocity_tolerance, mismatch_lost_after)


def ros2_of(s) -> Ros2Spec:  # noqa: ANN001 (a Scenario; imported lazily by its users)
    """The scenario's `ros2` section, or its defaults for every robot. The defaults are read
    once per scenario and kept beside its cached maps (in the instance's `__dict__`, outside
    the dataclass fields: equality, hashing and `serialise` see the section as written), so
    the world, its backend, the live view and the stand-in share one spec."""
    if s.ros2 is not None:
        return s.ros2
    defaults = s.__dict__.get(_DEFAULTS_KEY)
    if defaults is None:
        defaults = read_ros2(MappingReader({}, "ros2"), {r.id: r.pose for r in s.robots},
                             s.sensing.mode)
        s.__dict__[_DEFAULTS_KEY] = defaults
    return defaults


_DEFAULTS_KEY = "_ros2_defaults"


def lockstep_problem(spec: Ros2Spec) -> str | None:
    """Why these robots cannot run in lockstep (None if they can): a lockstep step is carried
    in each command's stamp, which a plain Twist has not."""
    twist = [rid for rid, r in spec.robots if r.cmd_vel_type != "TwistStamped"]
    if twist:
        return (f"--lockstep needs stamped commands (each carries its step): "
                f"ros2.cmd_vel_type of {', '.join(twist)} is Twist")
    return None


def _robot_value(r: MappingReader, key: str, default):  # noqa: ANN001, ANN202
    if key == "odom_origin":
        value = r.raw(key, default)
        if value == "start":
            return value
        from protocol.scenario.reader import read_vector
        try:
            return list(read_vector(value, r.sub(key), 3))
        except ScenarioError:
            raise ScenarioError(r.sub(key), f"[x, y, theta] or start (the robot's scenario "
                                f"pose), got {shown(value)}") from None
    if key == "cmd_vel_type":
        return r.string(key, default, CMD_VEL_TYPES)
    value = r.string(key, default)
    if key == "namespace":
        if not NAMESPACE_PATTERN.fullmatch(value.replace("{id}", "x")):
            raise ScenarioError(r.sub(key), f"a ROS 2 namespace such as /robot1 or /{{id}}, got "
                                f"{shown(value)}")
    elif not TOPIC_PATTERN.fullmatch(value):
        raise ScenarioError(r.sub(key), f"a ROS 2 topic name such as odom or /r1/odom, got "
                            f"{shown(value)}")
    return value


def _resolve(rid: str, values: dict, path: str,
             pose: tuple[float, float, float]) -> Ros2RobotSpec:
    namespace = values["namespace"].replace("{id}", rid).rstrip("/")
    if not NAMESPACE_PATTERN.fullmatch(namespace):
        raise ScenarioError(f"{path}.namespace" if path else "namespace",
                            f"{shown(namespace)} (with the id {shown(rid)}) is no ROS 2 "
                            "namespace: robot ids used in topics need letters, digits and '_'")

    def topic(name: str) -> str:
        return name if name.startswith("/") else f"{namespace}/{name}"
    origin = values["odom_origin"]
    return Ros2RobotSpec(topic(values["odom_topic"]), topic(values["cmd_vel_topic"]),
                         topic(values["scan_topic"]), values["cmd_vel_type"],
                         tuple(pose) if origin == "start" else tuple(origin))


def _check_distinct(robots: tuple[tuple[str, Ros2RobotSpec], ...], path: str) -> None:
    """Two robots on one odometry or command topic would drive each other."""
    for attribute in ("odom_topic", "cmd_vel_topic"):
        seen: dict[str, str] = {}
        for rid, spec in robots:
            name = getattr(spec, attribute)
            if name in seen:
                raise ScenarioError(path, f"robot {rid}'s {attribute} {name} is robot "
                                    f"{seen[name]}'s too (a namespace without {{id}}?)")
            seen[name] = rid


def ros2_to_dict(spec: Ros2Spec) -> dict:
    """Plain data that `read_ros2` reads back into `spec` (every robot's topics absolute)."""
    out: dict = {"frame": spec.frame, "reliability": spec.reliability, "depth": spec.depth,
                 "odometry_lost_after": spec.odometry_lost_after, "sensing": spec.sensing,
                 "scan_offset": list(spec.scan_offset), "tick": spec.tick,
                 "stamp_window": spec.stamp_window, "jump_tolerance": spec.jump_tolerance,
                 "velocity_tolerance": (None if spec.velocity_tolerance is None else
                                        list(spec.velocity_tolerance)),
                 "mismatch_lost_after": spec.mismatch_lost_after,
                 "robots": {rid: {"odom_topic": r.odom_topic, "cmd_vel_topic": r.cmd_vel_topic,
                                  "scan_topic": r.scan_topic, "cmd_vel_type": r.cmd_vel_type,
                                  "odom_origin": list(r.odom_origin)}
                            for rid, r in spec.robots}}
    if spec.domain_id is not None:
        out["domain_id"] = spec.domain_id
    if spec.odometry_max_age is not None:
        out["odometry_max_age"] = spec.odometry_max_age
    if spec.scan_sigma is not None:
        out["scan_sigma"] = spec.scan_sigma
    return out
