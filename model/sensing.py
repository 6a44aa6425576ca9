"""What each robot senses: its nearest obstacle, ideally or through a simulated range finder.

Obstacles are the scenario's static circles and convex polygons plus the other robots. Sensing
happens at a robot's control point alpha (the paper's rho is measured from alpha, eq. 19).

* Ideal: the exact nearest point. Circles are sensed at their surface (at the centre for the
  paper's point columns), other robots at their control points (the paper treats agents as
  point obstacles), polygons at the nearest boundary point. Among all candidates the robot picks
  the one with the smallest clearance rho - sigma: with one security distance for everything that
  is the nearest obstacle, and with different ones it is the most urgent.
* Range finder: `beams` rays over 360 degrees from alpha, hitting circles, polygon edges and the
  other robots' bodies (discs of `robot_radius` around their wheel-axis centres), with seeded
  Gaussian range noise; the reading is the hit with the smallest range - sigma (each hit carries
  the security distance of what it hit, as if the sensor segmented obstacles from robots).

Readings are returned in the robot frame (x forward, y left), as a sensor on the robot gives them.
Ideal sensing and the range finder's beams are scalar code (compiled in the world process and
the reference run, `model.compiled`); the range finder's noise comes from the caller's
Generator. All functions are pure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from protocol.scenario.spec import CircleObstacle, PolygonObstacle, Scenario


@dataclass(frozen=True)
class ObstacleField:
    """The static obstacles as flat arrays (so compiled code can read them)."""

    circle_x: np.ndarray
    """[C] centres [m]"""
    circle_y: np.ndarray
    circle_radius: np.ndarray
    """[C] physical radii [m]"""
    circle_sigma: np.ndarray
    """[C] security distances [m]"""
    vertex_x: np.ndarray
    """[V] all polygon vertices, polygon after polygon, each counter-clockwise [m]"""
    vertex_y: np.ndarray
    polygon_start: np.ndarray
    """[P] index of each polygon's first vertex (int)"""
    polygon_count: np.ndarray
    """[P] number of vertices (int)"""
    polygon_sigma: np.ndarray
    """[P] security distances [m]"""

    @classmethod
    def from_scenario(cls, s: Scenario) -> "ObstacleField":
        circles = [o for o in s.obstacles if isinstance(o, CircleObstacle)]
        polygons = [o for o in s.obstacles if isinstance(o, PolygonObstacle)]
        counts = [len(p.vertices) for p in polygons]
        starts = np.cumsum([0] + counts[:-1]) if polygons else np.zeros(0)
        vertices = [v for p in polygons for v in p.vertices]
        return cls(np.array([c.center[0] for c in circles], dtype=float),
                   np.array([c.center[1] for c in circles], dtype=float),
                   np.array([c.radius for c in circles], dtype=float),
                   np.array([c.sigma for c in circles], dtype=float),
                   np.array([v[0] for v in vertices], dtype=float),
                   np.array([v[1] for v in vertices], dtype=float),
                   np.asarray(starts, dtype=np.int64), np.array(counts, dtype=np.int64),
                   np.array([p.sigma for p in polygons], dtype=float))

    @property
    def circle_center(self) -> np.ndarray:
        return np.stack([self.circle_x, self.circle_y], axis=-1).reshape(-1, 2)

    @property
    def polygons(self) -> tuple[np.ndarray, ...]:
        return tuple(np.stack([self.vertex_x[a:a + n], self.vertex_y[a:a + n]], axis=-1)
                     for a, n in zip(self.polygon_start, self.polygon_count))

    def arrays(self) -> tuple[np.ndarray, ...]:
        """The arguments `nearest_obstacle` takes after the robot positions, in order."""
        return (self.circle_x, self.circle_y, self.circle_radius, self.circle_sigma,
                self.vertex_x, self.vertex_y, self.polygon_start, self.polygon_count,
                self.polygon_sigma)


@dataclass(frozen=True)
class Readings:
    offset_robot: np.ndarray
    """[N,2] from the control point to the sensed obstacle point, robot frame [m]."""
    inside: np.ndarray
    """[N] bool: the control point is inside the obstacle (offset points the way out)."""
    sigma: np.ndarray
    """[N] security distance of the sensed obstacle [m]."""
    valid: np.ndarray
    """[N] bool: something was sensed."""
    clearance: np.ndarray
    """[N] sensed distance minus sigma [m] (inf when nothing was sensed)."""


