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
All functions are pure and vectorised over robots; randomness comes from the caller's Generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocol.scenario import CircleObstacle, PolygonObstacle, Scenario


@dataclass(frozen=True)
class ObstacleField:
    """The static obstacles as arrays."""

    circle_center: np.ndarray
    """[C,2] m"""
    circle_radius: np.ndarray
    """[C] m"""
    circle_sigma: np.ndarray
    """[C] m"""
    polygons: tuple[np.ndarray, ...]
    """Each [V,2], counter-clockwise."""
    polygon_sigma: np.ndarray
    """[P] m"""

    @classmethod
    def from_scenario(cls, s: Scenario) -> "ObstacleField":
        circles = [o for o in s.obstacles if isinstance(o, CircleObstacle)]
        polygons = [o for o in s.obstacles if isinstance(o, PolygonObstacle)]
        return cls(np.array([c.center for c in circles], dtype=float).reshape(-1, 2),
                   np.array([c.radius for c in circles], dtype=float),
                   np.array([c.sigma for c in circles], dtype=float),
                   tuple(np.array(p.vertices, dtype=float) for p in polygons),
                   np.array([p.sigma for p in polygons], dtype=float))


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


def _to_robot_frame(offset: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    out = np.empty_like(offset)
    out[:, 0] = c * offset[:, 0] + s * offset[:, 1]
    out[:, 1] = -s * offset[:, 0] + c * offset[:, 1]
    return out


def nearest_obstacle(field: ObstacleField, alpha: np.ndarray, c: np.ndarray, s: np.ndarray,
                     robot_sigma: float) -> Readings:
    """Ideal sensing for every robot. alpha [N,2]; c, s = cos, sin of the headings [N]."""
    n = alpha.shape[0]
    offsets = []      # each [N,K,2]: control point -> candidate point
    signed = []       # each [N,K]: signed distance (negative inside)
    sigmas = []       # each [K]
    if field.circle_center.shape[0]:
        vec = alpha[:, None, :] - field.circle_center[None]            # centre -> robot
        dist = np.sqrt(vec[..., 0] * vec[..., 0] + vec[..., 1] * vec[..., 1])
        surface = dist - field.circle_radius
        scale = surface / np.maximum(dist, 1e-12)
        offsets.append(-vec * scale[..., None])
        signed.append(surface)
        sigmas.append(field.circle_sigma)
    if n > 1:
        vec = alpha[:, None, :] - alpha[None]
        dist = np.sqrt(vec[..., 0] * vec[..., 0] + vec[..., 1] * vec[..., 1])
        dist[np.arange(n), np.arange(n)] = np.inf
        offsets.append(-vec)
        signed.append(dist)
        sigmas.append(np.full(n, robot_sigma))
    for vertices, sigma in zip(field.polygons, field.polygon_sigma):
        nearest, dist, inside = polygon_nearest(alpha, vertices)
        offsets.append((nearest - alpha)[:, None, :])
        signed.append(np.where(inside, -dist, dist)[:, None])
        sigmas.append(np.array([sigma]))
    if not signed:
        return Readings(np.zeros((n, 2)), np.zeros(n, bool), np.zeros(n), np.zeros(n, bool),
                        np.full(n, np.inf))
    all_signed = np.concatenate(signed, axis=1)
    all_sigma = np.concatenate(sigmas)
    clearance = all_signed - all_sigma
    best = np.argmin(clearance, axis=1)
    rows = np.arange(n)
    offset = np.concatenate(offsets, axis=1)[rows, best]
    return Readings(_to_robot_frame(offset, c, s), all_signed[rows, best] < 0.0,
                    all_sigma[best], np.isfinite(clearance[rows, best]), clearance[rows, best])


def _ray_circle(origin: np.ndarray, direction: np.ndarray, centre: np.ndarray,
                radius: np.ndarray) -> np.ndarray:
    """Range along rays to circles. origin [N,2], direction [N,B,2], centre [K,2], radius [K]
    -> [N,B,K] (inf for a miss; 0 if the origin is inside)."""
    f = origin[:, None, :] - centre[None]                             # centre -> origin [N,K,2]
    b = np.einsum("nbi,nki->nbk", direction, f)
    cc = (f[..., 0] * f[..., 0] + f[..., 1] * f[..., 1] - radius * radius)[:, None, :]
    disc = b * b - cc
    root = np.sqrt(np.maximum(disc, 0.0))
    near, far = -b - root, -b + root
    hit = (disc >= 0.0) & (far >= 0.0)
    return np.where(hit, np.maximum(near, 0.0), np.inf)


def _ray_polygon(origin: np.ndarray, direction: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Range along rays [N,B,2] to a polygon's edges -> [N,B]."""
    a = vertices
    e = np.roll(vertices, -1, axis=0) - vertices                      # [V,2]
    ao = a[None] - origin[:, None, :]                                 # [N,V,2]
    dx, dy = direction[..., 0][..., None], direction[..., 1][..., None]   # [N,B,1]
    denom = dx * e[:, 1] - dy * e[:, 0]                               # cross(dir, e) [N,B,V]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ao[:, None, :, 0] * e[:, 1] - ao[:, None, :, 1] * e[:, 0]) / denom
        u = (ao[:, None, :, 0] * dy - ao[:, None, :, 1] * dx) / denom
    hit = (np.abs(denom) > 1e-15) & (t >= 0.0) & (u >= 0.0) & (u <= 1.0)
    return np.min(np.where(hit, t, np.inf), axis=-1)


def range_scan(field: ObstacleField, alpha: np.ndarray, theta: np.ndarray,
               body_centre: np.ndarray, robot_radius: float, robot_sigma: float, beams: int,
               max_range: float, noise_std: float, rng: np.random.Generator) -> Readings:
    """Simulated scanning range finder at each control point; returns the most urgent hit.

    alpha, body_centre [N,2]; theta [N]. Beam b points at theta + 2 pi b / beams."""
    n = alpha.shape[0]
    bearing = 2.0 * np.pi * np.arange(beams) / beams                  # robot frame [B]
    angle = theta[:, None] + bearing
    direction = np.stack([np.cos(angle), np.sin(angle)], axis=-1)     # [N,B,2]
    ranges = []
    sigmas = []
    if field.circle_center.shape[0]:
        ranges.append(_ray_circle(alpha, direction, field.circle_center, field.circle_radius))
        sigmas.append(np.broadcast_to(field.circle_sigma, (n, field.circle_sigma.shape[0])))
    if n > 1:
        r = _ray_circle(alpha, direction, body_centre, np.full(n, robot_radius))
        r[np.arange(n), :, np.arange(n)] = np.inf                    # not its own body
        ranges.append(r)
        sigmas.append(np.full((n, n), robot_sigma))
    for vertices, sigma in zip(field.polygons, field.polygon_sigma):
        ranges.append(_ray_polygon(alpha, direction, vertices)[..., None])
        sigmas.append(np.full((n, 1), sigma))
    if not ranges:
        return Readings(np.zeros((n, 2)), np.zeros(n, bool), np.zeros(n), np.zeros(n, bool),
                        np.full(n, np.inf))
    all_range = np.concatenate(ranges, axis=-1)                       # [N,B,K]
    all_sigma = np.concatenate(sigmas, axis=-1)                       # [N,K]
    first = np.argmin(all_range, axis=-1)                             # object hit per beam
    beam_range = np.take_along_axis(all_range, first[..., None], -1)[..., 0]
    beam_sigma = np.take_along_axis(all_sigma, first, -1)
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
