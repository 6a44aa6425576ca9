"""Scenario schema: typed, frozen, validated, serialisable.

A scenario is everything a run needs: the robots, the communication graph, gains, the leader's
reference, obstacles, controller variants, sensing and actuator limits. `parse_scenario` turns a
plain mapping (from YAML, or from the wire) into a `Scenario` and rejects bad input with a
`ScenarioError` naming the key path; `scenario_to_dict` is its inverse, so
`parse_scenario(scenario_to_dict(s)) == s`.

Units: metres, radians, seconds everywhere. Angles are in the world frame, counter-clockwise
from +x. Formation offsets `z` give where a robot's control point sits relative to the formation
centre: alpha_v = alpha - z, not eq. (26)'s alpha + z (docs/decisions.md D1).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Mapping, Union

SCHEMA_VERSION = 1
ROBOT_ID_PATTERN = re.compile(r"[a-z0-9_-]{1,32}")
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
"""A scenario's name is the run folder's name (`runs/<name>`): one path component, never `..`,
`.`, a hidden name or an absolute path."""

# Hard limits, checked before anything of that size is built; far above any real run, they
# turn a typo (an extra zero or six) into an error instead of a run that eats the machine.
MAX_ROBOTS = 100_000
MAX_EDGES = 1_000_000
MAX_STEPS = 10_000_000
"""duration / dt"""
MAX_OBSTACLES = 1_000
MAX_POLYGON_VERTICES = 1_000
MAX_BEAMS = 10_000
MAX_EXACT_ROUNDS = 10_000
MAX_FAULTS = 1_000
MAX_PROCESS_EVENTS = 10_000


class ScenarioError(ValueError):
    """A scenario that cannot be run; the message names the source and the key path."""

    def __init__(self, key_path: str, message: str, source: str = "<scenario>") -> None:
        self.key_path = key_path
        self.reason = message
        self.source = source
        super().__init__(f"{source}: {key_path}: {message}" if key_path else f"{source}: {message}")

    def with_source(self, source: str) -> "ScenarioError":
        return ScenarioError(self.key_path, self.reason, source)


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


@dataclass(frozen=True)
class FaultSpec:
    """One fault model on a set of directed links, active over [start, stop) of sim time."""

    model: str
    """A registered fault model (see `faults`)."""
    params: tuple[tuple[str, Any], ...] = ()
    """Model parameters, sorted by name (units in their names)."""
    kinds: tuple[str, ...] = ("state", "cmd")
    """Link kinds it applies to."""
    senders: tuple[str, ...] = ()
    """Only links from these processes (empty: any)."""
    receivers: tuple[str, ...] = ()
    """Only links to these processes (empty: any)."""
    start: float = 0.0
    """[s]"""
    stop: float = math.inf
    """[s]"""


PROCESS_ACTIONS = ("kill", "restart", "freeze", "thaw")
_PROCESS_AFTER = {"kill": "killed", "restart": "running", "freeze": "frozen", "thaw": "running"}
_PROCESS_NEXT = {"running": ("kill", "freeze"), "killed": ("restart",), "frozen": ("thaw",)}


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


# ---------------------------------------------------------------------------------------------
# Parsing


class _Node:
    """A mapping being read, remembering its key path and which keys were consumed."""

    def __init__(self, value: Any, path: str) -> None:
        if not isinstance(value, Mapping):
            raise ScenarioError(path, f"expected a mapping, got {_type_name(value)}")
        self.value = value
        self.path = path
        self.used: set[str] = set()

    def sub(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def has(self, key: str) -> bool:
        return key in self.value

    def raw(self, key: str, default: Any = ...) -> Any:
        self.used.add(key)
        if key not in self.value:
            if default is ...:
                raise ScenarioError(self.sub(key), "missing required key")
            return default
        return self.value[key]

    def number(self, key: str, default: Any = ..., *, positive: bool = False,
               non_negative: bool = False) -> float:
        value = self.raw(key, default)
        if value is None and default is None:
            return value  # an optional number left unset
        return _number(value, self.sub(key), positive=positive, non_negative=non_negative)

    def integer(self, key: str, default: Any = ..., *, minimum: int | None = None,
                maximum: int | None = None) -> int:
        value = self.raw(key, default)
        path = self.sub(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(path, f"expected an integer, got {_type_name(value)}")
        if minimum is not None and value < minimum:
            raise ScenarioError(path, f"must be >= {minimum}, got {value}")
        if maximum is not None and value > maximum:
            raise ScenarioError(path, f"must be <= {maximum} (the limit of this program), "
                                f"got {value}")
        return value

    def string(self, key: str, default: Any = ..., choices: tuple[str, ...] | None = None) -> str:
        value = self.raw(key, default)
        path = self.sub(key)
        if not isinstance(value, str):
            raise ScenarioError(path, f"expected a string, got {_type_name(value)}")
        if choices is not None and value not in choices:
            raise ScenarioError(path, f"must be one of {', '.join(choices)}; got {value!r}")
        return value

    def vec2(self, key: str, default: Any = ...) -> Vec2:
        value = self.raw(key, default)
        return _vec(value, self.sub(key), 2)  # type: ignore[return-value]

    def node(self, key: str, default_empty: bool = True) -> "_Node":
        value = self.raw(key, {} if default_empty else ...)
        return _Node(value, self.sub(key))

    def finish(self) -> None:
        unknown = [k for k in self.value if k not in self.used]
        if unknown:
            key = unknown[0]
            known = sorted(self.used)
            raise ScenarioError(self.sub(str(key)), f"unknown key (known here: {', '.join(known)})")


def _type_name(value: Any) -> str:
    return "null" if value is None else type(value).__name__


def _number(value: Any, path: str, *, positive: bool = False, non_negative: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(path, f"expected a number, got {_type_name(value)} {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ScenarioError(path, f"must be a finite number, got {value}")
    if positive and value <= 0:
        raise ScenarioError(path, f"must be > 0, got {value:g}")
    if non_negative and value < 0:
        raise ScenarioError(path, f"must be >= 0, got {value:g}")
    return value


def _vec(value: Any, path: str, n: int) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise ScenarioError(path, f"expected a list of {n} numbers, got {value!r}")
    return tuple(_number(v, f"{path}[{i}]") for i, v in enumerate(value))


def _list(value: Any, path: str) -> list[Any]:
    if not isinstance(value, (list, tuple)):
        raise ScenarioError(path, f"expected a list, got {_type_name(value)}")
    return list(value)


def _check_count(count: int, limit: int, path: str, what: str) -> None:
    if count > limit:
        raise ScenarioError(path, f"{count} {what}; at most {limit} (the limit of this program)")


def _some(items: list[str], sep: str = ", ", shown: int = 10) -> str:
    """The first `shown` items joined, and how many more (messages stay one readable line)."""
    more = f"{sep}... ({len(items) - shown} more)" if len(items) > shown else ""
    return sep.join(items[:shown]) + more


def _parse_robot(value: Any, path: str) -> RobotSpec:
    n = _Node(value, path)
    robot_id = n.raw("id")
    if not isinstance(robot_id, str) or not ROBOT_ID_PATTERN.fullmatch(robot_id):
        raise ScenarioError(n.sub("id"), f"robot id {robot_id!r} must match [a-z0-9_-]{{1,32}} "
                            "(it is used as a Zenoh key chunk)")
    pose = _vec(n.raw("pose"), n.sub("pose"), 3)
    z = n.vec2("z")
    n.finish()
    return RobotSpec(robot_id, pose, z)  # type: ignore[arg-type]


def _parse_edge(value: Any, path: str) -> Edge:
    if isinstance(value, Mapping):
        n = _Node(value, path)
        a, b = n.raw("a"), n.raw("b")
        weight = n.number("weight", 1.0)
        n.finish()
    elif isinstance(value, (list, tuple)) and len(value) in (2, 3):
        a, b = value[0], value[1]
        weight = _number(value[2], f"{path}[2]") if len(value) == 3 else 1.0
    else:
        raise ScenarioError(path, f"expected [a, b] or [a, b, weight] or {{a, b, weight}}, "
                            f"got {value!r}")
    for key, end in (("a", a), ("b", b)):
        if not isinstance(end, str):
            raise ScenarioError(f"{path}.{key}", f"expected a robot id, got {end!r}")
    if weight <= 0:
        raise ScenarioError(f"{path}.weight", f"edge weight must be > 0, got {weight:g}")
    return Edge(a, b, weight)


def _parse_reference(value: Any, path: str) -> ReferenceSpec:
    n = _Node(value, path)
    kind = n.string("kind", choices=("quadrifolium", "circle", "cosine_line", "line_sinusoid",
                                     "constant"))
    ref: ReferenceSpec
    if kind == "quadrifolium":
        ref = Quadrifolium(n.number("amplitude", positive=True), n.number("period", positive=True),
                           n.vec2("center", (0.0, 0.0)))
    elif kind == "circle":
        ref = Circle(n.number("radius", positive=True), n.number("period", positive=True),
                     n.vec2("center", (0.0, 0.0)), n.number("phase", 0.0))
    elif kind == "cosine_line":
        ref = CosineLine(n.vec2("start"), n.vec2("end"), n.number("period", positive=True))
    elif kind == "line_sinusoid":
        ref = LineThenSinusoid(n.vec2("start"), n.vec2("via"), n.vec2("end"),
                               n.number("line_duration", positive=True),
                               n.number("sine_duration", positive=True),
                               n.number("amplitude"))
    else:
        ref = ConstantPoint(n.vec2("point"))
    n.finish()
    return ref


def _cross(o: Vec2, a: Vec2, b: Vec2) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def _parse_obstacle(value: Any, path: str) -> ObstacleSpec:
    n = _Node(value, path)
    kind = n.string("kind", choices=("circle", "polygon"))
    obstacle: ObstacleSpec
    if kind == "circle":
        obstacle = CircleObstacle(n.vec2("center"), n.number("sigma", positive=True),
                                  n.number("radius", 0.0, non_negative=True))
    else:
        raw = _list(n.raw("vertices"), n.sub("vertices"))
        _check_count(len(raw), MAX_POLYGON_VERTICES, n.sub("vertices"), "vertices")
        vertices = [_vec(v, f"{n.sub('vertices')}[{i}]", 2) for i, v in enumerate(raw)]
        if len(vertices) < 3:
            raise ScenarioError(n.sub("vertices"), f"a polygon needs at least 3 vertices, "
                                f"got {len(vertices)}")
        m = len(vertices)
        turns = [_cross(vertices[i], vertices[(i + 1) % m], vertices[(i + 2) % m])  # type: ignore[arg-type]
                 for i in range(m)]
        scale = max(max(abs(c) for v in vertices for c in v), 1.0)
        eps = 1e-12 * scale * scale
        if any(abs(t) <= eps for t in turns):
            raise ScenarioError(n.sub("vertices"), "degenerate polygon (repeated or collinear "
                                "vertices, or zero area)")
        if not (all(t > 0 for t in turns) or all(t < 0 for t in turns)):
            raise ScenarioError(n.sub("vertices"), "polygon is not convex (the paper's "
                                "avoidance needs convex obstacles)")
        winding = sum(vertices[i][0] * vertices[(i + 1) % m][1] - vertices[(i + 1) % m][0]
                      * vertices[i][1] for i in range(m))
        if winding < 0:
            vertices.reverse()
        if _polygon_self_intersects(vertices):  # type: ignore[arg-type]
            raise ScenarioError(n.sub("vertices"), "polygon is not convex (its edges cross)")
        obstacle = PolygonObstacle(tuple(vertices), n.number("sigma", positive=True))  # type: ignore[arg-type]
    n.finish()
    return obstacle


def _polygon_self_intersects(vertices: list[Vec2]) -> bool:
    """A star polygon turns the same way at every vertex; its total turning exceeds 2 pi."""
    m = len(vertices)
    total = 0.0
    for i in range(m):
        a, b, c = vertices[i], vertices[(i + 1) % m], vertices[(i + 2) % m]
        h1 = math.atan2(b[1] - a[1], b[0] - a[0])
        h2 = math.atan2(c[1] - b[1], c[0] - b[0])
        turn = (h2 - h1 + math.pi) % (2 * math.pi) - math.pi
        total += turn
    return abs(total) > 2 * math.pi + 1e-6


def parse_scenario(data: Any, source: str = "<scenario>") -> Scenario:
    """Validate a plain mapping into a `Scenario`; raises `ScenarioError` naming the key path."""
    try:
        return _parse_scenario(data)
    except ScenarioError as err:
        raise err.with_source(source) from None


def _parse_scenario(data: Any) -> Scenario:
    root = _Node(data, "")
    schema = root.integer("schema", SCHEMA_VERSION)
    if schema != SCHEMA_VERSION:
        raise ScenarioError("schema", f"unsupported schema version {schema} "
                            f"(this program reads {SCHEMA_VERSION})")
    name = root.string("name", "scenario")
    if not NAME_PATTERN.fullmatch(name):
        raise ScenarioError("name", f"{name!r} must be 1 to 64 letters, digits, '.', '_' or "
                            "'-', starting with a letter or digit (it names the run folder "
                            "runs/<name>)")

    robots_raw = _list(root.raw("robots"), "robots")
    if not robots_raw:
        raise ScenarioError("robots", "at least one robot is needed")
    _check_count(len(robots_raw), MAX_ROBOTS, "robots", "robots")
    robots = tuple(_parse_robot(r, f"robots[{i}]") for i, r in enumerate(robots_raw))
    seen: dict[str, int] = {}
    for i, r in enumerate(robots):
        if r.id in seen:
            raise ScenarioError(f"robots[{i}].id", f"duplicate robot id {r.id!r} "
                                f"(also robots[{seen[r.id]}])")
        seen[r.id] = i

    leader = root.raw("leader")
    if not isinstance(leader, str) or leader not in seen:
        raise ScenarioError("leader", f"leader {leader!r} is not one of the robots "
                            f"({_some(list(seen))})")

    graph = root.node("graph", default_empty=False)
    edges_raw = _list(graph.raw("edges", []), "graph.edges")
    graph.finish()
    _check_count(len(edges_raw), MAX_EDGES, "graph.edges", "edges")
    edges = tuple(_parse_edge(e, f"graph.edges[{i}]") for i, e in enumerate(edges_raw))
    pairs: dict[frozenset[str], int] = {}
    for i, e in enumerate(edges):
        for end in (e.a, e.b):
            if end not in seen:
                raise ScenarioError(f"graph.edges[{i}]", f"edge to unknown robot {end!r}")
        if e.a == e.b:
            raise ScenarioError(f"graph.edges[{i}]", f"self-loop on {e.a!r}")
        pair = frozenset((e.a, e.b))
        if pair in pairs:
            raise ScenarioError(f"graph.edges[{i}]", f"duplicate edge {e.a}-{e.b} "
                                f"(also graph.edges[{pairs[pair]}])")
        pairs[pair] = i
    components = graph_components([r.id for r in robots], edges)
    if len(components) > 1:
        listed = _some(["{" + _some(c) + "}" for c in components], sep="; ")
        raise ScenarioError("graph.edges", f"the communication graph is disconnected; "
                            f"{len(components)} components: {listed}")

    g = root.node("gains", default_empty=False)
    gains = Gains(g.number("gamma", positive=True), g.number("lambda", positive=True),
                  g.number("k", positive=True))
    g.finish()

    d = root.number("control_point_distance", positive=True)
    dt = root.number("dt", positive=True)
    duration = root.number("duration", positive=True)
    if duration < dt:
        raise ScenarioError("duration", f"must be at least one step (dt = {dt:g}), "
                            f"got {duration:g}")
    if duration / dt > MAX_STEPS + 0.5:
        raise ScenarioError("duration", f"{duration:g} s in steps of dt = {dt:g} s is "
                            f"{duration / dt:.3g} steps; at most {MAX_STEPS:.0e} steps "
                            "(a shorter duration or a larger dt)")
    t_d = root.number("transition_time", positive=True)
    reference = _parse_reference(root.raw("reference"), "reference")
    obstacles_raw = _list(root.raw("obstacles", []), "obstacles")
    _check_count(len(obstacles_raw), MAX_OBSTACLES, "obstacles", "obstacles")
    obstacles = tuple(_parse_obstacle(o, f"obstacles[{i}]") for i, o in enumerate(obstacles_raw))
    robot_sigma = root.number("robot_security_distance", 0.4, positive=True)
    robot_radius = root.number("robot_radius", 0.105, positive=True)

    c = root.node("controller")
    controller = ControllerSpec(
        c.string("transition", "continuous", ("continuous", "literal")),
        c.string("release", "inward", ("inward", "paper")),
        c.string("neighbour_velocity", "delayed", ("delayed", "exact")),
        c.number("exact_tolerance", 1e-9, positive=True),
        c.integer("exact_max_rounds", 100, minimum=1, maximum=MAX_EXACT_ROUNDS),
    )
    c.finish()

    s = root.node("sensing")
    sensing = SensingSpec(
        s.string("mode", "ideal", ("ideal", "range_finder")),
        s.integer("beams", 360, minimum=4, maximum=MAX_BEAMS),
        s.number("max_range", 4.0, positive=True),
        s.number("noise_std", 0.0, non_negative=True),
        s.integer("seed", 0, minimum=0),
    )
    s.finish()
    if sensing.mode == "range_finder":
        for i, o in enumerate(obstacles):
            if isinstance(o, CircleObstacle) and o.radius <= 0:
                raise ScenarioError(f"obstacles[{i}].radius", "must be > 0 with "
                                    "sensing.mode range_finder (a beam cannot hit a point)")
            if o.sigma >= sensing.max_range:
                raise ScenarioError(f"obstacles[{i}].sigma", f"must be below "
                                    f"sensing.max_range ({sensing.max_range:g})")

    lim = root.node("limits")
    limits = LimitsSpec(lim.number("v_max", None, positive=True),
                        lim.number("omega_max", None, positive=True))
    lim.finish()

    faults_raw = _list(root.raw("faults", []), "faults")
    _check_count(len(faults_raw), MAX_FAULTS, "faults", "faults")
    robot_set = set(seen)
    faults = tuple(_parse_fault(f, f"faults[{i}]", robot_set) for i, f in enumerate(faults_raw))
    seed = root.integer("seed", 0, minimum=0)
    if faults and controller.neighbour_velocity == "exact":
        raise ScenarioError("faults", "network faults need controller.neighbour_velocity: "
                            "delayed (exchange rounds under faults are not modelled)")

    events = []
    last_event: dict[str, ProcessEvent] = {}
    events_raw = _list(root.raw("process_events", []), "process_events")
    _check_count(len(events_raw), MAX_PROCESS_EVENTS, "process_events", "process events")
    for i, raw_event in enumerate(events_raw):
        e = _Node(raw_event, f"process_events[{i}]")
        action = e.string("action", choices=PROCESS_ACTIONS)
        robot = e.raw("robot")
        if robot not in seen:
            raise ScenarioError(e.sub("robot"), f"{robot!r} is not one of the robots")
        at = e.number("at", non_negative=True)
        if at >= duration:
            raise ScenarioError(e.sub("at"), f"must be before the end of the run "
                                f"({duration:g} s), got {at:g}")
        e.finish()
        before = last_event.get(robot)
        if before is not None and before.at >= at:
            raise ScenarioError(e.sub("at"), f"events of {robot!r} must be in time order, "
                                f"got {at:g} after {before.at:g}")
        state = _PROCESS_AFTER[before.action] if before is not None else "running"
        if action not in _PROCESS_NEXT[state]:
            raise ScenarioError(e.sub("action"), f"{robot!r} is {state} at {at:g} s; its next "
                                f"event can only be {' or '.join(_PROCESS_NEXT[state])} "
                                f"(a restart follows a kill, a thaw a freeze)")
        event = ProcessEvent(action, robot, at)
        events.append(event)
        last_event[robot] = event
    for robot in sorted(last_event, key=seen.__getitem__):
        last = last_event[robot]
        if last.action == "freeze":
            raise ScenarioError("process_events", f"{robot!r} is frozen at {last.at:g} s and "
                                "never thawed (add a thaw before the end)")
    place = root.node("placement")
    placement = []
    for process in sorted(map(str, place.value)):
        if process not in seen and process not in ("world", "dashboard"):
            raise ScenarioError(f"placement.{process}", "not a process of this run (world, "
                                "dashboard or a robot id)")
        host = place.raw(process)
        if not isinstance(host, str) or not re.fullmatch(r"[a-z0-9_-]{1,64}", host):
            raise ScenarioError(f"placement.{process}", f"a host name ([a-z0-9_-]{{1,64}}), "
                                f"got {host!r}")
        placement.append((process, host))
    place.finish()
    placement = tuple(placement)
    loss = root.node("on_robot_loss")
    on_loss = RobotLossSpec(loss.string("action", "abort", ("abort", "continue")),
                            loss.string("command", "stop", ("stop", "hold")),
                            loss.number("hold_s", 1.0, non_negative=True))
    loss.finish()
    if events and on_loss.action != "continue":
        raise ScenarioError("process_events", "killing a robot needs on_robot_loss.action: "
                            "continue (with abort the run would end there)")
    if events and controller.neighbour_velocity == "exact":
        raise ScenarioError("process_events", "process events need "
                            "controller.neighbour_velocity: delayed")

    mt = root.node("metrics")
    metrics = MetricsSpec(mt.number("startup_window", 5.0, non_negative=True),
                          mt.number("accel_jump_threshold", 2.0, positive=True),
                          mt.number("alpha_jump_threshold", 20.0, positive=True))
    mt.finish()
    root.finish()

    scenario = Scenario(name, robots, leader, edges, gains, d, dt, duration, t_d, reference,
                        obstacles, robot_sigma, robot_radius, controller, sensing, limits, metrics,
                        faults, tuple(events), on_loss, seed, schema, placement)
    from protocol.scenario_checks import check_starts  # it builds on this module
    check_starts(scenario)
    return scenario


_FAULT_KEYS = {"model", "kinds", "senders", "receivers", "start", "stop"}
def _parse_fault(value: Any, path: str, robot_ids: set[str]) -> FaultSpec:
    from faults.base import LINK_KINDS, make  # faults is pure; imported late to keep it optional
    n = _Node(value, path)
    model = n.string("model")
    # Network faults default to the links between processes that stand for radio links; the
    # sensing link stands for a robot's own sensors, so faults on it are asked for by name.
    default_kinds = ["sense"] if model == "sensor" else ["state", "cmd"]
    kinds = tuple(_list(n.raw("kinds", default_kinds), n.sub("kinds")))
    for i, kind in enumerate(kinds):
        if kind not in LINK_KINDS:
            raise ScenarioError(f"{n.sub('kinds')}[{i}]", f"link kind {kind!r} is not one of "
                                f"{', '.join(LINK_KINDS)}")
        if model == "sensor" and kind != "sense":
            raise ScenarioError(f"{n.sub('kinds')}[{i}]", "the sensor fault acts on range "
                                "readings: only on 'sense' links")
    ends = {}
    for key in ("senders", "receivers"):
        names = tuple(_list(n.raw(key, []), n.sub(key)))
        for i, name in enumerate(names):
            if name not in robot_ids and name != "world":
                raise ScenarioError(f"{n.sub(key)}[{i}]", f"{name!r} is neither a robot nor "
                                    "the world")
        ends[key] = names
    start = n.number("start", 0.0, non_negative=True)
    stop = n.number("stop", None)
    stop = math.inf if stop is None else stop
    if stop <= start:
        raise ScenarioError(n.sub("stop"), f"must be after start ({start:g}), got {stop:g}")
    params = {k: v for k, v in n.value.items() if k not in _FAULT_KEYS}
    n.used.update(params)
    n.finish()
    try:
        make(model, **params)
    except ValueError as err:
        raise ScenarioError(path, str(err)) from None
    return FaultSpec(model, tuple(sorted(params.items())), kinds, ends["senders"],
                     ends["receivers"], start, stop)


def graph_components(ids: list[str], edges: tuple[Edge, ...]) -> list[list[str]]:
    """Connected components of the graph on `ids` (edges to other ids are ignored), each in
    the order of `ids`."""
    adjacency: dict[str, set[str]] = {i: set() for i in ids}
    for e in edges:
        if e.a in adjacency and e.b in adjacency:
            adjacency[e.a].add(e.b)
            adjacency[e.b].add(e.a)
    position = {rid: i for i, rid in reversed(list(enumerate(ids)))}
    seen: set[str] = set()
    components = []
    for start in ids:
        if start in seen:
            continue
        stack, comp = [start], []
        seen.add(start)
        while stack:
            node = stack.pop()
            comp.append(node)
            for nxt in adjacency[node]:
                if nxt not in seen:
                    seen.add(nxt)
                    stack.append(nxt)
        components.append(sorted(comp, key=position.__getitem__))
    return components


def obstacle_distance(o: ObstacleSpec, p: Vec2) -> float:
    """Signed distance from point p to the obstacle's surface (negative inside)."""
    if isinstance(o, CircleObstacle):
        return math.hypot(p[0] - o.center[0], p[1] - o.center[1]) - o.radius
    best = math.inf
    inside = True
    v = o.vertices
    for i in range(len(v)):
        a, b = v[i], v[(i + 1) % len(v)]
        ex, ey = b[0] - a[0], b[1] - a[1]
        t = max(0.0, min(1.0, ((p[0] - a[0]) * ex + (p[1] - a[1]) * ey) / (ex * ex + ey * ey)))
        best = min(best, math.hypot(p[0] - a[0] - t * ex, p[1] - a[1] - t * ey))
        if ex * (p[1] - a[1]) - ey * (p[0] - a[0]) < 0:
            inside = False
    return -best if inside else best


