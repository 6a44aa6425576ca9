"""The paper's distributed control law, as pure batched functions.

Every function takes arrays with a leading batch axis B (robots). A robot process calls them with
B = 1 and its own neighbour slots; the in-process reference run calls them with B = N and
neighbour slots padded with weight 0. Both evaluate the same elementwise operations in the same
order (neighbour sums are explicit loops over slots, never a BLAS reduction), so a single agent
and the vectorised fleet produce bit-identical numbers; padding only adds exact zeros.

Notation (paper): alpha is the control point at distance d ahead of the wheel axis (eq. 2),
alpha_v = alpha - z the virtual agent (PAPER-NOTES 1), alpha_dot_r the formation-tracking
velocity of (32)/(33), n = J_o^T the unit vector from the nearest obstacle point to the robot
(eq. 22), N_o = I - n n^T its null-space projector (eq. 14).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent import transition
from protocol.scenario import Scenario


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
    """True: eq. (42) as printed (omits r_dot; velocity jumps). False: PAPER-NOTES 2."""
    release_paper: bool = False
    """True: task wanted whenever rho <= sigma. False: also needs an inward formation velocity."""

    @classmethod
    def from_scenario(cls, s: Scenario) -> "LawParams":
        return cls(s.gains.gamma, s.gains.lam, s.gains.k, s.control_point_distance, s.dt,
                   s.transition_time, s.controller.transition == "literal",
                   s.controller.release == "paper")


def control_point(pose: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. (2). pose [B,3] (x, y, theta) -> alpha [B,2], cos(theta) [B], sin(theta) [B]."""
    c = np.cos(pose[:, 2])
    s = np.sin(pose[:, 2])
    alpha = np.empty((pose.shape[0], 2))
    alpha[:, 0] = pose[:, 0] + d * c
    alpha[:, 1] = pose[:, 1] + d * s
    return alpha, c, s


