"""The scenario schema's types: typed, frozen dataclasses, one per section.

A scenario is everything a run needs: the robots, the communication graph, gains, the leader's
reference, obstacles, controller variants, sensing and actuator limits, faults and process
events. `protocol.scenario.parse.parse_scenario` builds one from plain data and
`protocol.scenario.serialise.scenario_to_dict` turns it back into plain data.

Units: metres, radians, seconds everywhere. Angles are in the world frame, counter-clockwise
from +x. Formation offsets `z` give where a robot's control point sits relative to the formation
centre: alpha_v = alpha - z, not eq. (26)'s alpha + z (docs/decisions.md D1).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Union

from faults.spec import FaultSpec

SCHEMA_VERSION = 1

Vec2 = tuple[float, float]


@dataclass(frozen=True)
class RobotSpec:
    id: str
    pose: tuple[float, float, float]
    """Initial pose of the wheel-axis centre: x [m], y [m], theta [rad]."""
    z: Vec2
    """Formation offset: control point relative to the formation centre [m]."""


@dataclass(frozen=True)
class Edge:
    a: str
    b: str
    weight: float = 1.0


@dataclass(frozen=True)
class Gains:
    gamma: float
    """Leader tracking gain [1/s]."""
    lam: float
    """Obstacle-avoidance gain lambda [1/s] (YAML key `lambda`)."""
    k: float
    """Consensus gain [1/s]."""


@dataclass(frozen=True)
class Quadrifolium:
    """m(t) = A [sin(4 pi t/T) cos(2 pi t/T), sin(4 pi t/T) sin(2 pi t/T)] + centre (Sec. 4.1)."""

    amplitude: float
    period: float
    center: Vec2 = (0.0, 0.0)
    kind: str = "quadrifolium"


@dataclass(frozen=True)
class Circle:
    """m(t) = centre + R [cos(2 pi t/T + phase), sin(2 pi t/T + phase)] (Secs. 4.2, 4.4.2)."""

    radius: float
    period: float
    center: Vec2 = (0.0, 0.0)
    phase: float = 0.0
    kind: str = "circle"


@dataclass(frozen=True)
class CosineLine:
    """Straight line from `start` to `end` timed by (1 - cos(pi t/T))/2, at rest after T (4.4.1)."""

    start: Vec2
    end: Vec2
    period: float
    kind: str = "cosine_line"


@dataclass(frozen=True)
class LineThenSinusoid:
    """Cosine-timed line start -> via over `line_duration`, then one sinusoidal cycle of
    `amplitude` from via to end over `sine_duration`, at rest at both joints (Sec. 4.3)."""

    start: Vec2
    via: Vec2
    end: Vec2
    line_duration: float
    sine_duration: float
    amplitude: float
    kind: str = "line_sinusoid"


@dataclass(frozen=True)
class ConstantPoint:
    point: Vec2
    kind: str = "constant"


ReferenceSpec = Union[Quadrifolium, Circle, CosineLine, LineThenSinusoid, ConstantPoint]


@dataclass(frozen=True)
class CircleObstacle:
    center: Vec2
    sigma: float
    """Security distance from the obstacle's surface [m]."""
    radius: float = 0.0
    """Physical radius [m]; 0 is a point (a thin column), as in the paper."""
    kind: str = "circle"


@dataclass(frozen=True)
class PolygonObstacle:
    vertices: tuple[Vec2, ...]
    """Convex polygon, counter-clockwise after parsing [m]."""
    sigma: float
    kind: str = "polygon"


ObstacleSpec = Union[CircleObstacle, PolygonObstacle]


DEFAULT_LAW = "model.laws.paper:robot_command"
"""The paper's law, the `controller.law` of a scenario that names none."""


@dataclass(frozen=True)
class ControllerSpec:
    transition: str = "continuous"
    """`continuous` (eq. 42 corrected so that h = 0 gives (32)/(33), docs/decisions.md D2) or
    `literal` (eq. 42 as printed)."""
    release: str = "inward"
    """`inward` (wanted while rho <= sigma and the formation velocity points inward,
    docs/decisions.md D3) or `paper` (release only when rho > sigma)."""
    neighbour_velocity: str = "delayed"
    """`delayed` (one sample old, as in the paper) or `exact` (exchange rounds within a step)."""
    exact_tolerance: float = 1e-9
    """Exact mode stops when no follower velocity changed by more than this [m/s]."""
    exact_max_rounds: int = 100
    law: str = DEFAULT_LAW
    """The control law, `package.module:function` (`model.law`: the contract a law keeps)."""


