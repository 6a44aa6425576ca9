"""What the views of a run show, computed with numpy only (no Rerun, no matplotlib): robot
colours, obstacle outlines and the quantities derived from a frame. Shared by the Rerun layout
(`orchestrator.outputs.recording`) and the figures (`orchestrator.outputs.figures`)."""

from __future__ import annotations

import colorsys
import math
from typing import Any

import numpy as np

from protocol.scenario import geometry
from protocol.scenario.spec import CircleObstacle, Scenario
from protocol.rules.control_point import control_points

ROBOT_PALETTE = [(31, 119, 180), (44, 160, 44), (148, 103, 189), (23, 190, 207),
                 (140, 86, 75), (227, 119, 194), (188, 189, 34), (127, 127, 127),
                 (255, 127, 14), (0, 90, 140),
                 (174, 199, 232), (152, 223, 138), (197, 176, 213), (158, 218, 229),
                 (196, 156, 148), (247, 182, 210), (219, 219, 141), (57, 57, 57),
                 (255, 187, 120), (106, 61, 154)]
"""Twenty distinct colours, none of them the obstacles' red, the reference's grey-dashed or
the warning yellow; robots past the twentieth get hues of their own (`robot_colours`)."""


def robot_colours(n: int) -> np.ndarray:
    """One colour per robot: the palette, then hues spread by the golden angle (no two robots
    of a large fleet share a colour; neighbours in robot order differ most)."""
    colours = [ROBOT_PALETTE[i] for i in range(min(n, len(ROBOT_PALETTE)))]
    for i in range(len(ROBOT_PALETTE), n):
        hue = ((i - len(ROBOT_PALETTE)) * 0.381966 + 0.07) % 1.0
        r, g, b = colorsys.hsv_to_rgb(hue, 0.55 + 0.3 * (i % 2), 0.85 - 0.25 * (i % 3 == 0))
        colours.append((round(255 * r), round(255 * g), round(255 * b)))
    return np.array(colours, dtype=np.uint8).reshape(n, 3)


def circle(centre: tuple[float, float], radius: float, points: int = 64) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * math.pi, points)
    return np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)], axis=-1)


def security_outline(o: Any) -> np.ndarray:
    """The sigma boundary [P,2] (`protocol.scenario.geometry.security_outline`, the outline
    the ROS 2 markers draw too)."""
    return np.array(geometry.security_outline(o))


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
