"""The paper's law: leader tracking (32), consensus of the virtual agents (33), and the
obstacle-avoidance task blended in through the smooth transition h(t) of eq. (42), corrected so
that h = 0 gives back (32)/(33) (docs/decisions.md D2). The default `controller.law`.

Notation (paper): alpha is the control point at distance d ahead of the wheel axis (eq. 2),
alpha_v = alpha - z the virtual agent (not eq. (26)'s alpha + z: D1), alpha_dot_r the
formation-tracking velocity of (32)/(33), n = J_o^T the unit vector from the nearest obstacle
point to the robot (eq. 22), N_o = I - n n^T its null-space projector (eq. 14), h the transition
h(t) = (1 - cos(pi tau)) / 2 of a phase tau rising and falling at 1/t_d (D4). Neighbour sums run
over neighbours in the scenario's robot order. Dn are the decisions of docs/decisions.md.
"""

from __future__ import annotations

import math

from model.law import Command, Gains, Neighbours, Own, Reading, Reference


def robot_command(own: Own, nbrs: Neighbours, ref: Reference, reading: Reading,
                  tau_prev: float, gains: Gains) -> Command:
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
