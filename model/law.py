"""A robot's control law as a plug-in: what it is given, what it returns, and how it is found.

A law is one function `law(own, nbrs, ref, reading, tau_prev, gains)` over the records below,
returning `(alpha_dot_x, alpha_dot_y, v, omega, tau, h, wanted)`; a scenario names it with
`controller.law: package.module:function` (`DEFAULT_LAW`, the paper's, when unset). The same
source runs two ways: as plain Python in each robot process (which imports neither numba nor
numpy) and compiled by numba in `fleet sim`'s engine, so it must use only float arithmetic,
`math` and loops over the first `nbrs.count` neighbours, and call no other Python function
(numba cannot call one). Both ways evaluate the same IEEE operations in the same order, which is
what lets a lockstep fleet reproduce `fleet sim` bit for bit. A law numba cannot compile is
refused before `fleet sim` steps, naming `controller.law` and numba's reason (there is no
slower pure-Python path: the engine's loop is compiled as a whole). docs/laws.md says more.

The records carry the paper's quantities (alpha the control point, alpha_v = alpha - z the
virtual agent, m(t) the leader's reference, the nearest obstacle point and sigma); the paper's
law is `model.laws.paper.robot_command`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, Sequence

from protocol.scenario.errors import ScenarioError
from protocol.scenario.spec import DEFAULT_LAW, Scenario
from protocol.rules.control_point import control_point  # noqa: F401  (eq. 2, the robot's own)


@dataclass(frozen=True)
class LawParams:
    gamma: float
    """Leader tracking gain [1/s]."""
    lam: float
    """Avoidance gain lambda [1/s]."""
    k: float
    """Consensus gain [1/s]."""
    d: float
    """Control-point distance [m]."""
    dt: float
    """Sampling period [s]."""
    transition_time: float
    """Duration t_d of a full h ramp [s]."""
    literal_transition: bool = False
    """True: eq. (42) as printed (omits r_dot; velocity jumps). False: corrected so that h = 0
    gives (32)/(33) (D2)."""
    release_paper: bool = False
    """True: task wanted whenever rho <= sigma. False: also needs an inward formation velocity."""

    @classmethod
    def from_scenario(cls, s: Scenario) -> "LawParams":
        return cls(s.gains.gamma, s.gains.lam, s.gains.k, s.control_point_distance, s.dt,
                   s.transition_time, s.controller.transition == "literal",
                   s.controller.release == "paper")

    @property
    def ramp_rate(self) -> float:
        """Change of the transition phase per step."""
        return self.dt / self.transition_time

    def as_gains(self) -> "Gains":
        return Gains(self.gamma, self.lam, self.k, self.d, self.ramp_rate,
                     self.literal_transition, self.release_paper)


def reading_to_world(offset_x: float, offset_y: float, c: float, s: float) -> tuple[float, float]:
    """Rotate a robot-frame sensor offset into the world frame with the robot's own heading."""
    return c * offset_x - s * offset_y, s * offset_x + c * offset_y


class Own(NamedTuple):
    """The robot's own control point alpha and virtual agent alpha_v [m], cos/sin of its
    heading."""
    alpha_x: float
    alpha_y: float
    alpha_v_x: float
    alpha_v_y: float
    cos: float
    sin: float


class Neighbours(NamedTuple):
    """The first `count` entries: virtual positions [m], velocities [m/s], weights a_ij."""
    alpha_v_x: Sequence[float]
    alpha_v_y: Sequence[float]
    alpha_dot_x: Sequence[float]
    alpha_dot_y: Sequence[float]
    weight: Sequence[float]
    count: int


class Reference(NamedTuple):
    """The leader's m(t) and dm/dt (read by the leader only)."""
    is_leader: bool
    m_x: float
    m_y: float
    m_dot_x: float
    m_dot_y: float


class Reading(NamedTuple):
    """The nearest obstacle point as a world-frame offset from alpha [m] (`inside`: alpha is
    inside it and the offset points the way out), its security distance sigma [m], `valid` if
    anything is sensed."""
    obstacle_x: float
    obstacle_y: float
    inside: bool
    sigma: float
    valid: bool


class Gains(NamedTuple):
    """`LawParams` as the compiled law takes them."""
    gamma: float
    lam: float
    k: float
    d: float
    ramp_rate: float
    literal: bool
    release_paper: bool


Command = tuple[float, float, float, float, float, float, bool]
"""What a law returns: alpha_dot (x, y) [m/s], v [m/s], omega [rad/s], the new transition
phase tau and its h in [0, 1] (recorded, and given back as `tau_prev` next step), and whether
the avoidance task is wanted."""

Law = Callable[[Own, Neighbours, Reference, Reading, float, Gains], Command]

__all__ = ["DEFAULT_LAW", "Law", "Command", "Own", "Neighbours", "Reference", "Reading",
           "Gains", "LawParams", "RobotLaw", "load_law", "reading_to_world"]


def load_law(spec: str) -> Law:
    """The law a scenario's `controller.law` names (`package.module:function`), imported; a
    ScenarioError naming `controller.law` if it cannot be."""
    module_name, _, name = spec.partition(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as why:   # noqa: BLE001 (whatever the user's module raises on import)
        raise ScenarioError("controller.law", f"cannot import {module_name}: "
                            f"{type(why).__name__}: {why}") from None
    law = getattr(module, name, None)
    if not callable(law):
        raise ScenarioError("controller.law", f"{module_name} has no function {name!r}")
    return law


class RobotLaw:
    """One robot's law, with what does not change over a run: its offset z, whether it leads,
    its neighbours' weights and the gains. `command` builds the records from a step's inputs
    and calls the law, as a robot process does (plain Python)."""

    def __init__(self, s: Scenario, robot_id: str) -> None:
        self.law = load_law(s.controller.law)
        self.gains = LawParams.from_scenario(s).as_gains()
        self.offset = s.robots[s.index_of(robot_id)].z
        self.is_leader = robot_id == s.leader
        self.weights = [w for _, w in s.neighbours(robot_id)]

    def command(self, alpha: tuple[float, float, float, float],
                obstacle_robot: tuple[float, float], inside: bool, sigma: float, valid: bool,
                states: Sequence[tuple[float, float]], velocities: Sequence[tuple[float, float]],
                weights: Sequence[float] | None, m: tuple[float, float],
                m_dot: tuple[float, float], tau_prev: float) -> Command:
        """The law at control point `alpha` (x, y, cos, sin of the heading) with the reading
        in the robot frame, the neighbours' virtual agents `states` and `velocities` (their
        `weights`, None: the scenario's), and the reference m, m_dot."""
        ax, ay, c, s = alpha
        ox, oy = reading_to_world(obstacle_robot[0], obstacle_robot[1], c, s)
        return self.law(
            Own(ax, ay, ax - self.offset[0], ay - self.offset[1], c, s),
            Neighbours([st[0] for st in states], [st[1] for st in states],
                       [vel[0] for vel in velocities], [vel[1] for vel in velocities],
                       weights or self.weights, len(states)),
            Reference(self.is_leader, m[0], m[1], m_dot[0], m_dot[1]),
            Reading(ox, oy, inside, sigma, valid), tau_prev, self.gains)
