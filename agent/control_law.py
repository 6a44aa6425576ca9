"""The paper's distributed control law for one robot, as pure scalar functions.

The functions use only float arithmetic and `math`, with no calls into other project code, so
the same source runs two ways: as plain Python in a robot process (cheap to import, small
memory) and compiled by numba in the in-process reference run (`engine.runner`).
Both evaluate the same IEEE operations in the same order, which is what lets a lockstep fleet
reproduce the reference run exactly. Neighbour sums run over neighbours in the scenario's robot
order.

Notation (paper): alpha is the control point at distance d ahead of the wheel axis (eq. 2),
alpha_v = alpha - z the virtual agent (not eq. (26)'s alpha + z: docs/decisions.md D1),
alpha_dot_r the formation-tracking velocity of (32)/(33), n = J_o^T the unit vector from the
nearest obstacle point to the robot (eq. 22), N_o = I - n n^T its null-space projector (eq. 14),
h the transition h(t) = (1 - cos(pi tau)) / 2 of a phase tau rising and falling at 1/t_d,
inlined in `robot_command` (D4). Dn are the decisions of docs/decisions.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

from protocol.scenario.spec import Scenario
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


def robot_command(own: Own, nbrs: Neighbours, ref: Reference, reading: Reading,
                  tau_prev: float, gains: Gains
                  ) -> tuple[float, float, float, float, float, float, bool]:
    """One robot's command for one step, from its previous transition phase `tau_prev`:
    (alpha_dot_x, alpha_dot_y [m/s], v [m/s], omega [rad/s], tau, h, wanted).

        alpha_dot_r = -gamma (alpha - m) + m_dot - k sum a_ij (alpha_v_i - alpha_v_j)     (32)
        alpha_dot_r = (1/sum a_ij) sum a_ij [alpha_dot_j - k (alpha_v_i - alpha_v_j)]      (33)
        e_o = rho - sigma,  e_o_dot = -lambda e_o                                   (20), (23)
        e'_o_dot = h e_o_dot + (1 - h) n^T alpha_dot_r                   (corrected, D2)
        e'_o_dot = h e_o_dot + (1 - h) n^T (alpha_dot_r - r_dot)      (literal, (39)/(40))
        alpha_dot = n e'_o_dot + N_o alpha_dot_r,   u = M^-1(theta) alpha_dot     (42), (4)
    While the phase is 0 the command is exactly alpha_dot_r. Followers divide by the weighted
    degree (= |N_i| for the paper's unit weights) so consensus is an equilibrium for any weights.
    """
    alpha_v_x, alpha_v_y = own.alpha_v_x, own.alpha_v_y
    gamma, lam, k = gains.gamma, gains.lam, gains.k
    cons_x, cons_y = 0.0, 0.0    # sum_j a_ij (alpha_v_i - alpha_v_j)
    vel_x, vel_y = 0.0, 0.0      # sum_j a_ij alpha_dot_j
    degree = 0.0
    for j in range(nbrs.count):
        w = nbrs.weight[j]
        cons_x += w * (alpha_v_x - nbrs.alpha_v_x[j])
        cons_y += w * (alpha_v_y - nbrs.alpha_v_y[j])
        vel_x += w * nbrs.alpha_dot_x[j]
        vel_y += w * nbrs.alpha_dot_y[j]
        degree += w
    if ref.is_leader:
        r_dot_x = ref.m_dot_x
        r_dot_y = ref.m_dot_y
        adr_x = -gamma * (own.alpha_x - ref.m_x) + ref.m_dot_x - k * cons_x
        adr_y = -gamma * (own.alpha_y - ref.m_y) + ref.m_dot_y - k * cons_y
    else:
        if degree <= 0.0:
            degree = 1.0
        r_dot_x = vel_x / degree
        r_dot_y = vel_y / degree
        adr_x = (vel_x - k * cons_x) / degree
        adr_y = (vel_y - k * cons_y) / degree

    wanted = False
    n_x = 0.0
    n_y = 0.0
    e_o_dot = 0.0
    n_dot_r = 0.0
    obstacle_x, obstacle_y, sigma = reading.obstacle_x, reading.obstacle_y, reading.sigma
    if reading.valid:
        distance = math.sqrt(obstacle_x * obstacle_x + obstacle_y * obstacle_y)
        if distance < 1e-12:
            distance = 1e-12
        sign = -1.0 if reading.inside else 1.0
        rho = sign * distance                       # (19), negative inside
        n_x = -sign * obstacle_x / distance         # n = J_o^T, (22)
        n_y = -sign * obstacle_y / distance
        e_o_dot = -lam * (rho - sigma)              # (20), (23)
        n_dot_r = n_x * adr_x + n_y * adr_y
        wanted = rho <= sigma and (gains.release_paper or n_dot_r < 0.0)   # D3

    tau = tau_prev + gains.ramp_rate if wanted else tau_prev - gains.ramp_rate  # D4
    if tau < 0.0:
        tau = 0.0
    elif tau > 1.0:
        tau = 1.0
    h = 0.5 * (1.0 - math.cos(math.pi * tau))

    if reading.valid and tau > 0.0:
        if gains.literal:
            lower = n_x * (adr_x - r_dot_x) + n_y * (adr_y - r_dot_y)
        else:
            lower = n_dot_r
        e_prime = h * e_o_dot + (1.0 - h) * lower
        ad_x = n_x * e_prime + (adr_x - n_x * n_dot_r)
        ad_y = n_y * e_prime + (adr_y - n_y * n_dot_r)
    else:
        ad_x = adr_x
        ad_y = adr_y
    v = own.cos * ad_x + own.sin * ad_y
    omega = (own.cos * ad_y - own.sin * ad_x) / gains.d
    return ad_x, ad_y, v, omega, tau, h, wanted