def nearest_obstacle(i: int, alpha_x: Sequence[float], alpha_y: Sequence[float],
                     robot_count: int, robot_sigma: float,
                     circle_x: Sequence[float], circle_y: Sequence[float],
                     circle_radius: Sequence[float], circle_sigma: Sequence[float],
                     vertex_x: Sequence[float], vertex_y: Sequence[float],
                     polygon_start: Sequence[int], polygon_count: Sequence[int],
                     polygon_sigma: Sequence[float]
                     ) -> tuple[float, float, bool, float, bool, float]:
    """Ideal sensing for robot i: the candidate with the smallest clearance rho - sigma.

    Candidates in order: circles, the other robots' control points, polygons (the first wins a
    tie). Returns (offset_x, offset_y [m, world frame, from alpha_i to the point], inside,
    sigma [m], valid, clearance [m]). Scalar code using only `math` (compilable, see
    model.law)."""
    px = alpha_x[i]
    py = alpha_y[i]
    best = math.inf
    best_x = 0.0
    best_y = 0.0
    best_inside = False
    best_sigma = 0.0
    for c in range(len(circle_x)):
        vx = px - circle_x[c]                       # centre -> robot
        vy = py - circle_y[c]
        dist = math.sqrt(vx * vx + vy * vy)
        surface = dist - circle_radius[c]
        clearance = surface - circle_sigma[c]
        if clearance < best:
            scale = surface / (dist if dist > 1e-12 else 1e-12)
            best, best_x, best_y = clearance, -vx * scale, -vy * scale
            best_inside, best_sigma = surface < 0.0, circle_sigma[c]
    for j in range(robot_count):
        if j == i:
            continue
        vx = px - alpha_x[j]
        vy = py - alpha_y[j]
        clearance = math.sqrt(vx * vx + vy * vy) - robot_sigma
        if clearance < best:
            best, best_x, best_y, best_inside, best_sigma = clearance, -vx, -vy, False, robot_sigma
    for p in range(len(polygon_start)):
        start = polygon_start[p]
        count = polygon_count[p]
        nearest = math.inf
        qx = 0.0
        qy = 0.0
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
            dist = math.sqrt(dx * dx + dy * dy)
            if dist < nearest:
                nearest, qx, qy = dist, dx, dy
            if ex * ry - ey * rx < 0.0:
                inside = False
        signed = -nearest if inside else nearest
        clearance = signed - polygon_sigma[p]
        if clearance < best:
            best, best_x, best_y = clearance, qx, qy
            best_inside, best_sigma = inside, polygon_sigma[p]
    return best_x, best_y, best_inside, best_sigma, best < math.inf, best


def to_robot_frame(offset_x: float, offset_y: float, c: float, s: float) -> tuple[float, float]:
    """World-frame offset -> robot frame (x forward, y left), for a heading with cos c, sin s."""
    return c * offset_x + s * offset_y, -s * offset_x + c * offset_y