def formation_velocity(alpha: np.ndarray, alpha_v: np.ndarray, nbr_alpha_v: np.ndarray,
                       nbr_alpha_dot: np.ndarray, nbr_weight: np.ndarray, is_leader: np.ndarray,
                       m: np.ndarray, m_dot: np.ndarray, p: LawParams
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Formation-tracking velocity alpha_dot_r [B,2] of (32)/(33) and r_dot [B,2] of (35).

    nbr_alpha_v, nbr_alpha_dot: [B,S,2] neighbour virtual positions and velocities;
    nbr_weight: [B,S] edge weights a_ij (0 for padding); is_leader: [B] bool; m, m_dot: [2].
    Followers divide by the weighted degree sum_j a_ij (= |N_i| for the paper's unit weights), so
    that consensus is an equilibrium for any positive weights.
    """
    consensus = np.zeros_like(alpha_v)  # sum_j a_ij (alpha_v_i - alpha_v_j)
    velocity = np.zeros_like(alpha_v)   # sum_j a_ij alpha_dot_j
    degree = np.zeros(alpha_v.shape[0])
    for slot in range(nbr_weight.shape[1]):
        w = nbr_weight[:, slot]
        consensus += w[:, None] * (alpha_v - nbr_alpha_v[:, slot])
        velocity += w[:, None] * nbr_alpha_dot[:, slot]
        degree += w
    leader_velocity = -p.gamma * (alpha - m) + m_dot - p.k * consensus       # (32)
    safe_degree = np.where(degree > 0.0, degree, 1.0)[:, None]
    follower_r_dot = velocity / safe_degree
    follower_velocity = (velocity - p.k * consensus) / safe_degree           # (33)
    lead = is_leader[:, None]
    alpha_dot_r = np.where(lead, leader_velocity, follower_velocity)
    r_dot = np.where(lead, m_dot, follower_r_dot)
    return alpha_dot_r, r_dot


@dataclass(frozen=True)
class ObstacleReading:
    """The nearest obstacle as a robot senses it, in the world frame.

    offset [B,2]: from the control point to the nearest obstacle point [m];
    inside [B]: the control point is inside the obstacle (offset then points to the way out);
    sigma [B]: that obstacle's security distance [m]; valid [B]: something was sensed.
    """

    offset: np.ndarray
    inside: np.ndarray
    sigma: np.ndarray
    valid: np.ndarray


def reading_to_world(offset_robot: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Rotate a robot-frame offset [B,2] into the world frame with the robot's heading."""
    out = np.empty_like(offset_robot)
    out[:, 0] = c * offset_robot[:, 0] - s * offset_robot[:, 1]
    out[:, 1] = s * offset_robot[:, 0] + c * offset_robot[:, 1]
    return out


@dataclass(frozen=True)
class AvoidanceResult:
    alpha_dot: np.ndarray
    """Commanded control-point velocity [B,2] (m/s, world frame)."""
    tau: np.ndarray
    """New transition phase [B]."""
    h: np.ndarray
    """Transition value h in [0, 1] used for this command [B]."""
    wanted: np.ndarray
    """Whether the avoidance task was wanted this step [B]."""


def combine_with_avoidance(alpha_dot_r: np.ndarray, r_dot: np.ndarray,
                           reading: ObstacleReading, tau_prev: np.ndarray, p: LawParams
                           ) -> AvoidanceResult:
    """The hierarchical combination (42), corrected per PAPER-NOTES 2 (or literal), with the
    release rule of PAPER-NOTES 3 and the transition of PAPER-NOTES 4.

        e_o = rho - sigma,  e_o_dot = -lambda e_o                            (20), (23)
        e'_o_dot = h e_o_dot + (1 - h) n^T alpha_dot_r                       (corrected)
        e'_o_dot = h e_o_dot + (1 - h) n^T (alpha_dot_r - r_dot)             (literal, (39)/(40))
        alpha_dot = n e'_o_dot + N_o alpha_dot_r
    While h = 0 and the task is not wanted, alpha_dot = alpha_dot_r exactly.
    """
    sign = np.where(reading.inside, -1.0, 1.0)
    ox = np.where(reading.valid, reading.offset[:, 0], 1.0)
    oy = np.where(reading.valid, reading.offset[:, 1], 0.0)
    distance = np.maximum(np.sqrt(ox * ox + oy * oy), 1e-12)
    rho = sign * distance                                   # (19), negative inside
    nx = -sign * ox / distance                              # n = J_o^T, (22)
    ny = -sign * oy / distance
    e_o = rho - reading.sigma                               # (20)
    e_o_dot = -p.lam * e_o                                  # (23)
    n_dot_r = nx * alpha_dot_r[:, 0] + ny * alpha_dot_r[:, 1]
    inside_security = reading.valid & (rho <= reading.sigma)
    if p.release_paper:
        wanted = inside_security
    else:
        wanted = inside_security & (n_dot_r < 0.0)
    tau = transition.advance(tau_prev, wanted, p.dt, p.transition_time)
    h = transition.blend(tau)
    if p.literal_transition:
        lower = nx * (alpha_dot_r[:, 0] - r_dot[:, 0]) + ny * (alpha_dot_r[:, 1] - r_dot[:, 1])
    else:
        lower = n_dot_r
    e_o_prime = h * e_o_dot + (1.0 - h) * lower
    blended = np.empty_like(alpha_dot_r)
    blended[:, 0] = nx * e_o_prime + (alpha_dot_r[:, 0] - nx * n_dot_r)
    blended[:, 1] = ny * e_o_prime + (alpha_dot_r[:, 1] - ny * n_dot_r)
    engaged = (reading.valid & (tau > 0.0))[:, None]
    alpha_dot = np.where(engaged, blended, alpha_dot_r)
    return AvoidanceResult(alpha_dot, tau, h, wanted)


def to_unicycle(alpha_dot: np.ndarray, c: np.ndarray, s: np.ndarray, d: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """u = M^-1(theta) alpha_dot (eqs. 3, 4): v [B] (m/s) and omega [B] (rad/s)."""
    v = c * alpha_dot[:, 0] + s * alpha_dot[:, 1]
    omega = (c * alpha_dot[:, 1] - s * alpha_dot[:, 0]) / d
    return v, omega


def decoupling_matrix(theta: float, d: float) -> np.ndarray:
    """M(theta) of eq. (4), for tests and documentation."""
    return np.array([[np.cos(theta), -d * np.sin(theta)], [np.sin(theta), d * np.cos(theta)]])
