"""What the ROS 2 world believes of a robot's odometry and of who commands it (pure: no rclpy).

DDS without SROS2 authenticates nobody: any node on the domain may publish on a robot's
odometry or command topic. The world cannot stop that, but it can refuse to be steered by it:

- `OdometryGate`: one robot's odometry is used only if its frame is the configured one, its
  stamp lies within a window around the world's clock (lockstep: it is the step's), it is no
  older than the newest taken, and the pose has moved no farther since the last one than the
  robot can move in the time between their stamps;
- `VelocityGate`: the velocity a robot's odometry reports must be one the world sent it lately;
  a robot that keeps doing something else (another commander, a base that saturates lower) is
  lost, since its trajectory is no longer the controller's;
- `foreign_publishers`: who publishes on a topic besides the expected ones, from the ROS graph.

A robot whose odometry or command topic has a foreign publisher is lost, not filtered around:
its commands reach the robot mixed with the intruder's, whatever the world does.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

NANOSECONDS = 1_000_000_000
HEADING_TOLERANCE_RAD = 0.1
"""The heading's share of `OdometryGate`'s tolerance: what a robot may turn beyond its limits
between two odometries (odometry fusion, quantisation) [rad]."""
SPEED_MARGIN = 1.5
"""How much faster than its limits (or its fastest command) a robot's pose may move between
two odometries before the newer one is a jump: bases overshoot, stamps jitter."""
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"
"""What the graph names an endpoint whose node's name has not been discovered yet."""


@dataclass
class OdometryGate:
    """One robot's odometry checks. `check` says why an odometry must not be used (None if it
    may); `take` records one that was used; `commanded` widens the speed bound of a robot
    without limits to the fastest command it was sent."""

    frame: str
    dt: float
    stamp_window: float
    """Realtime: a stamp farther than this from the world's clock is rejected [s]."""
    jump_tolerance: float
    """What a position may move beyond the speed bound between two odometries [m]."""
    v_max: float = math.inf
    omega_max: float = math.inf
    fastest: list[float] = field(default_factory=lambda: [0.0, 0.0])
    last_stamp_ns: int | None = None
    last_pose: tuple[float, float, float] | None = None

    def commanded(self, v: float, omega: float) -> None:
        self.fastest[0] = max(self.fastest[0], abs(v))
        self.fastest[1] = max(self.fastest[1], abs(omega))

    def check(self, frame: str | None, stamp_ns: int, pose: tuple[float, float, float],
              now_ns: int | None, expected_step: int | None) -> str | None:
        """`now_ns`: realtime, the world's clock; `expected_step`: lockstep, the step the world
        takes next (any other stamp is rejected; one equal to the newest taken is a resend,
        `repeat`). `pose` is in the fleet's frame, its heading as read (wrapped)."""
        if frame != self.frame:
            return "frame"
        if expected_step is not None:
            if self.last_stamp_ns is not None and stamp_ns == self.last_stamp_ns:
                return "repeat"
            if stamp_ns != round(expected_step * self.dt * NANOSECONDS):
                return "stamp"
        else:
            if now_ns is not None and abs(stamp_ns - now_ns) > self.stamp_window * NANOSECONDS:
                return "stamp"
            if self.last_stamp_ns is not None and stamp_ns <= self.last_stamp_ns:
                return "repeat" if stamp_ns == self.last_stamp_ns else "stamp_old"
        if self.last_pose is not None and self.last_stamp_ns is not None:
            if self._jumped(pose, (stamp_ns - self.last_stamp_ns) / NANOSECONDS):
                return "jump"
        return None

    def _jumped(self, pose: tuple[float, float, float], elapsed: float) -> bool:
        v = self.v_max if math.isfinite(self.v_max) else self.fastest[0]
        omega = self.omega_max if math.isfinite(self.omega_max) else self.fastest[1]
        x, y, yaw = pose
        lx, ly, lyaw = self.last_pose
        moved = math.hypot(x - lx, y - ly)
        turned = abs(math.remainder(yaw - lyaw, 2 * math.pi))
        return moved > SPEED_MARGIN * v * elapsed + self.jump_tolerance or \
            turned > SPEED_MARGIN * omega * elapsed + HEADING_TOLERANCE_RAD

    def take(self, stamp_ns: int, pose: tuple[float, float, float]) -> None:
        self.last_stamp_ns, self.last_pose = stamp_ns, pose


