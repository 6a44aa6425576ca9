"""numba-compiled versions of the world's scalar functions, for the world process and the
reference run. They are compiled from the same source the tests check in plain Python."""

from __future__ import annotations

import math

import numba

from world import kinematics, sensing

control_point = numba.njit(cache=True)(kinematics.control_point)
saturate = numba.njit(cache=True)(kinematics.saturate)
integrate = numba.njit(cache=True)(kinematics.integrate)
nearest_obstacle = numba.njit(cache=True)(sensing.nearest_obstacle)
to_robot_frame = numba.njit(cache=True)(sensing.to_robot_frame)


@numba.njit(cache=True)
def sense_all(pose, d, robot_sigma, cx, cy, cr, cs, vx, vy, ps, pc, psig, alpha, offset_robot,
              inside, sigma, valid, clearance):
    """Control points and ideal sensing (robot frame) of every robot, into the given arrays."""
    n = pose.shape[0]
    for i in range(n):
        ax, ay = control_point(pose[i, 0], pose[i, 1], pose[i, 2], d)
        alpha[i, 0] = ax
        alpha[i, 1] = ay
    for i in range(n):
        ox, oy, ins, sig, ok, clear = nearest_obstacle(i, alpha[:, 0], alpha[:, 1], n,
                                                       robot_sigma, cx, cy, cr, cs, vx, vy, ps,
                                                       pc, psig)
        rx, ry = to_robot_frame(ox, oy, math.cos(pose[i, 2]), math.sin(pose[i, 2]))
        offset_robot[i, 0] = rx
        offset_robot[i, 1] = ry
        inside[i] = ins
        sigma[i] = sig
        valid[i] = ok
        clearance[i] = clear
