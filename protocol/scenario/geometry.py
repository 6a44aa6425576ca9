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