@dataclass
class Sent:
    at: float
    """When it was sent (monotonic) [s]."""
    step: int
    v: float
    omega: float


@dataclass
class VelocityGate:
    """One robot's reported velocity against what the world sent it.

    An odometry reports the velocity the robot moved with just before it; that is a command
    the world sent within the last `window` seconds, or the one in force before them (or zero,
    once the newest is older than a base's command timeout), anything in between (a base
    ramps), give or take `tolerance`. In lockstep the odometry of step k reports the command of
    step k - 1 (`fleet ros2-sim` moves with it from k - 1 to k): the commands of steps k - 2
    and k - 1 bound it. A mismatch that lasts `lost_after` seconds (lockstep: that many steps'
    time) loses the robot."""

    tolerance: tuple[float, float]
    lost_after: float
    dt: float
    window: float = 0.25
    base_timeout: float = 0.4
    sent: deque[Sent] = field(default_factory=lambda: deque(maxlen=64))
    mismatched_since: float | None = None
    mismatches: int = 0

    def __post_init__(self) -> None:
        self.window = max(self.window, 4 * self.dt)

    def sent_command(self, at: float, step: int, v: float, omega: float) -> None:
        self.sent.append(Sent(at, step, v, omega))

    def bounds(self, now: float, step: int | None) -> list[Sent]:
        """The commands the reported velocity may be: realtime at `now`, or lockstep for the
        odometry of `step`."""
        if step is not None:
            chosen = [c for c in self.sent if step - 2 <= c.step <= step - 1]
            return chosen or [Sent(now, step, 0.0, 0.0)]
        recent = [c for c in self.sent if c.at >= now - self.window]
        before = [c for c in self.sent if c.at < now - self.window]
        chosen = before[-1:] + recent
        if not chosen or now - self.sent[-1].at > self.base_timeout:
            chosen.append(Sent(now, -1, 0.0, 0.0))
        return chosen

    def check(self, v: float, omega: float, now: float, step: int | None) -> str | None:
        """None while the report fits the commands; after `lost_after` of reports that do
        not, why the robot is lost. Every report that does not is counted."""
        chosen = self.bounds(now, step)
        tv, tw = self.tolerance
        fits = (min(c.v for c in chosen) - tv <= v <= max(c.v for c in chosen) + tv and
                min(c.omega for c in chosen) - tw <= omega <= max(c.omega for c in chosen) + tw)
        clock = now if step is None else step * self.dt
        if fits:
            self.mismatched_since = None
            return None
        self.mismatches += 1
        if self.mismatched_since is None:
            self.mismatched_since = clock
        if clock - self.mismatched_since < self.lost_after:
            return None
        last = chosen[-1]
        return (f"it reports (v, omega) = ({v:.3g} m/s, {omega:.3g} rad/s) where it was sent "
                f"({last.v:.3g}, {last.omega:.3g}) for {self.lost_after:g} s: another "
                "commander, or a base that does not follow its commands")


@dataclass(frozen=True)
class Endpoint:
    """A publisher as the ROS graph lists it."""

    node: str
    """Its node's full name (namespace and name), or `UNKNOWN_NODE`."""
    gid: bytes


def foreign_publishers(endpoints: list[Endpoint], expected_nodes: set[str],
                       expected_gids: set[bytes]) -> list[Endpoint]:
    """The publishers that are neither of `expected_nodes` nor `expected_gids`."""
    return [e for e in endpoints if e.gid not in expected_gids and e.node not in expected_nodes]


