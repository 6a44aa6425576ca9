"""The smallest gap between bodies over a run: the robustness of `no_collision` (pure).

A robot's body is a disc of `robot_radius` around its wheel-axis centre (model/contacts.py);
the gap between two robots is their centres' distance minus two radii, between a robot and a
circle the distance to the circle's centre minus both radii, and between a robot and a convex
polygon the distance to its boundary (negative inside) minus the radius. A gap below 0 is a
contact (model/contacts.py counts the same overlaps: distance < reach); 0 touches, not counted.

Cost: robot pairs as a vectorised numpy minimum over each step's pairs (`robot_gaps`, which the
clearance figure draws too), in chunks of steps that hold at most `PAIRWISE_CELLS` distances
(O(T N^2) time, O(PAIRWISE_CELLS) memory): 7200 steps of the paper's 10 robots take 14 ms
(squared distances; one square root a step). A fleet of more than `KD_TREE_ROBOTS` robots finds
each step's nearest pair with a k-d tree instead (scipy.spatial.cKDTree, O(T N log N)).
Obstacles cost O(T N (C + V)).
"""

from __future__ import annotations

from collections.abc import Iterator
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


def robot_gaps(xy: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(gap [T], i [T], j [T]): at each step of xy [T,N,2], the smallest centre distance minus
    two radii over the pairs of robots, and that pair (the first in order i < j among equals;
    inf and -1 with fewer than two robots). A k-d tree per step past `KD_TREE_ROBOTS`."""
    steps, n = xy.shape[:2]
    gap = np.full(steps, np.inf)
    first = np.full(steps, -1, dtype=np.int64)
    second = np.full(steps, -1, dtype=np.int64)
    if n < 2:
        return gap, first, second
    if n > KD_TREE_ROBOTS:
        from scipy.spatial import cKDTree
        for k in range(steps):
            d, j = cKDTree(xy[k]).query(xy[k], k=2)
            i = int(np.argmin(d[:, 1]))
            gap[k], first[k], second[k] = d[i, 1] - 2 * radius, i, j[i, 1]
        return gap, first, second
    upper = np.triu_indices(n, 1)
    chunk = max(1, PAIRWISE_CELLS // (n * (n - 1) // 2))
    for start in range(0, steps, chunk):
        part = xy[start:start + chunk]
        diff = part[:, upper[0], :] - part[:, upper[1], :]               # [t, pairs, 2]
        squared = np.einsum("tpi,tpi->tp", diff, diff)      # the root only of each step's least
        p = np.argmin(squared, axis=1)
        rows = slice(start, start + len(part))
        gap[rows] = np.sqrt(squared[np.arange(len(part)), p]) - 2 * radius
        first[rows], second[rows] = upper[0][p], upper[1][p]
    return gap, first, second


def _robot_pairs(xy: np.ndarray, radius: float) -> tuple[float, int, tuple[int, int]]:
    """(smallest centre distance minus two radii, its step, the pair) over xy [T,N,2]."""
    gap, first, second = robot_gaps(xy, radius)
    if not len(gap) or not np.isfinite(gap.min()):
        return np.inf, -1, (-1, -1)
    k = int(np.argmin(gap))
    return float(gap[k]), k, (int(first[k]), int(second[k]))


def obstacle_gaps(s: Scenario, xy: np.ndarray) -> Iterator[tuple[str, np.ndarray]]:
    """(what, gap [T,N] [m]) for each static obstacle in turn ("circle c", "polygon p"): each
    body's gap to it along xy [T,N,2] (below 0 is a contact, as `model.contacts` counts)."""
    r = float(s.robot_radius)
    field = ObstacleField.from_scenario(s)
    for c, (cx, cy, cr) in enumerate(zip(field.circle_x, field.circle_y, field.circle_radius)):
        yield f"circle {c}", np.sqrt((xy[..., 0] - cx) ** 2 + (xy[..., 1] - cy) ** 2) - cr - r
    for p, vertices in enumerate(field.polygons):
        _, dist, inside = polygon_nearest(xy, vertices)
        yield f"polygon {p}", np.where(inside, -dist, dist) - r


def smallest_gap(s: Scenario, pose: np.ndarray) -> Gap:
    """The smallest gap between bodies along poses [T,N,>=2] (see the module docstring)."""
    xy = np.asarray(pose, dtype=float)[..., :2]
    ids = s.robot_ids
    gap, step, (i, j) = _robot_pairs(xy, float(s.robot_radius))
    best = Gap(gap, step, f"{ids[i]} and {ids[j]}" if step >= 0 else "nothing")
    for what, d in obstacle_gaps(s, xy):
        k, i = np.unravel_index(int(np.argmin(d)), d.shape)
        if d[k, i] < best.gap_m:
            best = Gap(float(d[k, i]), int(k), f"{ids[i]} and {what}")
    return best
