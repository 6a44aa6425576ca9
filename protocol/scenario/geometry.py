"""Plane geometry of obstacles: convex polygons and the distance to an obstacle's surface."""

from __future__ import annotations

import math

from protocol.scenario.spec import CircleObstacle, ObstacleSpec, Vec2


def cross(o: Vec2, a: Vec2, b: Vec2) -> float:
    """z of (a - o) x (b - o): > 0 where o -> a -> b turns left."""
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def turns(vertices: list[Vec2]) -> list[float]:
    """The turn (`cross`) at each vertex of a closed polygon, going round it."""
    m = len(vertices)
    return [cross(vertices[i], vertices[(i + 1) % m], vertices[(i + 2) % m]) for i in range(m)]


def winding(vertices: list[Vec2]) -> float:
    """Twice the signed area (shoelace): > 0 for a counter-clockwise polygon."""
    m = len(vertices)
    return sum(vertices[i][0] * vertices[(i + 1) % m][1] - vertices[(i + 1) % m][0]
               * vertices[i][1] for i in range(m))


def polygon_self_intersects(vertices: list[Vec2]) -> bool:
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


CIRCLE_SEGMENTS = 64
"""The segments of a drawn circle (an obstacle's sigma boundary, a control point's security
circle)."""
ARC_SEGMENTS = 8
"""The segments of the arc a polygon's sigma boundary draws round each of its vertices."""


def circle_outline(centre: Vec2, radius: float, segments: int = CIRCLE_SEGMENTS) -> list[Vec2]:
    """A closed outline of a circle: `segments` + 1 points, the last the first again."""
    out = [(centre[0] + radius * math.cos(2 * math.pi * i / segments),
            centre[1] + radius * math.sin(2 * math.pi * i / segments))
           for i in range(segments)]
    return [*out, out[0]]


def security_outline(o: ObstacleSpec) -> list[Vec2]:
    """An obstacle's sigma boundary, closed (the last point the first again): the points within
    `sigma` of its surface. A circle of radius + sigma round a circle; round a convex polygon
    (counter-clockwise, as the scenario keeps it) each edge pushed out by sigma, joined by an
    arc of radius sigma round each vertex. What every view draws: the Rerun recording, the
    figures and the ROS 2 markers."""
    if isinstance(o, CircleObstacle):
        return circle_outline(o.center, o.radius + o.sigma)
    out: list[Vec2] = []
    v = o.vertices
    for i in range(len(v)):
        (px, py), (x, y), (nx, ny) = v[i - 1], v[i], v[(i + 1) % len(v)]
        before = math.atan2(y - py, x - px) - math.pi / 2      # outward normal of the edge in
        after = math.atan2(ny - y, nx - x) - math.pi / 2       # and of the edge out
        turn = (after - before) % (2 * math.pi)
        for j in range(ARC_SEGMENTS + 1):
            a = before + turn * j / ARC_SEGMENTS
            out.append((x + o.sigma * math.cos(a), y + o.sigma * math.sin(a)))
    out.append(out[0])
    return out
