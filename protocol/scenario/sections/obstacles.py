"""The `obstacles` list: circles (or points) and convex polygons, each with its security
distance sigma."""

from __future__ import annotations

from typing import Any

from protocol.scenario.errors import ScenarioError
from protocol.scenario.geometry import polygon_self_intersects, turns, winding
from protocol.scenario.limits import MAX_OBSTACLES, MAX_POLYGON_VERTICES
from protocol.scenario.reader import MappingReader, check_count, read_vector
from protocol.scenario.spec import CircleObstacle, ObstacleSpec, PolygonObstacle, Vec2


def parse_obstacles(root: MappingReader) -> tuple[ObstacleSpec, ...]:
    obstacles_raw = root.sequence("obstacles", [])
    check_count(len(obstacles_raw), MAX_OBSTACLES, "obstacles", "obstacles")
    return tuple(_parse_obstacle(o, f"obstacles[{i}]") for i, o in enumerate(obstacles_raw))


def _parse_obstacle(value: Any, path: str) -> ObstacleSpec:
    n = MappingReader(value, path)
    kind = n.string("kind", choices=("circle", "polygon"))
    obstacle: ObstacleSpec
    if kind == "circle":
        obstacle = CircleObstacle(n.vec2("center"), n.number("sigma", positive=True),
                                  n.number("radius", 0.0, non_negative=True))
    else:
        vertices = _convex_vertices(n)
        obstacle = PolygonObstacle(tuple(vertices), n.number("sigma", positive=True))
    n.finish()
    return obstacle


def _convex_vertices(n: MappingReader) -> list[Vec2]:
    """A polygon's vertices, counter-clockwise; anything but a convex polygon is an error (the
    paper's avoidance needs convex obstacles)."""
    path = n.sub("vertices")
    raw = n.sequence("vertices")
    check_count(len(raw), MAX_POLYGON_VERTICES, path, "vertices")
    vertices: list[Vec2] = [read_vector(v, f"{path}[{i}]", 2)  # type: ignore[misc]
                            for i, v in enumerate(raw)]
    if len(vertices) < 3:
        raise ScenarioError(path, f"a polygon needs at least 3 vertices, got {len(vertices)}")
    turn = turns(vertices)
    scale = max(max(abs(c) for v in vertices for c in v), 1.0)
    eps = 1e-12 * scale * scale      # relative: a polygon's size must not decide its shape
    if any(abs(t) <= eps for t in turn):
        raise ScenarioError(path, "degenerate polygon (repeated or collinear vertices, or zero "
                            "area)")
    if not (all(t > 0 for t in turn) or all(t < 0 for t in turn)):
        raise ScenarioError(path, "polygon is not convex (the paper's avoidance needs convex "
                            "obstacles)")
    if winding(vertices) < 0:
        vertices.reverse()
    if polygon_self_intersects(vertices):
        raise ScenarioError(path, "polygon is not convex (its edges cross)")
    return vertices
