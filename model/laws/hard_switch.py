"""The hard-switch hierarchical law: the law the paper's smooth transition improves on.

The same two tasks as `model.laws.paper` (formation tracking (32)/(33); the obstacle task
e_o_dot = -lambda e_o (20), (23) with the formation velocity projected onto its null space
(14)), but the avoidance task is switched on and off at once: h is 1 while the task is wanted
and 0 otherwise, with no ramp. The commanded velocity therefore jumps at every activation and
release (the discontinuity the paper's h(t) removes), which `velocity_jumps` and `max_dv`
measure. Use it with `controller.law: model.laws.hard_switch:robot_command`; `gains.ramp_rate`,
`literal` and `release_paper` (the paper law's transition options) are ignored, the release
being the paper law's default (wanted while rho <= sigma and the formation velocity points
inward, D3).
"""

from __future__ import annotations

import math

from model.law import Command, Gains, Neighbours, Own, Reading, Reference


def robot_command(own: Own, nbrs: Neighbours, ref: Reference, reading: Reading,
                  tau_prev: float, gains: Gains) -> Command:
    """(alpha_dot_x, alpha_dot_y, v, omega, tau, h, wanted) with h = tau in {0, 1}: 1 while
    the avoidance task is wanted. Self-contained (numba compiles it as it is)."""
    cons_x, cons_y = 0.0, 0.0    # sum_j a_ij (alpha_v_i - alpha_v_j)
    vel_x, vel_y = 0.0, 0.0      # sum_j a_ij alpha_dot_j
    degree = 0.0
    for j in range(nbrs.count):
        w = nbrs.weight[j]
        cons_x += w * (own.alpha_v_x - nbrs.alpha_v_x[j])
        cons_y += w * (own.alpha_v_y - nbrs.alpha_v_y[j])
        vel_x += w * nbrs.alpha_dot_x[j]
        vel_y += w * nbrs.alpha_dot_y[j]
        degree += w
    if ref.is_leader:
        adr_x = -gains.gamma * (own.alpha_x - ref.m_x) + ref.m_dot_x - gains.k * cons_x
        adr_y = -gains.gamma * (own.alpha_y - ref.m_y) + ref.m_dot_y - gains.k * cons_y
    else:
        if degree <= 0.0:
            degree = 1.0
        adr_x = (vel_x - gains.k * cons_x) / degree
        adr_y = (vel_y - gains.k * cons_y) / degree

    ad_x, ad_y = adr_x, adr_y
    wanted = False
    if reading.valid:
        distance = math.sqrt(reading.obstacle_x * reading.obstacle_x
                             + reading.obstacle_y * reading.obstacle_y)
        if distance < 1e-12:
            distance = 1e-12
        sign = -1.0 if reading.inside else 1.0
        rho = sign * distance                               # (19), negative inside
        n_x = -sign * reading.obstacle_x / distance         # n = J_o^T, (22)
        n_y = -sign * reading.obstacle_y / distance
        n_dot_r = n_x * adr_x + n_y * adr_y
        wanted = rho <= reading.sigma and n_dot_r < 0.0      # D3
        if wanted:        # the obstacle task along n, the formation velocity in its null space
            e_o_dot = -gains.lam * (rho - reading.sigma)      # (20), (23)
            ad_x = n_x * e_o_dot + (adr_x - n_x * n_dot_r)
            ad_y = n_y * e_o_dot + (adr_y - n_y * n_dot_r)
    h = 1.0 if wanted else 0.0
    v = own.cos * ad_x + own.sin * ad_y
    omega = (own.cos * ad_y - own.sin * ad_x) / gains.d
    return ad_x, ad_y, v, omega, h, h, wanted
