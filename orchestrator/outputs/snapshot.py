"""A picture of the dashboard's formation view at one instant of a finished run, without a
display (`fleet snapshot`): drawn with matplotlib from `trajectory.npz` and the scenario.

It draws the layers the Rerun view draws (`orchestrator.outputs.scene.layers`, one source for
both), in the dashboard's colours on its dark background: obstacles and their security circles
(yellow while a control point is inside), m(t) and its whole path, each robot's whole path
(dim, as a replay shows it) and its trail over the last `TRAIL_S` seconds, the communication
graph between the control points, the desired formation at the current virtual centre, the
virtual agents, and the robots (body, heading, control point, name). A finished run has no
message timing, so every edge is green, as in its replay. Each layer is one artist with a `gid`
naming it (`robots`, `virtual`, ...), so tests read the picture back.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.figure import Figure

from orchestrator.outputs.recording_plan import LABEL_ROBOTS, TRAIL_S
from orchestrator.outputs.scene import (BACKGROUND_RGB, FORMATION_RGB, OBSTACLE_RGB,
                                        REFERENCE_RGB, SECURITY_ACTIVE_RGB, SECURITY_RGB,
                                        Derived, edge_colours, label_offset, label_rgb,
                                        layers, obstacle_outlines, path_colours,
                                        virtual_colours)
from protocol.scenario.spec import Scenario

SIZE_IN = 8.0
"""The picture's side [in] (square, like the view of a scene that is about as wide as high)."""
DPI = 110
PNG_OPTIONS = {"compress_level": 1}


def rgb(colours: np.ndarray | tuple[int, int, int]) -> np.ndarray:
    """uint8 RGB (one or [N,3]) as matplotlib's 0-1 floats."""
    return np.asarray(colours, dtype=float) / 255.0


def step_at(t: np.ndarray, at: float | None) -> int:
    """The recorded step shown at `at` seconds (the last one at or before it; None: the
    run's last step). ValueError if `at` is outside the run."""
    last = len(t) - 1
    if at is None:
        return last
    if not np.isfinite(at) or at < t[0] - 1e-9 or at > t[last] + 1e-9:
        raise ValueError(f"{at:g} s is outside the run ({t[0]:g} to {t[last]:g} s)")
    return int(min(last, max(0, np.searchsorted(t, at + 1e-9, side="right") - 1)))


def snapshot_figure(s: Scenario, arrays: dict[str, np.ndarray], k: int) -> Figure:
    """The formation view at recorded step `k`."""
    dv = Derived(s)
    pose, t = arrays["pose"], arrays["t"]
    # the last TRAIL_S seconds of rows (a run recorded every K steps has fewer of them)
    first = min(k, int(np.searchsorted(t, t[k] - TRAIL_S - 1e-9)))
    live = arrays.get("live")
    view = layers(dv, pose[k], arrays["alpha_v"][k], arrays["reference"][k],
                  pose[first:k + 1, :, :2].transpose(1, 0, 2),
                  None if live is None else live[k])
    fig = Figure(figsize=(SIZE_IN, SIZE_IN), dpi=DPI, facecolor=rgb(BACKGROUND_RGB))
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.02, 0.02, 0.96, 0.92))
    ax.set_facecolor(rgb(BACKGROUND_RGB))
    ax.set_axis_off()
    ax.set_aspect("equal", adjustable="datalim")
    _draw_static(ax, s, arrays, dv)
    lines = {"paths": (list(view.paths), rgb(view.colours), 1.2),
             "graph": (list(view.graph), rgb(edge_colours(None, None, s.dt, len(dv.edges))),
                       1.0)}
    if s.obstacles:
        active = np.where(view.security_active[:, None], SECURITY_ACTIVE_RGB, SECURITY_RGB)
        lines["security"] = (view.security, rgb(active), 1.4)
    for gid, (segments, colours, width) in lines.items():
        ax.add_collection(LineCollection(segments, colors=colours, linewidths=width, gid=gid,
                                         zorder=3))
    _discs(ax, "formation", view.formation, 0.03, rgb(FORMATION_RGB), zorder=4)
    _discs(ax, "virtual", view.virtual, 0.04, rgb(virtual_colours(dv.colours)), zorder=5)
    _discs(ax, "robots", view.robots, s.robot_radius, rgb(view.colours), zorder=6)
    heading = [np.stack([p, p + h]) for p, h in zip(view.robots, view.heading)]
    ax.add_collection(LineCollection(heading, colors=rgb(view.colours) * 0.5 + 0.5,
                                     linewidths=1.5, gid="heading", zorder=7))
    _discs(ax, "control_points", view.control_points, 0.025, rgb(view.colours) * 0.6,
           zorder=8)
    _discs(ax, "reference", view.reference[None], 0.06, rgb(REFERENCE_RGB), zorder=8)
    if dv.robot_count <= LABEL_ROBOTS:
        names = rgb(label_rgb(view.colours))
        for i, (x, y) in enumerate(view.robots + label_offset(s)):
            ax.text(x, y, dv.ids[i], color=names[i], fontsize=8, ha="center", va="bottom",
                    zorder=9, gid=f"label {dv.ids[i]}")
    ax.autoscale_view()
    fig.suptitle(f"{s.name}   t = {t[k]:.3f} s   (step {k})",
                 color=rgb(REFERENCE_RGB), fontsize=10)
    return fig