def polygon_nearest(points: np.ndarray, vertices: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest boundary point of a convex CCW polygon for points [...,2].

    Returns (nearest [...,2], distance [...], inside [...] bool)."""
    a = vertices
    e = np.roll(vertices, -1, axis=0) - vertices                       # [V,2]
    rel = points[..., None, :] - a                                      # [...,V,2]
    t = np.clip((rel[..., 0] * e[:, 0] + rel[..., 1] * e[:, 1])
                / (e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1]), 0.0, 1.0)    # [...,V]
    qx = a[:, 0] + t * e[:, 0]
    qy = a[:, 1] + t * e[:, 1]
    dx = qx - points[..., None, 0]
    dy = qy - points[..., None, 1]
    dist = np.sqrt(dx * dx + dy * dy)
    best = np.argmin(dist, axis=-1)[..., None]
    nearest = np.stack([np.take_along_axis(qx, best, -1)[..., 0],
                        np.take_along_axis(qy, best, -1)[..., 0]], axis=-1)
    inside = np.all(e[:, 0] * rel[..., 1] - e[:, 1] * rel[..., 0] >= 0.0, axis=-1)
    return nearest, np.take_along_axis(dist, best, -1)[..., 0], inside






def beam_hits(rays: tuple, field: tuple, bodies: tuple, out: tuple) -> None:
    """For each robot i and beam b: the range to the first thing the beam hits and that
    thing's security distance, into `out` = (beam_range, beam_sigma) [N,B]. `rays` = (origin_x,
    origin_y [N], dir_x, dir_y [N,B]); `field` = `ObstacleField.arrays()`; `bodies` = (body_x,
    body_y [N], body_radius, robot_sigma).

    Candidates in order: circles, the other robots' bodies, polygon edges; a tie goes to the
    earlier one, and a beam that hits nothing has range inf and the first candidate's sigma.
    Scalar loops, so the world and the reference run can compile it (the vectorised form spent
    5 ms a step on 5 robots x 360 beams); the tests hold it to that form bit for bit."""
    origin_x, origin_y, dir_x, dir_y = rays
    (circle_x, circle_y, circle_radius, circle_sigma, vertex_x, vertex_y, polygon_start,
     polygon_count, polygon_sigma) = field
    body_x, body_y, body_radius, robot_sigma = bodies
    beam_range, beam_sigma = out
    n, beams = dir_x.shape
    circles = circle_x.shape[0]
    first_sigma = circle_sigma[0] if circles else (robot_sigma if n > 1 else
                                                   (polygon_sigma[0] if polygon_sigma.shape[0]
                                                    else 0.0))
    for i in range(n):
        ox, oy = origin_x[i], origin_y[i]
        for b in range(beams):
            dx, dy = dir_x[i, b], dir_y[i, b]
            best, best_sigma = math.inf, first_sigma
            for c in range(circles + n):
                if c < circles:
                    cx, cy, radius, sigma = circle_x[c], circle_y[c], circle_radius[c], \
                        circle_sigma[c]
                else:
                    if c - circles == i:
                        continue            # not its own body
                    cx, cy, radius, sigma = body_x[c - circles], body_y[c - circles], \
                        body_radius, robot_sigma
                fx, fy = ox - cx, oy - cy
                proj = dx * fx + dy * fy
                disc = proj * proj - (fx * fx + fy * fy - radius * radius)
                root = math.sqrt(max(disc, 0.0))
                if disc >= 0.0 and -proj + root >= 0.0:
                    r = max(-proj - root, 0.0)
                    if r < best:
                        best, best_sigma = r, sigma
            for p in range(polygon_start.shape[0]):
                start, count = polygon_start[p], polygon_count[p]
                nearest = math.inf
                for v in range(count):
                    w = start + (v + 1) % count
                    ax, ay = vertex_x[start + v], vertex_y[start + v]
                    ex, ey = vertex_x[w] - ax, vertex_y[w] - ay
                    aox, aoy = ax - ox, ay - oy
                    denom = dx * ey - dy * ex
                    if abs(denom) > 1e-15:
                        along = (aox * ey - aoy * ex) / denom
                        u = (aox * dy - aoy * dx) / denom
                        if along >= 0.0 and 0.0 <= u <= 1.0 and along < nearest:
                            nearest = along
                if nearest < best:
                    best, best_sigma = nearest, polygon_sigma[p]
            beam_range[i, b] = best
            beam_sigma[i, b] = best_sigma


def range_scan(field: ObstacleField, alpha: np.ndarray, theta: np.ndarray,
               body_centre: np.ndarray, robot_radius: float, robot_sigma: float, beams: int,
               max_range: float, noise_std: float, rng: np.random.Generator,
               hits=beam_hits) -> Readings:
    """Simulated scanning range finder at each control point; returns the most urgent hit.

    alpha, body_centre [N,2]; theta [N]. Beam b points at theta + 2 pi b / beams. `hits` is
    `beam_hits` or its compiled version (`model.compiled`)."""
    n = alpha.shape[0]
    if not (field.circle_x.shape[0] or n > 1 or field.polygon_start.shape[0]):
        return Readings(np.zeros((n, 2)), np.zeros(n, bool), np.zeros(n), np.zeros(n, bool),
                        np.full(n, np.inf))
    bearing = 2.0 * np.pi * np.arange(beams) / beams                  # robot frame [B]
    angle = theta[:, None] + bearing
    beam_range = np.empty((n, beams))
    beam_sigma = np.empty((n, beams))
    c = np.ascontiguousarray
    obstacles = field.arrays()
    hits((c(alpha[:, 0]), c(alpha[:, 1]), np.cos(angle), np.sin(angle)), obstacles,
         (c(body_centre[:, 0]), c(body_centre[:, 1]), float(robot_radius), float(robot_sigma)),
         (beam_range, beam_sigma))
    if noise_std > 0.0:
        beam_range = np.maximum(beam_range + rng.normal(0.0, noise_std, beam_range.shape), 0.0)
    beam_range = np.where(beam_range <= max_range, beam_range, np.inf)
    clearance = beam_range - beam_sigma
    best = np.argmin(clearance, axis=1)
    rows = np.arange(n)
    distance = beam_range[rows, best]
    valid = np.isfinite(distance)
    safe = np.where(valid, distance, 0.0)
    offset = np.stack([safe * np.cos(bearing[best]), safe * np.sin(bearing[best])], axis=-1)
    return Readings(offset, np.zeros(n, bool), beam_sigma[rows, best], valid,
                    clearance[rows, best])


def scenario_scan(s: Any, field: ObstacleField, alpha: np.ndarray, pose: np.ndarray,
                  rng: np.random.Generator, hits=beam_hits) -> Readings:
    """The scenario's range finder (`sensing.mode: range_finder`) at every robot's control
    point `alpha` [N,2], from its pose [N,3]: the one call the world process and the in-process
    engine make, so both draw the same noise in the same order."""
    se = s.sensing
    return range_scan(field, alpha, pose[:, 2], pose[:, :2], s.robot_radius,
                      s.robot_security_distance, se.beams, se.max_range, se.noise_std, rng, hits)




def scan_nearest(ranges: np.ndarray, angle_min: float, angle_increment: float,
                 range_min: float, range_max: float, control_point_distance: float,
                 sigma: float, scanner: tuple[float, float] = (0.0, 0.0)
                 ) -> tuple[tuple[float, float], float, bool, float]:
    """The reading a measured scan (`sensor_msgs/LaserScan`: beam b at angle_min + b
    angle_increment in the robot frame, from the scanner at `scanner` in that frame) gives
    the control point at (d, 0): (offset_robot, sigma, valid, clearance) of the scanned point
    nearest it. A real scan says nothing of what it hit, so every point has one security
    distance `sigma`; ranges outside [range_min, range_max] or not finite are no hit."""
    r = np.asarray(ranges, dtype=float)
    angle = angle_min + angle_increment * np.arange(r.shape[0])
    hit = np.isfinite(r) & (r >= range_min) & (r <= range_max)
    if not hit.any():
        return (0.0, 0.0), sigma, False, math.inf
    x = scanner[0] + r[hit] * np.cos(angle[hit]) - control_point_distance
    y = scanner[1] + r[hit] * np.sin(angle[hit])
    distance = np.hypot(x, y)
    best = int(np.argmin(distance))
    return (float(x[best]), float(y[best])), sigma, True, float(distance[best]) - sigma


def body_scan(field: ObstacleField, pose: np.ndarray, robot_radius: float, beams: int,
              max_range: float, hits=beam_hits) -> np.ndarray:
    """[N,B] ranges of a scanner at each body's centre (wheel axis), beam b at theta +
    2 pi b / B, hitting the obstacles and the other robots' bodies (inf: nothing within
    max_range): what `fleet ros2-sim --scans` publishes as each robot's LaserScan."""
    n = pose.shape[0]
    bearing = 2.0 * np.pi * np.arange(beams) / beams
    angle = pose[:, 2][:, None] + bearing
    beam_range = np.empty((n, beams))
    c = np.ascontiguousarray
    hits((c(pose[:, 0]), c(pose[:, 1]), np.cos(angle), np.sin(angle)), field.arrays(),
         (c(pose[:, 0]), c(pose[:, 1]), float(robot_radius), 0.0),
         (beam_range, np.empty((n, beams))))
    return np.where(beam_range <= max_range, beam_range, np.inf)
