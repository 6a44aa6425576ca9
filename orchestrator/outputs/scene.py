"""What the views of a run show, computed with numpy (no Rerun; matplotlib only for a large
fleet's colour map): robot colours, the formation view's colours, obstacle outlines, the
quantities derived from a frame and the formation view's layers at one instant (`layers`).
Shared by the Rerun layout (`orchestrator.outputs.recording`), the figures
(`orchestrator.outputs.figures`) and the snapshot of the formation view
(`orchestrator.outputs.snapshot`), so all draw one scene."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from protocol.scenario import geometry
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

BACKGROUND_RGB = (20, 20, 30)
"""The formation view's background."""
OBSTACLE_RGB = (230, 57, 70)
SECURITY_RGB = (250, 140, 60)
SECURITY_ACTIVE_RGB = (255, 230, 0)
REFERENCE_RGB = (200, 200, 210)
"""The reference m(t): light grey (yellow is a robot inside a security circle)."""
FORMATION_RGB = (150, 150, 150)
EDGE_HEALTHY_RGB = (80, 200, 120)
EDGE_SLOW_RGB = (240, 200, 60)
EDGE_BAD_RGB = (220, 50, 50)
LOST_RGB = (90, 90, 90)
"""A robot the run goes on without (killed or frozen): its body is drawn grey."""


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
    """The sigma boundary [P,2] (`protocol.scenario.geometry.security_outline`, the outline
    the ROS 2 markers draw too)."""
    return np.array(geometry.security_outline(o))


class Derived:
    """Quantities the views need, computed from a frame (pure numpy)."""

    def __init__(self, s: Scenario) -> None:
        self.scenario = s
        self.ids = s.robot_ids
        self.robot_count = len(self.ids)
        self.leader = s.index_of(s.leader)
        self.offsets = np.array([r.z for r in s.robots], dtype=float)
        self.edges = np.array([(s.index_of(e.a), s.index_of(e.b)) for e in s.edges],
                              dtype=int).reshape(-1, 2)
        self.weights = np.array([e.weight for e in s.edges], dtype=float)
        self.colours = robot_colours(self.robot_count)

    def alpha(self, pose: np.ndarray) -> np.ndarray:
        return control_points(pose, self.scenario.control_point_distance)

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
        flat = alpha.reshape(-1, self.robot_count, 2)
        out = np.zeros((flat.shape[0], len(self.scenario.obstacles)), dtype=bool)
        for k, o in enumerate(self.scenario.obstacles):
            if isinstance(o, CircleObstacle):
                dist = np.linalg.norm(flat - o.center, axis=-1) - o.radius
            else:
                dist = np.array([[obstacle_distance(o, tuple(p)) for p in row] for row in flat])
            out[:, k] = (dist < o.sigma).any(axis=-1)
        return out.reshape(alpha.shape[:-2] + (len(self.scenario.obstacles),))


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


def virtual_colours(colours: np.ndarray) -> np.ndarray:
    """The virtual agents: a light tint of their robots' colours."""
    return colours // 2 + 120


def path_colours(colours: np.ndarray) -> np.ndarray:
    """The whole paths of a finished run: a dim shade of the robots' colours."""
    return colours // 3 + 40


def live_colours(colours: np.ndarray, live: np.ndarray | None) -> np.ndarray:
    """Robot colours with the lost robots grey."""
    if live is None or len(live) != len(colours) or live.all():
        return colours
    out = colours.copy()
    out[~live] = LOST_RGB
    return out


def edge_colours(age_ms: np.ndarray | None, loss: np.ndarray | None, dt: float,
                 count: int) -> np.ndarray:
    """Green when states arrive within a quarter period and none are lost, yellow when slower
    than that or losing under 5 %, red beyond (green without measurements: a finished run's
    trajectory has no message timing)."""
    colours = np.tile(np.array(EDGE_HEALTHY_RGB, dtype=np.uint8), (count, 1))
    if age_ms is None or loss is None:
        return colours
    slow = (age_ms > dt * 250.0) | (loss > 0.0)
    bad = (age_ms > dt * 1000.0) | (loss > 0.05)
    colours[slow] = EDGE_SLOW_RGB
    colours[bad] = EDGE_BAD_RGB
    return colours


def label_offset(s: Scenario) -> np.ndarray:
    """Where a robot's name is drawn, from its centre: just above its body, on the background
    (Rerun draws a label on a chip of its point's colour, unreadable over the robot's own disc)."""
    return np.array([0.0, 2.2 * s.robot_radius])


def label_rgb(colours: np.ndarray) -> np.ndarray:
    """A robot's name in a light tint of its colour: Rerun writes a label in its point's colour
    on a grey chip, on which the full colour reads poorly."""
    return (0.35 * colours + 0.65 * 255).astype(np.uint8)


def obstacle_outlines(s: Scenario) -> tuple[list[np.ndarray], list[tuple[float, float]],
                                             list[float]]:
    """Each obstacle's outline (closed), and the centre and radius of the disc drawn on it (a
    point obstacle is a visible dot)."""
    outlines, fills, radii = [], [], []
    for o in s.obstacles:
        if isinstance(o, CircleObstacle):
            outlines.append(circle(o.center, max(o.radius, 0.03)))
            fills.append(o.center)
            radii.append(max(o.radius, 0.06))
        else:
            v = np.array(o.vertices)
            outlines.append(np.vstack([v, v[:1]]))
            fills.append(tuple(v.mean(axis=0)))
            radii.append(0.06)
    return outlines, fills, radii


@dataclass(frozen=True)
class Layers:
    """The formation view at one instant (world frame [m]; colours RGB uint8)."""

    robots: np.ndarray          # [N,2] body centres
    heading: np.ndarray         # [N,2] heading arrows, two robot radii long
    control_points: np.ndarray  # [N,2] alpha
    virtual: np.ndarray         # [N,2] alpha_v
    formation: np.ndarray       # [N,2] the desired formation at the current virtual centre
    reference: np.ndarray       # [2] m(t)
    paths: np.ndarray           # [N,L,2] each robot's recent trail, oldest first
    graph: np.ndarray           # [E,2,2] the communication edges between control points
    security: list[np.ndarray]  # [K] each obstacle's security outline
    security_active: np.ndarray  # [K] bool: some control point inside it
    colours: np.ndarray         # [N,3] robots (lost ones grey)


def layers(dv: Derived, pose: np.ndarray, alpha_v: np.ndarray, reference: np.ndarray,
           trail: np.ndarray, live: np.ndarray | None = None) -> Layers:
    """What the formation view draws for `pose` [N,3], `alpha_v` [N,2], `reference` [2] and
    the trail of positions [N,L,2] (the live dashboard, its replay and the snapshot alike)."""
    s = dv.scenario
    alpha = dv.alpha(pose)
    heading = np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], -1) * (2.0 * s.robot_radius)
    graph = (np.stack([alpha[dv.edges[:, 0]], alpha[dv.edges[:, 1]]], axis=1)
             if len(dv.edges) else np.zeros((0, 2, 2)))
    return Layers(pose[:, :2], heading, alpha, alpha_v, alpha_v.mean(axis=0) + dv.offsets,
                  np.asarray(reference), trail, graph,
                  [security_outline(o) for o in s.obstacles],
                  dv.security_active(alpha) if s.obstacles else np.zeros(0, dtype=bool),
                  live_colours(dv.colours, live))