def _discs(ax: Axes, gid: str, centres: np.ndarray, radius: float | np.ndarray,
           colours: np.ndarray, zorder: int) -> None:
    """Filled discs of `radius` [m] (data units; one, or one per disc), one artist."""
    sizes = np.broadcast_to(2.0 * np.asarray(radius, dtype=float), (len(centres),))
    ax.add_collection(EllipseCollection(
        sizes, sizes,
        np.zeros(len(centres)), units="xy", offsets=centres, offset_transform=ax.transData,
        facecolors=colours, edgecolors="none", gid=gid, zorder=zorder))


def _draw_static(ax: Axes, s: Scenario, arrays: dict[str, np.ndarray], dv: Derived) -> None:
    """What does not move: obstacles, the whole reference path, the whole paths (dim)."""
    outlines, fills, radii = obstacle_outlines(s)
    if outlines:
        ax.add_collection(LineCollection(outlines, colors=rgb(OBSTACLE_RGB), linewidths=2.0,
                                         gid="obstacles", zorder=2))
        _discs(ax, "obstacle_centres", np.array(fills), np.array(radii), rgb(OBSTACLE_RGB),
               zorder=2)
    reference = arrays["reference"]
    ax.plot(reference[:, 0], reference[:, 1], color=rgb(REFERENCE_RGB), lw=1.0,
            gid="reference_path", zorder=1)
    pose = arrays["pose"]
    every = max(1, len(pose) * dv.robot_count // 300_000)      # a large fleet's paths, thinned
    ax.add_collection(LineCollection(list(pose[::every, :, :2].transpose(1, 0, 2)),
                                     colors=rgb(path_colours(dv.colours)), linewidths=0.6,
                                     gid="paths_full", zorder=1))


def write_snapshot(s: Scenario, arrays: dict[str, np.ndarray], out: str | Path,
                   at: float | None = None) -> tuple[Path, int]:
    """The picture at `at` seconds (None: the end) as a PNG at `out`, whole or not at all;
    the path and the step shown."""
    from protocol.atomic_files import atomic_write
    k = step_at(arrays["t"], at)
    fig = snapshot_figure(s, arrays, k)
    path = atomic_write(out, lambda tmp: fig.savefig(tmp, format="png", dpi=DPI,
                                                     facecolor=fig.get_facecolor(),
                                                     pil_kwargs=PNG_OPTIONS))
    return path, k
