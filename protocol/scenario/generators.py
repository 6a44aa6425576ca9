"""Scenario generators: formations of any size (a grid, a ring, random points, a shape's
outline), a connected communication graph, a reference and an optional field of obstacles, as
the plain data `parse_scenario` reads (`fleet generate` writes it as YAML).

Every generated scenario is valid as it stands: the robots start in formation around the
reference's start point m(0) (the leader's virtual agent on it), with bodies apart, control
points at least `robot_security_distance` apart, none inside an obstacle's security distance,
and no two obstacles whose security regions overlap (what `fleet check` warns about).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from protocol.scenario.errors import ScenarioError
from protocol.scenario.spec import SCHEMA_VERSION

SHAPES = ("grid", "ring", "random-geometric", "shape")
REFERENCES = ("circle", "line", "still")
STAR = tuple((math.cos(math.pi / 2 + k * math.pi / 5) * (1.0 if k % 2 == 0 else 0.45),
              math.sin(math.pi / 2 + k * math.pi / 5) * (1.0 if k % 2 == 0 else 0.45))
             for k in range(10))
"""The default outline of `shape`: a five-pointed star of unit outer radius."""


@dataclass(frozen=True)
class GeneratorSpec:
    """What to generate. Lengths [m], times [s]."""

    shape: str
    """grid | ring | random-geometric | shape"""
    robots: int
    spacing: float = 1.0
    """Distance between neighbouring robots of the formation (the smallest, for
    random-geometric and shape)"""
    degree: int = 4
    """Each robot is linked to its `degree` nearest robots of the formation (so every robot has
    at least that many neighbours); components left apart are then joined by their closest
    pair, so the graph is always connected. With 2 a ring is a ring graph, whose long chains
    this law does not hold together (see `fleet generate --help`)"""
    outline: tuple[tuple[float, float], ...] = STAR
    """`shape`: the polygon whose outline the robots stand on (scaled to fit them at
    `spacing`)"""
    reference: str = "circle"
    """circle (radius `reference_radius`, period `period`), line (to `reference_radius` along
    x, cosine-timed over `period`) or still"""
    reference_radius: float = 5.0
    period: float = 120.0
    obstacles: int = 0
    """Point columns placed at random in the area the formation sweeps"""
    obstacle_sigma: float = 0.5
    duration: float = 60.0
    dt: float = 0.025
    seed: int = 0
    robot_security_distance: float = 0.4
    robot_radius: float = 0.105
    control_point_distance: float = 0.1
    name: str | None = None


def formation(spec: GeneratorSpec, rng: np.random.Generator) -> np.ndarray:
    """[N,2] formation offsets z, centred on the first robot's (the leader's) at the origin."""
    n, s = spec.robots, spec.spacing
    if spec.shape == "grid":
        cols = math.ceil(math.sqrt(n))
        k = np.arange(n)
        z = np.stack([(k % cols) * s, -(k // cols) * s], axis=-1).astype(float)
    elif spec.shape == "ring":
        radius = s / (2.0 * math.sin(math.pi / n)) if n > 1 else 0.0
        a = math.pi / 2 + 2.0 * math.pi * np.arange(n) / n
        z = radius * np.stack([np.cos(a), np.sin(a)], axis=-1)
    elif spec.shape == "shape":
        z = _on_outline(np.asarray(spec.outline, dtype=float), n, s)
    elif spec.shape == "random-geometric":
        z = _scattered(n, s, rng)
    else:
        raise ScenarioError("shape", f"{spec.shape!r} is not one of {', '.join(SHAPES)}")
    return z - z[0]


def _on_outline(vertices: np.ndarray, n: int, spacing: float) -> np.ndarray:
    """n points evenly spaced by arc length along the closed polygon, scaled so that the
    straight distance between consecutive points is at least `spacing`."""
    edges = np.roll(vertices, -1, axis=0) - vertices
    lengths = np.hypot(edges[:, 0], edges[:, 1])
    perimeter = float(lengths.sum())
    scale = 1.0
    for _ in range(60):          # corners make chords shorter than arcs: grow until they fit
        arc = np.arange(n) * perimeter * scale / n
        ends = np.cumsum(lengths * scale)
        edge = np.minimum(np.searchsorted(ends, arc, side="right"), len(vertices) - 1)
        into = arc - (ends[edge] - lengths[edge] * scale)
        points = vertices[edge] * scale + edges[edge] / lengths[edge, None] * into[:, None]
        if n < 2 or _closest(points) >= spacing:
            return points
        scale *= max(1.01, spacing / max(_closest(points), 1e-9))
    raise ScenarioError("outline", "could not place the robots on the outline")


def _scattered(n: int, spacing: float, rng: np.random.Generator) -> np.ndarray:
    """n random points in a square, no two closer than `spacing` (dart throwing on a grid of
    cells of that size), about 0.5 robots per spacing^2."""
    side = spacing * math.sqrt(2.0 * n) + spacing
    cells: dict[tuple[int, int], list[int]] = {}
    points: list[tuple[float, float]] = []
    while len(points) < n:
        x, y = (float(v) for v in rng.uniform(0.0, side, 2))
        cx, cy = int(x // spacing), int(y // spacing)
        if all(math.hypot(x - points[j][0], y - points[j][1]) >= spacing
               for dx in (-1, 0, 1) for dy in (-1, 0, 1)
               for j in cells.get((cx + dx, cy + dy), ())):
            cells.setdefault((cx, cy), []).append(len(points))
            points.append((x, y))
    return np.array(points)


def _closest(points: np.ndarray) -> float:
    """The smallest distance between two of the points."""
    best = math.inf
    for i in range(0, len(points), 512):
        block = points[i:i + 512]
        d = np.hypot(block[:, None, 0] - points[None, :, 0], block[:, None, 1] - points[None, :, 1])
        d[np.arange(len(block)), np.arange(i, i + len(block))] = np.inf
        best = min(best, float(d.min()))
    return best


def nearest_graph(z: np.ndarray, degree: int) -> list[tuple[int, int]]:
    """Edges (i < j) linking each point to its `degree` nearest (ties broken arbitrarily but
    deterministically), then joining components by their closest pair until the graph is
    connected."""
    n = len(z)
    edges: set[tuple[int, int]] = set()
    k = min(degree, n - 1)
    for i in range(0, n, 512):
        block = z[i:i + 512]
        d = np.hypot(block[:, None, 0] - z[None, :, 0], block[:, None, 1] - z[None, :, 1])
        d[np.arange(len(block)), np.arange(i, i + len(block))] = np.inf
        if k > 0:
            nearest = np.argpartition(d, k - 1, axis=1)[:, :k]
            for row, others in enumerate(nearest):
                for j in others:
                    edges.add((min(i + row, int(j)), max(i + row, int(j))))
    while True:
        components = _components(n, edges)
        if len(components) <= 1:
            return sorted(edges)
        smallest = min(components, key=len)
        rest = np.setdiff1d(np.arange(n), smallest)
        d = np.hypot(z[smallest, None, 0] - z[None, rest, 0], z[smallest, None, 1]
                     - z[None, rest, 1])
        a, b = np.unravel_index(int(np.argmin(d)), d.shape)
        i, j = int(smallest[a]), int(rest[b])
        edges.add((min(i, j), max(i, j)))


def _components(n: int, edges: set[tuple[int, int]]) -> list[np.ndarray]:
    """The connected components (union-find), each as increasing indices."""
    parent = list(range(n))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i
    for a, b in edges:
        parent[root(a)] = root(b)
    roots = np.array([root(i) for i in range(n)])
    return [np.flatnonzero(roots == r) for r in np.unique(roots)]


def _reference(spec: GeneratorSpec) -> tuple[dict[str, Any], tuple[float, float]]:
    """The reference's data and m(0)."""
    r, t = spec.reference_radius, spec.period
    if spec.reference == "circle":
        return {"kind": "circle", "radius": r, "period": t}, (r, 0.0)
    if spec.reference == "line":
        return {"kind": "cosine_line", "start": [0.0, 0.0], "end": [r, 0.0], "period": t}, \
            (0.0, 0.0)
    if spec.reference == "still":
        return {"kind": "constant", "point": [0.0, 0.0]}, (0.0, 0.0)
    raise ScenarioError("reference", f"{spec.reference!r} is not one of {', '.join(REFERENCES)}")