@dataclass(frozen=True)
class SensingSpec:
    mode: str = "ideal"
    """`ideal` (exact nearest point) or `range_finder` (simulated scanning range finder)."""
    beams: int = 360
    max_range: float = 4.0
    noise_std: float = 0.0
    """Standard deviation of additive range noise [m]."""
    seed: int = 0


@dataclass(frozen=True)
class LimitsSpec:
    v_max: float | None = None
    """Translational speed limit [m/s], applied by the world (None: no limit)."""
    omega_max: float | None = None
    """Angular speed limit [rad/s] (None: no limit)."""


@dataclass(frozen=True)
class MetricsSpec:
    startup_window: float = 5.0
    """Velocity-continuity metrics ignore the first seconds of a run [s]."""
    accel_jump_threshold: float = 2.0
    """A step whose |dv| / dt exceeds this is a velocity jump [m/s^2] (2.0: 0.05 m/s in one
    25 ms step); an acceleration, so a dt sweep counts the same motion the same way."""
    alpha_jump_threshold: float = 20.0
    """A step whose |domega| / dt exceeds this is a velocity jump [rad/s^2] (20: 0.5 rad/s in
    one 25 ms step)."""


PROCESS_ACTIONS = ("kill", "restart", "freeze", "thaw")


@dataclass(frozen=True)
class ProcessEvent:
    """A process fault the orchestrator's nemesis carries out during a run."""

    action: str
    """`kill` (SIGKILL the robot's process), `restart` (start it again: it rejoins with a fresh
    memory), `freeze` (SIGSTOP: the fleet notices when its lease runs out) or `thaw` (SIGCONT:
    it rebuilds its session and rejoins with the memory it had when frozen)."""
    robot: str
    at: float
    """Sim time [s]; in lockstep the world stops at that step until it is done."""


@dataclass(frozen=True)
class RobotLossSpec:
    """What happens when a robot process is lost."""

    action: str = "abort"
    """`abort` the run with an error, or `continue` without it."""
    command: str = "stop"
    """What the world applies to a lost robot's body: `stop`, or `hold` its last command..."""
    hold_s: float = 1.0
    """...for at most this long [s], then stop."""


