"""Physical contacts between robot bodies and obstacles (for collision counting).

A robot's body is a disc of `robot_radius` around its wheel-axis centre. Circles have their
physical radius (0 for a point column), polygons are their own shape. Scalar code, compiled in
`model.compiled`, where `count_contact_onsets` walks a trajectory step by step: robot pairs are
found on a grid (`model.neighbours`), so a step costs O(N) and nothing of size N x N is held.
"""

from __future__ import annotations

import math
from typing import Sequence


def touches_circle(px: float, py: float, robot_radius: float, circle_x: float,
                   circle_y: float, circle_radius: float) -> bool:
    """The body centred at (px, py) [m] overlaps the circle."""
    vx = px - circle_x
    vy = py - circle_y
    return math.sqrt(vx * vx + vy * vy) < robot_radius + circle_radius


def touches_polygon(px: float, py: float, robot_radius: float, vertex_x: Sequence[float],
                    vertex_y: Sequence[float], start: int, count: int) -> bool:
    """The body centred at (px, py) [m] overlaps the convex CCW polygon of vertices
    start..start+count-1: its centre is inside (on the boundary counts) or its nearest
    boundary point is closer than robot_radius."""
    nearest = math.inf
    inside = True
    for e in range(count):
        ax = vertex_x[start + e]
        ay = vertex_y[start + e]
        nxt = start + (e + 1) % count
        ex = vertex_x[nxt] - ax
        ey = vertex_y[nxt] - ay
        rx = px - ax
        ry = py - ay
        t = (rx * ex + ry * ey) / (ex * ex + ey * ey)
        if t < 0.0:
            t = 0.0
        elif t > 1.0:
            t = 1.0
        dx = ax + t * ex - px
        dy = ay + t * ey - py
        nearest = min(nearest, math.sqrt(dx * dx + dy * dy))
        if ex * ry - ey * rx < 0.0:
            inside = False
    return inside or nearest < robot_radius