def _obstacles(spec: GeneratorSpec, alpha: np.ndarray, rng: np.random.Generator
               ) -> list[tuple[float, float]]:
    """Column centres in the box the formation sweeps (its start box grown by the reference's
    reach), each farther than its sigma plus robot_security_distance from every start control
    point and its security region clear of every other column's."""
    reach = spec.reference_radius * (2.0 if spec.reference == "circle" else 1.0)
    lo = alpha.min(axis=0) - reach - 2.0 * spec.obstacle_sigma
    hi = alpha.max(axis=0) + reach + 2.0 * spec.obstacle_sigma
    clear = spec.obstacle_sigma + spec.robot_security_distance
    order = np.argsort(alpha[:, 0], kind="stable")
    xs = alpha[order, 0]
    placed: list[tuple[float, float]] = []
    for _ in range(1000 * max(spec.obstacles, 1)):
        if len(placed) == spec.obstacles:
            return placed
        x, y = (float(v) for v in rng.uniform(lo, hi))
        near = order[np.searchsorted(xs, x - clear):np.searchsorted(xs, x + clear, "right")]
        if len(near) and np.hypot(alpha[near, 0] - x, alpha[near, 1] - y).min() <= clear:
            continue
        if any(math.hypot(x - a, y - b) <= 2.0 * spec.obstacle_sigma for a, b in placed):
            continue
        placed.append((x, y))
    raise ScenarioError("obstacles", f"could not place {spec.obstacles} obstacles clear of the "
                        "starts and of each other")


