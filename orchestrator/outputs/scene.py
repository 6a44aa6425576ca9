"""What the views of a run show, computed with numpy (no Rerun; matplotlib only for a large
fleet's colour map): robot colours, obstacle outlines and the quantities derived from a frame.
Shared by the Rerun layout (`orchestrator.outputs.recording`) and the figures
(`orchestrator.outputs.figures`)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from protocol.scenario.spec import CircleObstacle, Scenario
from protocol.rules.control_point import control_points

TAB10 = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
         (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]
"""matplotlib's tab10, as 8-bit RGB: the colours of a fleet of at most 10 robots."""
TAB20 = [(31, 119, 180), (174, 199, 232), (255, 127, 14), (255, 187, 120), (44, 160, 44),
         (152, 223, 138), (214, 39, 40), (255, 152, 150), (148, 103, 189), (197, 176, 213),
         (140, 86, 75), (196, 156, 148), (227, 119, 194), (247, 182, 210), (127, 127, 127),
         (199, 199, 199), (188, 189, 34), (219, 219, 141), (23, 190, 207), (158, 218, 229)]
"""matplotlib's tab20, as 8-bit RGB: the colours of a fleet of 11 to 20 robots."""
ROBOT_COLOUR_MAP = "viridis"
"""Past 20 robots, robot i's colour is this perceptually uniform map at (i - 1) / (n - 1): no
20 colours can be told apart by name beyond that, so the colour says where in the robot order
a robot is (a figure that colours robots so draws a colour bar of the robot index)."""


def robot_colours(n: int) -> np.ndarray:
    """[n,3] uint8, one colour per robot in robot order: tab10 for up to 10 robots (all ten
    distinct; the old palette's first and tenth were both blue), tab20 for up to 20, then
    `ROBOT_COLOUR_MAP` along the robot index. The Rerun recording and the figures share it."""
    if n <= len(TAB10):
        return np.array(TAB10[:n], dtype=np.uint8).reshape(n, 3)
    if n <= len(TAB20):
        return np.array(TAB20[:n], dtype=np.uint8)
    from matplotlib import colormaps       # only for a large fleet: the paper's cases need none
    rgba = colormaps[ROBOT_COLOUR_MAP](np.linspace(0.0, 1.0, n))
    return np.round(255 * rgba[:, :3]).astype(np.uint8)


def circle(centre: tuple[float, float], radius: float, points: int = 64) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * math.pi, points)
    return np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)], axis=-1)


def security_outline(o: Any) -> np.ndarray:
    """The sigma boundary: a circle around a circle, a rounded offset around a polygon."""
    if isinstance(o, CircleObstacle):
        return circle(o.center, o.radius + o.sigma)
    v = np.array(o.vertices)
    pts = []
    for i in range(len(v)):
        a, b = v[i - 1], v[i]
        edge = b - a
        normal = np.array([edge[1], -edge[0]]) / np.linalg.norm(edge)   # outward for CCW
        pts += [a + o.sigma * normal, b + o.sigma * normal]
    pts.append(pts[0])
    return np.array(pts)


class Derived:
    """Quantities the views need, computed from a frame (pure numpy)."""

    def __init__(self, s: Scenario) -> None:
        self.s = s
        self.ids = s.robot_ids
        self.n = len(self.ids)
        self.leader = s.index_of(s.leader)
        self.z = np.array([r.z for r in s.robots], dtype=float)
        self.edges = np.array([(s.index_of(e.a), s.index_of(e.b)) for e in s.edges],
                              dtype=int).reshape(-1, 2)
        self.weights = np.array([e.weight for e in s.edges], dtype=float)
        self.colours = robot_colours(self.n)

    def alpha(self, pose: np.ndarray) -> np.ndarray:
        return control_points(pose, self.s.control_point_distance)

    def consensus_error(self, alpha_v: np.ndarray) -> np.ndarray:
        """e_v_i = sum_j a_ij (alpha_v_j - alpha_v_i) (eq. 28), for [...,N,2]."""
        out = np.zeros_like(alpha_v)
        for (i, j), w in zip(self.edges, self.weights):
            diff = alpha_v[..., j, :] - alpha_v[..., i, :]
            out[..., i, :] += w * diff
            out[..., j, :] -= w * diff
        return out

    def security_active(self, alpha: np.ndarray) -> np.ndarray:
        """[...,K] whether some robot's control point is inside obstacle k's sigma."""
        from protocol.scenario.geometry import obstacle_distance
        flat = alpha.reshape(-1, self.n, 2)
        out = np.zeros((flat.shape[0], len(self.s.obstacles)), dtype=bool)
        for k, o in enumerate(self.s.obstacles):
            if isinstance(o, CircleObstacle):
                dist = np.linalg.norm(flat - o.center, axis=-1) - o.radius
            else:
                dist = np.array([[obstacle_distance(o, tuple(p)) for p in row] for row in flat])
            out[:, k] = (dist < o.sigma).any(axis=-1)
        return out.reshape(alpha.shape[:-2] + (len(self.s.obstacles),))


def named_robots(dv: "Derived", consensus: np.ndarray, clearance: np.ndarray
                 ) -> dict[int, str]:
    """The robots drawn by name beside an envelope, each with why: the leader, the one with the
    worst consensus error ("worst consensus"), the one with the closest approach (a robot that
    is two of these is named once, with both, a line each)."""
    roles = [(dv.leader, "leader")]
    if consensus.size:
        worst = np.nanmax(np.hypot(consensus[..., 0], consensus[..., 1]), axis=0)
        roles.append((int(np.argmax(worst)), "worst consensus"))
    if clearance.size:
        roles.append((int(np.argmin(np.nanmin(clearance, axis=0))), "closest approach"))
    named: dict[int, str] = {}
    for i, role in roles:
        named[i] = f"{named[i]},\n{role}" if i in named else role
    return named
