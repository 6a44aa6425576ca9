"""Independent references the tests hold the product to, written apart from the code they
check: the transition h(t) as two plain functions (the law inlines them), the decoupling matrix
M(theta) of the paper's eq. (4), and the range finder's beams in numpy over robots, beams and
objects (the world compiles scalar loops)."""

from __future__ import annotations

import math

import numpy as np

from model.sensing import ObstacleField


# --- the transition h(t) (paper Sec. 4; docs/decisions.md D4): a phase tau in [0, 1] rising at
# 1/t_d while the avoidance task is wanted and falling at 1/t_d while it is not;
# h = (1 - cos(pi tau)) / 2. `model.laws.paper.robot_command` inlines both formulas.

def advance(tau: float, wanted: bool, ramp_rate: float) -> float:
    """Phase after one step; ramp_rate = dt / t_d."""
    tau = tau + ramp_rate if wanted else tau - ramp_rate
    return min(max(tau, 0.0), 1.0)


def blend(tau: float) -> float:
    """h = (1 - cos(pi tau)) / 2: 0 at tau = 0, 1 at tau = 1, zero slope at both ends."""
    return 0.5 * (1.0 - math.cos(math.pi * tau))


def decoupling_matrix(theta: float, d: float) -> list[list[float]]:
    """M(theta) of eq. (4), the paper's eq. (4)."""
    return [[math.cos(theta), -d * math.sin(theta)], [math.sin(theta), d * math.cos(theta)]]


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


def range_scan_vectorised(field: ObstacleField, alpha: np.ndarray, theta: np.ndarray,
                          body_centre: np.ndarray, robot_radius: float, beams: int,
                          robot_sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """`beam_hits` written with numpy over robots, beams and objects: the independent form
    the tests compare it with. Returns (beam_range, beam_sigma) [N,B]."""
    n = alpha.shape[0]
    bearing = 2.0 * np.pi * np.arange(beams) / beams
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
    all_range = np.concatenate(ranges, axis=-1)                       # [N,B,K]
    all_sigma = np.concatenate(sigmas, axis=-1)                       # [N,K]
    first = np.argmin(all_range, axis=-1)                             # object hit per beam
    return (np.take_along_axis(all_range, first[..., None], -1)[..., 0],
            np.take_along_axis(all_sigma, first, -1))