@dataclass(frozen=True)
class Ros2RobotSpec:
    """One robot's ROS 2 interface, resolved (absolute topic names)."""

    odom_topic: str
    """`nav_msgs/Odometry` of the robot's body (its pose in `Ros2Spec.frame`)."""
    cmd_vel_topic: str
    """Where its velocity commands go."""
    scan_topic: str
    """Its `sensor_msgs/LaserScan` (read with `sensing.mode: range_finder`)."""
    cmd_vel_type: str = "TwistStamped"
    """`TwistStamped` (Nav2, TurtleBot3 and Gazebo on Jazzy and later) or `Twist`."""
    odom_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Where the origin of the robot's odometry frame lies in the fleet's frame (x, y, theta):
    a robot whose odometry starts at zero where it was switched on, placed at its scenario
    pose, has that pose here (`odom_origin: start`)."""


@dataclass(frozen=True)
class Ros2Spec:
    """How a ROS 2 world (`fleet run --world ros2`) and `fleet ros2-sim` meet the robots."""

    domain_id: int | None = None
    """ROS_DOMAIN_ID of the nodes (None: the environment's, else 0)."""
    frame: str = "odom"
    """The fixed frame of the odometry and of what `--ros2-publish` sends (REP-105 `odom`)."""
    reliability: str = "reliable"
    """QoS reliability of every topic: `reliable` or `best_effort`."""
    depth: int = 10
    """QoS history depth (keep last)."""
    odometry_max_age: float | None = None
    """An odometry older than this at a step counts as a lost sensing [s] (None: 2 dt)."""
    odometry_lost_after: float = 1.0
    """A robot whose odometry has not come for this long is lost (`on_robot_loss`) [s]."""
    robots: tuple[tuple[str, Ros2RobotSpec], ...] = ()
    """Every robot's interface, in the scenario's order."""
    sensing: str = "scenario"
    """Where a robot's obstacle reading comes from: `scenario` (the scenario's obstacles and the
    other robots at the reported poses, as `sensing.mode` says) or `scan` (the robot's own
    `sensor_msgs/LaserScan`; the default with `sensing.mode: range_finder`)."""
    scan_sigma: float | None = None
    """`scan`: the security distance of every scanned point [m] (None: robot_security_distance;
    a scan does not say what it hit)."""
    scan_offset: tuple[float, float] = (0.0, 0.0)
    """`scan`: where the scanner sits in the robot's frame [m] (x forward, y left)."""
    tick: str = "odometry"
    """Realtime: `odometry` (the world's ticks move, at the same period, to just after the
    newest odometry: `world.tick_phase`) or `clock` (ticks at start + k dt, whatever the
    phase of the odometry)."""
    stamp_window: float = 1.0
    """Realtime: an odometry stamped farther than this from the world's clock is rejected [s]
    (the robots' clocks kept within it, by NTP or chrony)."""
    jump_tolerance: float = 0.05
    """How far a pose may move beyond what the robot's speed allows between two odometries
    before the newer is rejected as a jump [m]."""
    velocity_tolerance: tuple[float, float] | None = (0.05, 0.25)
    """How far the velocity an odometry reports may be from the commands sent [m/s, rad/s]
    (None: odometry that reports no velocity; nothing is checked)."""
    mismatch_lost_after: float = 0.5
    """A robot whose reported velocity has not fit its commands for this long is lost [s]."""

    def max_age(self, dt: float) -> float:
        return 2 * dt if self.odometry_max_age is None else self.odometry_max_age

    def robot(self, robot_id: str) -> Ros2RobotSpec:
        return dict(self.robots)[robot_id]


@dataclass(frozen=True)
class Scenario:
    name: str
    robots: tuple[RobotSpec, ...]
    leader: str
    edges: tuple[Edge, ...]
    gains: Gains
    control_point_distance: float
    dt: float
    duration: float
    transition_time: float
    reference: ReferenceSpec
    obstacles: tuple[ObstacleSpec, ...] = ()
    robot_security_distance: float = 0.4
    robot_radius: float = 0.105
    controller: ControllerSpec = field(default_factory=ControllerSpec)
    sensing: SensingSpec = field(default_factory=SensingSpec)
    limits: LimitsSpec = field(default_factory=LimitsSpec)
    metrics: MetricsSpec = field(default_factory=MetricsSpec)
    faults: tuple[FaultSpec, ...] = ()
    process_events: tuple[ProcessEvent, ...] = ()
    on_robot_loss: RobotLossSpec = field(default_factory=RobotLossSpec)
    seed: int = 0
    """Seed of every fault decision."""
    schema: int = SCHEMA_VERSION
    placement: tuple[tuple[str, str], ...] = ()
    """Process (`world`, `dashboard` or a robot id) -> the `fleet host` it runs on, for runs
    across machines; processes not named are placed by `fleet run --hosts`."""
    ros2: Ros2Spec | None = None
    """The `ros2` section as written (None: none; `sections.ros2.ros2_of` gives its defaults)."""

    # The cached maps below live in the instance's __dict__, outside the dataclass fields, so
    # equality, hashing and repr see only the fields.

    @cached_property
    def robot_ids(self) -> tuple[str, ...]:
        return tuple(r.id for r in self.robots)

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))

    @cached_property
    def _index(self) -> dict[str, int]:
        index: dict[str, int] = {}
        for i, rid in enumerate(self.robot_ids):
            index.setdefault(rid, i)
        return index

    @cached_property
    def _neighbours(self) -> dict[str, tuple[tuple[str, float], ...]]:
        weights: dict[str, dict[str, float]] = {}
        for e in self.edges:
            weights.setdefault(e.a, {})[e.b] = e.weight
            weights.setdefault(e.b, {})[e.a] = e.weight
        index = self._index
        return {rid: tuple(sorted(((r, w) for r, w in nbrs.items() if r in index),
                                  key=lambda item: index[item[0]]))
                for rid, nbrs in weights.items()}

    def index_of(self, robot_id: str) -> int:
        """Position of a robot in `robots` (ValueError if it is not one)."""
        try:
            return self._index[robot_id]
        except KeyError:
            raise ValueError(f"{robot_id!r} is not a robot of scenario {self.name!r}") from None

    def neighbours(self, robot_id: str) -> tuple[tuple[str, float], ...]:
        """(neighbour id, weight) in a fixed order: the order of `robots`."""
        return self._neighbours.get(robot_id, ())

    def neighbour_ids(self, robot_id: str) -> list[str]:
        """The neighbours' ids, in the order of `neighbours`."""
        return [nid for nid, _ in self.neighbours(robot_id)]
