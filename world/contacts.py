"""Physical contacts between robot bodies and obstacles (for collision counting).

A robot's body is a disc of `robot_radius` around its wheel-axis centre. Circles have their
physical radius (0 for a point column), polygons are their own shape. Vectorised over any
leading axes, so a whole trajectory [T,N,2] is checked at once.
"""

from __future__ import annotations

import numpy as np

from world.sensing import ObstacleField, polygon_nearest


def contact_matrix(field: ObstacleField, body: np.ndarray, robot_radius: float) -> np.ndarray:
    """body [...,N,2] -> bool [...,N,N+C+P]: robot i touches robot j (j < N, symmetric, never
    itself), circle c (N + c) or polygon p (N + C + p)."""
    n = body.shape[-2]
    vec = body[..., :, None, :] - body[..., None, :, :]
    robot_robot = np.sqrt((vec * vec).sum(-1)) < 2.0 * robot_radius
    robot_robot &= ~np.eye(n, dtype=bool)
    parts = [robot_robot]
    if field.circle_center.shape[0]:
        vec = body[..., :, None, :] - field.circle_center
        parts.append(np.sqrt((vec * vec).sum(-1)) < robot_radius + field.circle_radius)
    for vertices in field.polygons:
        _, dist, inside = polygon_nearest(body, vertices)
        parts.append((inside | (dist < robot_radius))[..., None])
    return np.concatenate(parts, axis=-1)


def count_contact_onsets(contacts: np.ndarray) -> int:
    """contacts [T,N,K] -> number of contact events (a pair going from apart to touching;
    a robot-robot contact counts once per pair, not once per robot)."""
    n = contacts.shape[1]
    onset = contacts.copy()
    onset[1:] &= ~contacts[:-1]
    robot_pairs = np.triu(np.ones((n, n), dtype=bool), 1)
    robot_events = int((onset[:, :, :n] & robot_pairs).sum())
    return robot_events + int(onset[:, :, n:].sum())
