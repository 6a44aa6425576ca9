"""The smallest gap between bodies over a run: the robustness of `no_collision` (pure).

A robot's body is a disc of `robot_radius` around its wheel-axis centre (model/contacts.py);
the gap between two robots is their centres' distance minus two radii, between a robot and a
circle the distance to the circle's centre minus both radii, and between a robot and a convex
polygon the distance to its boundary (negative inside) minus the radius. A gap below 0 is a
contact (model/contacts.py counts the same overlaps: distance < reach); 0 touches, not counted.

Cost: robot pairs as a vectorised numpy minimum over steps, in chunks of steps that hold at
most `PAIRWISE_CELLS` distances (O(T N^2) time, O(PAIRWISE_CELLS) memory): 7200 steps of the
paper's 10 robots take 14 ms (squared distances; one square root). A fleet of more than `KD_TREE_ROBOTS` robots finds
each step's nearest pair with a k-d tree instead (scipy.spatial.cKDTree, O(T N log N)).
Obstacles cost O(T N (C + V)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocol.scenario.spec import Scenario
from model.sensing import ObstacleField, polygon_nearest

PAIRWISE_CELLS = 2_000_000
"""Robot-pair distances held at once (a chunk of steps x N x N)."""
KD_TREE_ROBOTS = 64
"""Above this many robots, each step's nearest pair comes from a k-d tree."""


@dataclass(frozen=True)
class Gap:
    gap_m: float
    """The smallest gap between two bodies over the run [m] (inf: nothing to meet)."""
    step: int
    """The step it happened at (-1 for none)."""
    between: str
    """What the two bodies were, in words."""


def _robot_pairs(xy: np.ndarray, radius: float) -> tuple[float, int, tuple[int, int]]:
    """(smallest centre distance minus two radii, its step, the pair) over xy [T,N,2]."""
    steps, n = xy.shape[:2]
    if n < 2:
        return np.inf, -1, (-1, -1)
    if n > KD_TREE_ROBOTS:
        from scipy.spatial import cKDTree
        best = (np.inf, -1, (-1, -1))
        for k in range(steps):
            d, j = cKDTree(xy[k]).query(xy[k], k=2)
            i = int(np.argmin(d[:, 1]))
            if d[i, 1] - 2 * radius < best[0]:
                best = (float(d[i, 1] - 2 * radius), k, (i, int(j[i, 1])))
        return best
    upper = np.triu_indices(n, 1)
    chunk = max(1, PAIRWISE_CELLS // (n * (n - 1) // 2))
    best = (np.inf, -1, (-1, -1))
    for start in range(0, steps, chunk):
        part = xy[start:start + chunk]
        diff = part[:, upper[0], :] - part[:, upper[1], :]               # [t, pairs, 2]
        squared = np.einsum("tpi,tpi->tp", diff, diff)      # the root only of the least
        k, p = np.unravel_index(int(np.argmin(squared)), squared.shape)
        gap = float(np.sqrt(squared[k, p])) - 2 * radius
        if gap < best[0]:
            best = (gap, start + int(k), (int(upper[0][p]), int(upper[1][p])))
    return best


def smallest_gap(s: Scenario, pose: np.ndarray) -> Gap:
    """The smallest gap between bodies along poses [T,N,>=2] (see the module docstring)."""
    xy = np.asarray(pose, dtype=float)[..., :2]
    r = float(s.robot_radius)
    ids = s.robot_ids
    gap, step, (i, j) = _robot_pairs(xy, r)
    best = Gap(gap, step, f"{ids[i]} and {ids[j]}" if step >= 0 else "nothing")
    field = ObstacleField.from_scenario(s)
    for c, (cx, cy, cr) in enumerate(zip(field.circle_x, field.circle_y, field.circle_radius)):
        d = np.sqrt((xy[..., 0] - cx) ** 2 + (xy[..., 1] - cy) ** 2) - cr - r      # [T,N]
        k, i = np.unravel_index(int(np.argmin(d)), d.shape)
        if d[k, i] < best.gap_m:
            best = Gap(float(d[k, i]), int(k), f"{ids[i]} and circle {c}")
    for p, vertices in enumerate(field.polygons):
        _, dist, inside = polygon_nearest(xy, vertices)
        d = np.where(inside, -dist, dist) - r
        k, i = np.unravel_index(int(np.argmin(d)), d.shape)
        if d[k, i] < best.gap_m:
            best = Gap(float(d[k, i]), int(k), f"{ids[i]} and polygon {p}")
    return best
