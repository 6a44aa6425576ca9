"""Paper-style figures of a run (PNG, matplotlib, no display needed).

`write_figures` draws, from `trajectory.npz` and the scenario:
  trajectories.png   real and virtual agents' paths with the obstacles (Figs. 4, 10, 14, 17, 20)
  tracking_error.png the leader's tracking error x and y (Figs. 6a, 12a, 18a, 21a)
  consensus.png      consensus errors of the virtual agents in x and y (Figs. 6b-c, 12b-c)
  velocities.png     v and omega per robot (Figs. 7, 13, 18b-c)
  transition.png     h per robot (Figs. 5, 11)
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")   # files only; never needs a display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from orchestrator.recording import Derived, robot_colours  # noqa: E402
from protocol.scenario import CircleObstacle, PolygonObstacle, Scenario  # noqa: E402


def _colours(n: int) -> list[tuple[float, float, float]]:
    return [tuple(c / 255.0) for c in robot_colours(n)]


def _obstacles(ax: plt.Axes, s: Scenario) -> None:
    for o in s.obstacles:
        if isinstance(o, CircleObstacle):
            ax.add_patch(plt.Circle(o.center, max(o.radius, 0.04), color="#e63946"))
            ax.add_patch(plt.Circle(o.center, o.radius + o.sigma, fill=False, ls="--",
                                    color="#e63946"))
        elif isinstance(o, PolygonObstacle):
            ax.add_patch(plt.Polygon(np.array(o.vertices), color="#e63946", alpha=0.8))


def write_figures(s: Scenario, arrays: dict[str, np.ndarray], out_dir: str | Path) -> list[Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    dv = Derived(s)
    t, pose, alpha_v = arrays["t"], arrays["pose"], arrays["alpha_v"]
    alpha = dv.alpha(pose)
    colours = _colours(dv.n)
    written = []

    fig, axes = plt.subplots(1, 2, figsize=(12, 5.5))
    for ax, data, title in ((axes[0], alpha, "real agents (control points)"),
                            (axes[1], alpha_v, "virtual agents")):
        _obstacles(ax, s)
        ax.plot(arrays["reference"][:, 0], arrays["reference"][:, 1], "-.", color="#999999",
                lw=1, label="reference m(t)")
        for i, rid in enumerate(dv.ids):
            ax.plot(data[:, i, 0], data[:, i, 1], color=colours[i], lw=1.2, label=rid)
            ax.plot(*data[0, i], "x", color=colours[i])
            ax.plot(*data[-1, i], "o", color=colours[i], mfc="none")
        ax.set_aspect("equal")
        ax.set_title(title)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.suptitle(s.name)
    written.append(_save(fig, out / "trajectories.png"))

    tracking = alpha[:, dv.leader] - arrays["reference"]
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(t, tracking[:, 0], label="x")
    ax.plot(t, tracking[:, 1], label="y")
    ax.set_title(f"leader {s.leader}: tracking error alpha - m(t)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[m]")
    ax.legend()
    ax.grid(alpha=0.3)
    written.append(_save(fig, out / "tracking_error.png"))

    consensus = dv.consensus_error(alpha_v)
    written.append(_per_robot(out / "consensus.png", t, [consensus[..., 0], consensus[..., 1]],
                              ["consensus error x [m]", "consensus error y [m]"], dv, colours))
    written.append(_per_robot(out / "velocities.png", t,
                              [arrays["cmd"][..., 0], arrays["cmd"][..., 1]],
                              ["v [m/s]", "omega [rad/s]"], dv, colours))
    written.append(_per_robot(out / "transition.png", t, [arrays["h"]], ["h"], dv, colours))
    return written


def _per_robot(path: Path, t: np.ndarray, series: list[np.ndarray], labels: list[str],
               dv: Derived, colours: list) -> Path:
    fig, axes = plt.subplots(len(series), 1, figsize=(8, 2.8 * len(series)), sharex=True,
                             squeeze=False)
    for ax, data, label in zip(axes[:, 0], series, labels):
        for i, rid in enumerate(dv.ids):
            ax.plot(t, data[:, i], color=colours[i], lw=1, label=rid)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=min(dv.n, 5))
    axes[-1, 0].set_xlabel("t [s]")
    return _save(fig, path)


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