def _number(value: float) -> float:
    """Rounded to the micrometre (files stay short and read back exactly)."""
    return round(float(value), 6) + 0.0


def generate(spec: GeneratorSpec) -> dict[str, Any]:
    """The scenario as plain data (`parse_scenario` reads it; `scenario_yaml` writes it)."""
    if spec.robots < 1:
        raise ScenarioError("robots", "at least one robot is needed")
    if spec.spacing <= max(spec.robot_security_distance, 2.0 * spec.robot_radius):
        raise ScenarioError("spacing", f"{spec.spacing:g} m must exceed robot_security_distance "
                            f"{spec.robot_security_distance:g} m and 2 robot_radius "
                            f"{2.0 * spec.robot_radius:g} m (the starts would be refused)")
    if spec.degree < 1:
        raise ScenarioError("degree", "must be at least 1")
    rng = np.random.default_rng(spec.seed)
    z = formation(spec, rng)
    reference, m0 = _reference(spec)
    heading = math.pi / 2
    d = spec.control_point_distance
    # every alpha_v = alpha - z starts on m(0): the formation is already formed
    alpha = np.asarray(m0) + z
    centre = alpha - d * np.array([math.cos(heading), math.sin(heading)])
    ids = [f"r{i + 1}" for i in range(spec.robots)]
    robots = [{"id": rid, "pose": [_number(x), _number(y), heading],
               "z": [_number(zx), _number(zy)]}
              for rid, (x, y), (zx, zy) in zip(ids, centre, z)]
    columns = _obstacles(spec, alpha, rng) if spec.obstacles else []
    return {
        "schema": SCHEMA_VERSION,
        "name": spec.name or f"{spec.shape}-{spec.robots}",
        "robots": robots,
        "leader": ids[0],
        "graph": {"edges": [[ids[a], ids[b]] for a, b in nearest_graph(z, spec.degree)]},
        "gains": {"gamma": 1.0, "lambda": 0.85, "k": 0.35},
        "control_point_distance": d,
        "dt": spec.dt,
        "duration": spec.duration,
        "transition_time": 0.8,
        "reference": reference,
        "obstacles": [{"kind": "circle", "center": [_number(x), _number(y)],
                       "sigma": spec.obstacle_sigma} for x, y in columns],
        "robot_security_distance": spec.robot_security_distance,
        "robot_radius": spec.robot_radius,
        "controller": {"transition": "continuous", "release": "inward",
                       "neighbour_velocity": "delayed"},
        "sensing": {"mode": "ideal"},
    }


def _flow(value: Any) -> str:
    """YAML flow text of plain data (floats always with a point: YAML 1.1 reads 1e-06 as a
    string)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        text = repr(value)
        return text if ("." in text or "inf" in text or "nan" in text) and "e" not in text \
            else f"{value:.6f}"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return value
    if isinstance(value, list):
        return "[" + ", ".join(_flow(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_flow(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"no YAML for {value!r}")


def scenario_yaml(data: dict[str, Any], comment: str = "") -> str:
    """The scenario as a YAML file: one line per robot, edge and obstacle."""
    lines = [f"# {line}" for line in comment.splitlines()]
    for key, value in data.items():
        if key in ("robots", "obstacles") and value:
            lines.append(f"{key}:")
            lines += [f"  - {_flow(item)}" for item in value]
        elif key == "graph" and value["edges"]:
            lines.append("graph:")
            lines.append("  edges:")
            lines += [f"    - {_flow(edge)}" for edge in value["edges"]]
        else:
            lines.append(f"{key}: {_flow(value)}")
    return "\n".join(lines) + "\n"