def named(endpoints: list[Endpoint]) -> str:
    return ", ".join(sorted({e.node if e.node != UNKNOWN_NODE else
                             f"a node not yet named (gid {e.gid.hex()})" for e in endpoints}))


UNNAMED_GRACE_S = 2.0
"""How long a publisher the graph cannot name yet may stay unnamed before it counts as
foreign: a node's name is discovered after its endpoints (a fleet node of this run would
otherwise be foreign for a moment)."""


DRIVER_SETTLE_S = 1.0
"""A robot's driver is the one publisher of its odometry the graph has listed alone for this
long: discovery lists publishers one by one, and the first listed may be anyone's."""


class FleetTrust:
    """Every robot's gates, its odometry driver and why it is lost, if it is (not thread-safe:
    the ROS 2 world calls it under its lock).

    A robot's driver is the one publisher of its odometry: the one the graph lists alone for
    `DRIVER_SETTLE_S` (two or more: nobody can tell which is the robot). Odometry from
    anyone else is rejected (before that, from everyone); any other publisher
    on its odometry topic, or a publisher on its command topic not of `commanders` (the
    fleet's own nodes), loses the robot. A restarted driver is a new publisher: the robot is
    lost (a new run starts it afresh)."""

    def __init__(self, ids: tuple[str, ...], topics: list[tuple[str, str]],
                 odometry: list[OdometryGate], velocity: list[VelocityGate | None],
                 commanders: set[str]) -> None:
        """`topics`: each robot's (odometry, command) topic."""
        self.ids = ids
        self.topics = topics
        self.odometry = odometry
        self.velocity = velocity
        self.commanders = commanders
        self.driver: list[bytes | None] = [None] * len(ids)
        self.untrusted: dict[int, str] = {}
        """Why each robot lost this way cannot be trusted."""
        self.unnamed_since: dict[bytes, float] = {}
        self.driver_node: list[str | None] = [None] * len(ids)
        self.single_since: list[tuple[bytes, float] | None] = [None] * len(ids)
        """Per robot without a driver yet: the one publisher the graph lists, since when."""
        self.foreign_senders: list[set[bytes]] = [set() for _ in ids]
        """Per robot: who sent it odometry besides its driver (the graph may not list them
        yet: they count as unnamed publishers)."""
        self.foreign_messages: dict[str, int] = {}
        """Per odometry topic: messages from a publisher other than the driver."""
        self.taken = [0] * len(ids)
        self.first_taken = [math.nan] * len(ids)
        self.last_taken = [math.nan] * len(ids)

    def sender_problem(self, i: int, gid: bytes | None) -> str | None:
        """Why an odometry of robot i sent by `gid` is not its driver's (None: it is).
        `unconfirmed` until the graph has named the driver (the start waits for that, a
        second); `foreign` from another publisher (counted; the graph names its node)."""
        if gid is None or gid == self.driver[i]:
            return None         # (None: a middleware that does not say who sent it)
        if self.driver[i] is None:
            return "unconfirmed"
        topic = self.topics[i][0]
        self.foreign_messages[topic] = self.foreign_messages.get(topic, 0) + 1
        self.foreign_senders[i].add(gid)
        return "foreign"

    def lose(self, i: int, why: str) -> None:
        self.untrusted.setdefault(i, why)

    def sent(self, i: int, at: float, k: int, v: float, omega: float) -> None:
        """Robot i was sent (v, omega) for step k at `at` (monotonic)."""
        self.odometry[i].commanded(v, omega)
        if self.velocity[i] is not None:
            self.velocity[i].sent_command(at, k, v, omega)

    def graph(self, listed: dict[str, list[Endpoint]], now: float) -> None:
        """Every robot's publishers as the graph lists them now (by topic; monotonic `now`)."""
        for i, (odom, cmd) in enumerate(self.topics):
            self.robot_graph(i, listed[odom], listed[cmd], now)

    def robot_graph(self, i: int, odometry: list[Endpoint], commands: list[Endpoint],
                    now: float) -> None:
        """Robot i's publishers on its odometry and its command topic."""
        if i in self.untrusted:
            return
        odom_topic, cmd_topic = self.topics[i]
        if self.driver[i] is None and len(odometry) == 1:
            gid, since = self.single_since[i] or (None, now)
            if gid != odometry[0].gid:
                self.single_since[i] = (odometry[0].gid, now)
            elif now - since >= DRIVER_SETTLE_S:
                self.driver[i], self.driver_node[i] = gid, odometry[0].node
        elif self.driver[i] is None:
            self.single_since[i] = None
        drivers = set() if self.driver[i] is None else {self.driver[i]}
        if self.driver[i] is None and len(odometry) > 1:
            others = odometry       # all named (or unnamed for too long): nobody to trust
            if len(self._named_or_late(others, now)) < len(others):
                return
        elif self.driver[i] is None:
            others = []             # one publisher, not listed alone long enough yet
        else:
            listed = {e.gid for e in odometry}
            others = self._named_or_late(foreign_publishers(odometry, set(), drivers) + [
                Endpoint(UNKNOWN_NODE, gid) for gid in self.foreign_senders[i] - listed], now)
        if others:
            driver = "" if self.driver[i] is None else \
                f" (taken for the robot's, the first listed: {self.driver_node[i]})"
            self.lose(i, f"{odom_topic} has more than one publisher: {named(others)}{driver}")
            return
        others = self._named_or_late(foreign_publishers(commands, self.commanders, set()), now)
        if others:
            self.lose(i, f"{cmd_topic} has a publisher other than the fleet's: {named(others)}")

    def _named_or_late(self, endpoints: list[Endpoint], now: float) -> list[Endpoint]:
        """The endpoints named already, or unnamed for longer than `UNNAMED_GRACE_S`."""
        out = []
        for e in endpoints:
            if e.node != UNKNOWN_NODE:
                out.append(e)
            elif now - self.unnamed_since.setdefault(e.gid, now) > UNNAMED_GRACE_S:
                out.append(e)
        return out

    def stats(self, realtime_dt: float | None) -> dict:
        """What the run's statistics say of trust (`realtime_dt`: the step of a realtime run,
        whose odometry rates matter; None in lockstep)."""
        return {"untrusted": {self.ids[i]: why for i, why in self.untrusted.items()},
                "odometry_from_others": dict(self.foreign_messages),
                "velocity_mismatches": {rid: g.mismatches
                                        for rid, g in zip(self.ids, self.velocity) if g},
                "odometry_hz": dict(zip(self.ids, self.rates_hz())),
                **({"odometry_slow": self.slow(realtime_dt)} if realtime_dt else {})}

    def took(self, i: int, now: float) -> None:
        self.taken[i] += 1
        if self.taken[i] == 1:
            self.first_taken[i] = now
        self.last_taken[i] = now

    def rates_hz(self) -> list[float | None]:
        """Each robot's odometry rate over the run, of the odometries taken (None: too few)."""
        return [(n - 1) / (last - first) if n >= 3 and last > first else None
                for n, first, last in zip(self.taken, self.first_taken, self.last_taken)]

    def slow(self, dt: float) -> list[dict]:
        """The robots whose odometry came slower than the world steps (realtime: a step
        without a new pose drives its robot on an old one)."""
        return [{"robot": rid, "topic": self.topics[i][0], "hz": round(hz, 2),
                 "needed_hz": round(1 / dt, 2)}
                for i, (rid, hz) in enumerate(zip(self.ids, self.rates_hz()))
                if hz is not None and hz < SLOW_FRACTION / dt]


SLOW_FRACTION = 0.9
"""Odometry slower than this share of the world's step rate is named in the run's summary."""