# ---------------------------------------------------------------------------------------------
# Serialising


def _reference_to_dict(ref: ReferenceSpec) -> dict[str, Any]:
    out: dict[str, Any] = {"kind": ref.kind}
    for key, value in vars(ref).items():
        if key != "kind":
            out[key] = list(value) if isinstance(value, tuple) else value
    return out


def _obstacle_to_dict(o: ObstacleSpec) -> dict[str, Any]:
    if isinstance(o, CircleObstacle):
        return {"kind": "circle", "center": list(o.center), "sigma": o.sigma, "radius": o.radius}
    return {"kind": "polygon", "vertices": [list(v) for v in o.vertices], "sigma": o.sigma}


def scenario_to_dict(s: Scenario) -> dict[str, Any]:
    """Plain data (lists, dicts, floats, strings) that `parse_scenario` reads back unchanged."""
    c, se, lim, mt = s.controller, s.sensing, s.limits, s.metrics
    return {
        "schema": s.schema,
        "name": s.name,
        "robots": [{"id": r.id, "pose": list(r.pose), "z": list(r.z)} for r in s.robots],
        "leader": s.leader,
        "graph": {"edges": [[e.a, e.b, e.weight] for e in s.edges]},
        "gains": {"gamma": s.gains.gamma, "lambda": s.gains.lam, "k": s.gains.k},
        "control_point_distance": s.control_point_distance,
        "dt": s.dt,
        "duration": s.duration,
        "transition_time": s.transition_time,
        "reference": _reference_to_dict(s.reference),
        "obstacles": [_obstacle_to_dict(o) for o in s.obstacles],
        "robot_security_distance": s.robot_security_distance,
        "robot_radius": s.robot_radius,
        "controller": {"transition": c.transition, "release": c.release,
                       "neighbour_velocity": c.neighbour_velocity,
                       "exact_tolerance": c.exact_tolerance,
                       "exact_max_rounds": c.exact_max_rounds},
        "sensing": {"mode": se.mode, "beams": se.beams, "max_range": se.max_range,
                    "noise_std": se.noise_std, "seed": se.seed},
        "limits": {"v_max": lim.v_max, "omega_max": lim.omega_max},
        "metrics": {"startup_window": mt.startup_window,
                    "accel_jump_threshold": mt.accel_jump_threshold,
                    "alpha_jump_threshold": mt.alpha_jump_threshold},
        "faults": [{"model": f.model, **{k: list(v) if isinstance(v, tuple) else v
                                         for k, v in f.params},
                    "kinds": list(f.kinds), "senders": list(f.senders),
                    "receivers": list(f.receivers), "start": f.start,
                    "stop": None if math.isinf(f.stop) else f.stop} for f in s.faults],
        "process_events": [{"action": e.action, "robot": e.robot, "at": e.at}
                           for e in s.process_events],
        "on_robot_loss": {"action": s.on_robot_loss.action, "command": s.on_robot_loss.command,
                          "hold_s": s.on_robot_loss.hold_s},
        "seed": s.seed,
        **({"placement": dict(s.placement)} if s.placement else {}),
    }
