"""Paper-style figures of a run (PNG, matplotlib, no display needed).

Each figure is built by a function returning a matplotlib `Figure` (no pyplot state, so tests
can inspect the axes), from `trajectory.npz` and the scenario:
  trajectories.png   real and virtual agents' paths with the obstacles (Figs. 4, 10, 14, 17, 20)
  tracking_error.png the leader's tracking error x and y (Figs. 6a, 12a, 18a, 21a)
  consensus.png      consensus errors of the virtual agents in x and y (Figs. 6b-c, 12b-c)
  velocities.png     v and omega per robot, as applied (Figs. 7, 13, 18b-c)
  transition.png     h per robot that avoided, and its first activations zoomed (Figs. 5, 11)
  clearance.png      each robot's clearance to the obstacles and the smallest gap between
                     robots, with the contacts marked
Time plots span the scenario's duration and shade its fault windows and the time a robot was
away (killed, frozen). Every figure puts its one legend at its right edge and the plots left of
it (`_legend_beside`), so that no label leaves the canvas at any fleet size. `write_figures`
builds and saves them one at a time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import ListedColormap, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Polygon

from engine.metrics import contact_events
from orchestrator.experiments.gaps import obstacle_gaps, robot_gaps
from orchestrator.outputs.scene import Derived, named_robots, robot_colours, security_outline
from protocol.rules.steps import step_of
from protocol.scenario.spec import CircleObstacle, PolygonObstacle, Scenario
from model.sensing import polygon_nearest

DPI = 110
OBSTACLE_COLOUR = "#e63946"
REFERENCE_COLOUR = "#777777"
FAULT_COLOUR = "#f4a261"
AWAY_COLOUR = "#8d99ae"
PNG_OPTIONS = {"compress_level": 1}
"""zlib level 1: a few % larger files than the default 6, several times faster to write."""

Arrays = dict[str, np.ndarray]

FIGURE_ROBOTS = 10
"""Past this many robots a figure names no robot per line: per-robot series become the band
over the robots (min to max) with the median and the few named robots (`named_robots`), and
the paths one collection coloured by robot index. The paper's cases (3 to 10 robots) are drawn
a line and a legend entry per robot."""
PATH_POINTS = 300_000
"""The paths of a large fleet are drawn with at most about this many points (every k-th step,
and the last)."""
MARKED_ROBOTS = 100
"""Past this many robots the start and end markers are drawn on every k-th robot only (about
this many): a thousand markers along a ring's outline would hide its paths."""
LEGEND_PAD_IN = 0.08
"""Space between the figure's right edge and its legend, and between the legend and the
plots (with their tick labels) [in]."""
BOTTOM_IN = 0.55
"""Room under the lowest plots for their tick labels and the time axis' label [in]."""


@dataclass(frozen=True)
class Span:
    """A stretch of sim time to shade on time plots."""

    start: float
    """[s]"""
    stop: float
    """[s]"""
    label: str
    colour: str


def fault_spans(s: Scenario) -> list[Span]:
    """Each network fault's window and each robot's time away, from a kill or freeze to the
    restart or thaw that ends it (to the end of the run if none does)."""
    spans = []
    for f in s.faults:
        params = ", ".join(f"{k}={v}" for k, v in f.params if k != "seed")
        spans.append(Span(f.start, min(f.stop, s.duration),
                          f"fault: {f.model}({params}) on {'/'.join(f.kinds)}", FAULT_COLOUR))
    away: dict[str, tuple[float, str]] = {}
    for e in sorted(s.process_events, key=lambda e: e.at):
        if e.action in ("kill", "freeze"):
            away[e.robot] = (e.at, "killed" if e.action == "kill" else "frozen")
        elif e.robot in away:
            start, how = away.pop(e.robot)
            spans.append(Span(start, e.at, f"{e.robot} {how}", AWAY_COLOUR))
    spans += [Span(start, s.duration, f"{robot} {how}", AWAY_COLOUR)
              for robot, (start, how) in away.items()]
    return spans


def _colours(n: int) -> list[tuple[float, ...]]:
    return [tuple(float(c) / 255.0 for c in rgb) for rgb in robot_colours(n)]


ENVELOPE_BUCKETS = 1200
"""A time series longer than twice this is drawn as its min-max envelope over this many
buckets: the same picture (every peak and jump is kept) with far fewer points to draw."""


def envelope(t: np.ndarray, y: np.ndarray, buckets: int = ENVELOPE_BUCKETS
             ) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) reduced to the minimum and the maximum of each of `buckets` equal slices, in time
    order, plus the last point; short series are returned as they are."""
    n = len(t)
    if n <= 2 * buckets:
        return t, y
    size = n // buckets
    cut = size * buckets
    ts, ys = t[:cut].reshape(buckets, size), y[:cut].reshape(buckets, size)
    rows = np.arange(buckets)
    low, high = np.argmin(ys, axis=1), np.argmax(ys, axis=1)
    first, second = np.minimum(low, high), np.maximum(low, high)
    out_t = np.stack([ts[rows, first], ts[rows, second]], axis=1).ravel()
    out_y = np.stack([ys[rows, first], ys[rows, second]], axis=1).ravel()
    return np.append(out_t, t[cut:]), np.append(out_y, y[cut:])


def _new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _legend_beside(fig: Figure, handles: list, labels: list[str], ncol: int = 1) -> None:
    """One legend at the figure's right edge, centred on its height, and every plot moved left
    of it: the legend, the plots and their tick labels (a twin axis' label too) never meet and
    none leaves the canvas, however long a label is. Called once the rest is laid out."""
    width = fig.get_figwidth()
    legend = fig.legend(handles, labels, loc="center right", fontsize=8, ncol=ncol,
                        bbox_to_anchor=(1.0 - LEGEND_PAD_IN / width, 0.5))
    renderer = fig.canvas.get_renderer()
    plots = [ax for ax in fig.axes if ax.get_subplotspec() is not None]
    overhang = max((ax.get_tightbbox(renderer).x1 - ax.get_window_extent(renderer).x1
                    for ax in plots), default=0.0)
    left = legend.get_window_extent(renderer).x0
    fig.subplots_adjust(right=(left - overhang) / (fig.dpi * width) - LEGEND_PAD_IN / width)


def _time_axis(ax: Axes, s: Scenario, label: bool = True) -> None:
    """The whole run, 0 to the scenario's duration, whatever was drawn (or nothing)."""
    ax.set_xlim(0.0, s.duration)
    if label:
        ax.set_xlabel("t [s]")


def _shade(ax: Axes, spans: list[Span]) -> None:
    for span in spans:
        ax.axvspan(span.start, span.stop, color=span.colour, alpha=0.18, lw=0, label=span.label)


def _span_handles(spans: list[Span]) -> tuple[list, list[str]]:
    """One legend entry per distinct span label."""
    labels = list(dict.fromkeys(span.label for span in spans))
    colour = {span.label: span.colour for span in spans}
    return [Patch(color=colour[k], alpha=0.35) for k in labels], labels


def _obstacles(ax: Axes, s: Scenario) -> None:
    for o in s.obstacles:
        if isinstance(o, CircleObstacle) and o.radius > 0:
            ax.add_patch(Circle(o.center, o.radius, color=OBSTACLE_COLOUR))
            ax.add_patch(Circle(o.center, o.radius + o.sigma, fill=False, ls="--",
                                color=OBSTACLE_COLOUR))
        elif isinstance(o, CircleObstacle):       # a point (a thin column): a dot, not a disc
            ax.plot(*o.center, ".", color=OBSTACLE_COLOUR, ms=4)
            ax.add_patch(Circle(o.center, o.sigma, fill=False, ls="--", color=OBSTACLE_COLOUR))
        elif isinstance(o, PolygonObstacle):
            ax.add_patch(Polygon(np.array(o.vertices), color=OBSTACLE_COLOUR, alpha=0.8))
            ax.add_patch(Polygon(security_outline(o), fill=False, ls="--",
                                 color=OBSTACLE_COLOUR))


def trajectories_figure(s: Scenario, arrays: Arrays) -> Figure:
    """Both panels share one legend on the right: robots, reference, start and end markers,
    obstacles and their security distance."""
    dv = Derived(s)
    pose, alpha_v, reference = arrays["pose"], arrays["alpha_v"], arrays["reference"]
    alpha = dv.alpha(pose)
    colours = _colours(dv.robot_count)
    many = dv.robot_count > FIGURE_ROBOTS
    fig = _new_figure(13.0, 5.6)
    axes = fig.subplots(1, 2)
    paths = None
    for ax, data, title, width in (
            (axes[0], alpha, r"real agents (control points $\alpha$)", 1.2),
            # the virtual agents meet: thinner and see-through, so the last does not hide
            # the others
            (axes[1], alpha_v, r"virtual agents $\alpha^v = \alpha - z$", 0.8)):
        _obstacles(ax, s)
        ax.plot(reference[:, 0], reference[:, 1], "-.", color=REFERENCE_COLOUR, lw=1,
                label="reference $m(t)$", zorder=3)
        if many:
            paths = _path_collection(data, width, colours)
            ax.add_collection(paths)
            ax.autoscale_view()
        else:
            for i, rid in enumerate(dv.ids):
                ax.plot(data[:, i, 0], data[:, i, 1], color=colours[i], lw=width,
                        alpha=1.0 if width > 1 else 0.75, label=rid)
        if len(data):                    # an interrupted run may have no row
            _start_and_end(ax, data, arrays["t"])
            _process_marks(ax, s, data)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    if s.obstacles:
        handles += [Patch(color=OBSTACLE_COLOUR),
                    Line2D([], [], ls="--", color=OBSTACLE_COLOUR)]
        labels += ["obstacle", "security distance sigma"]
    fig.suptitle(f"{s.name}: paths (both panels: same colours and markers)", fontsize=11)
    fig.subplots_adjust(left=0.06, bottom=0.1, top=0.88, wspace=0.22)
    _legend_beside(fig, handles, labels, max(1, math.ceil(len(labels) / 24)))
    if many and paths is not None:
        bar = fig.colorbar(paths, ax=list(axes), location="bottom", shrink=0.5, aspect=50,
                           pad=0.12)
        bar.set_label(f"robot index (1 to {dv.robot_count}; {dv.ids[0]} ... {dv.ids[-1]})", fontsize=8)
    return fig


def _path_collection(data: np.ndarray, width: float, colours: list) -> LineCollection:
    """Every robot's path as one collection, coloured by robot index (robot i in its colour of
    `robot_colours`, so the colour bar names the index), each path thinned to every k-th step
    (and the last) so that the whole is about `PATH_POINTS` points."""
    steps, n = data.shape[:2]
    every = max(1, math.ceil(steps * n / PATH_POINTS))
    kept = np.unique(np.append(np.arange(0, steps, every), steps - 1)) if steps else []
    lines = LineCollection(list(data[kept].transpose(1, 0, 2)), cmap=ListedColormap(colours),
                           norm=Normalize(0.5, n + 0.5), linewidths=min(width, 0.6), alpha=0.8)
    lines.set_array(np.arange(1, n + 1))
    return lines


def marker_size(n: int) -> float:
    """Start and end markers [pt]: 6 for the paper's fleets, smaller as the fleet grows (as
    1 / sqrt(n), to 1.5 at 160 robots and beyond)."""
    return max(1.5, 6.0 * math.sqrt(FIGURE_ROBOTS / max(n, FIGURE_ROBOTS)))


def _start_and_end(ax: Axes, data: np.ndarray, t: np.ndarray) -> None:
    """Where the robots started and ended; past `MARKED_ROBOTS`, every k-th robot's only,
    smaller and see-through (the legend says how many)."""
    n = data.shape[1]
    every = max(1, math.ceil(n / MARKED_ROBOTS))
    marked = slice(None, None, every)
    which = f"; {len(range(n)[marked])} of {n} robots" if every > 1 else ""
    size, see = marker_size(n), (1.0 if n <= FIGURE_ROBOTS else 0.6)
    ax.plot(data[0, marked, 0], data[0, marked, 1], "kx", ms=size, ls="none", alpha=see,
            label=f"start (t = 0{which})")
    ax.plot(data[-1, marked, 0], data[-1, marked, 1], "ko", ms=size, mfc="none", ls="none",
            alpha=see, label=f"end (t = {t[-1]:g} s{which})")


PROCESS_MARKS = {"kill": ("X", "killed"), "freeze": ("s", "frozen"),
                 "restart": ("^", "restarted"), "thaw": ("v", "thawed")}
"""How a process event is marked on the paths: marker, legend label."""


def _process_marks(ax: Axes, s: Scenario, data: np.ndarray) -> None:
    """Where each robot was when a process event hit it (the first row at or after the
    event's time)."""
    for action, (marker, label) in PROCESS_MARKS.items():
        points = [data[min(step_of(e.at, s.dt), len(data) - 1), s.index_of(e.robot)]
                  for e in s.process_events if e.action == action]
        if points:
            xy = np.array(points)
            ax.plot(xy[:, 0], xy[:, 1], marker, color="k", ms=7, mfc="none", ls="none",
                    label=label, zorder=4)


def tracking_figure(s: Scenario, arrays: Arrays) -> Figure:
    dv = Derived(s)
    t = arrays["t"]
    tracking = dv.alpha(arrays["pose"])[:, dv.leader] - arrays["reference"]
    spans = fault_spans(s)
    fig = _new_figure(10.0, 3.6)
    ax = fig.subplots()
    _shade(ax, spans)
    ax.plot(*envelope(t, tracking[:, 0]), label="x")
    ax.plot(*envelope(t, tracking[:, 1]), label="y")
    ax.set_title(f"{s.name}: leader {s.leader}'s tracking error $\\alpha - m(t)$", fontsize=10)
    _time_axis(ax, s)
    ax.set_ylabel("tracking error [m]")
    ax.grid(alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    extra, extra_labels = _span_handles(spans)
    lines = [(h, lab) for h, lab in zip(handles, labels) if lab in ("x", "y")]
    fig.subplots_adjust(left=0.09, bottom=BOTTOM_IN / fig.get_figheight(), top=0.88)
    _legend_beside(fig, [h for h, _ in lines] + extra, [lab for _, lab in lines] + extra_labels)
    return fig


def named_in(s: Scenario, arrays: Arrays) -> dict[int, str]:
    """The robots a large fleet's figures name, with why: see `named_robots`."""
    dv = Derived(s)
    return named_robots(dv, dv.consensus_error(arrays["alpha_v"]), arrays["clearance"])


def band(t: np.ndarray, data: np.ndarray, buckets: int = ENVELOPE_BUCKETS
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t, min, median, max) over the robots of `data` [T, N] at each step; a series longer
    than twice `buckets` is reduced to `buckets` slices (the min of the minima and the max of
    the maxima of each, so no peak is lost; the median at each slice's start)."""
    low, mid, high = data.min(axis=1), np.median(data, axis=1), data.max(axis=1)
    if len(t) <= 2 * buckets:
        return t, low, mid, high
    size = len(t) // buckets
    cut = size * buckets
    return (t[:cut:size], low[:cut].reshape(buckets, size).min(axis=1), mid[:cut:size],
            high[:cut].reshape(buckets, size).max(axis=1))


def _draw_band(ax: Axes, t: np.ndarray, data: np.ndarray, named: dict[int, str],
               ids: tuple, colours: list) -> None:
    bt, low, mid, high = band(t, data)
    ax.fill_between(bt, low, high, color="0.75", alpha=0.6, lw=0,
                    label=f"min to max over {data.shape[1]} robots")
    ax.plot(bt, mid, color="0.35", lw=1, label="median")
    for i, role in named.items():
        ax.plot(*envelope(t, data[:, i]), color=colours[i], lw=1, label=f"{ids[i]} ({role})")


def _per_robot(s: Scenario, t: np.ndarray, panels: list[tuple[np.ndarray, str]], title: str,
               decorate: Callable[[int, Axes], list[tuple[object, str]]] | None = None,
               named: dict[int, str] | None = None) -> Figure:
    """One panel per series, a line per robot (past `FIGURE_ROBOTS`, the band over the robots,
    its median and the `named` robots); one legend on the right for every panel: the robots,
    the fault windows, and what `decorate(panel, ax)` drew."""
    dv = Derived(s)
    colours = _colours(dv.robot_count)
    spans = fault_spans(s)
    many = dv.robot_count > FIGURE_ROBOTS
    fig = _new_figure(10.0, 0.6 + 2.6 * len(panels))
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    extra: dict[str, object] = {}
    for panel, (ax, (data, label)) in enumerate(zip(axes, panels)):
        _shade(ax, spans)
        if many:
            _draw_band(ax, t, data, named or {}, dv.ids, colours)
        else:
            for i, rid in enumerate(dv.ids):
                ax.plot(*envelope(t, data[:, i]), color=colours[i], lw=1, label=rid)
        for handle, name in (decorate(panel, ax) if decorate else []):
            extra.setdefault(name, handle)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    _time_axis(axes[-1], s)
    fig.suptitle(f"{s.name}: {title}", fontsize=10)
    handles, labels = axes[0].get_legend_handles_labels()
    robot_labels = ({f"{dv.ids[i]} ({role})" for i, role in (named or {}).items()}
                    | {"median", f"min to max over {dv.robot_count} robots"}) if many else set(dv.ids)
    robots = [(h, lab) for h, lab in zip(handles, labels) if lab in robot_labels]
    span_handles, span_labels = _span_handles(spans)
    height = fig.get_figheight()
    fig.subplots_adjust(left=0.1, bottom=BOTTOM_IN / height, top=1.0 - 0.45 / height,
                        hspace=0.12)
    _legend_beside(fig, [h for h, _ in robots] + span_handles + list(extra.values()),
                   [lab for _, lab in robots] + span_labels + list(extra),
                   max(1, math.ceil((len(robots) + len(spans) + len(extra)) / 22)))
    return fig


def consensus_figure(s: Scenario, arrays: Arrays) -> Figure:
    consensus = Derived(s).consensus_error(arrays["alpha_v"])
    return _per_robot(s, arrays["t"], [(consensus[..., 0], "consensus error x [m]"),
                                       (consensus[..., 1], "consensus error y [m]")],
                      r"consensus errors of the virtual agents, "
                      r"$\sum_j a_{ij}(\alpha^v_j - \alpha^v_i)$", named=named_in(s, arrays))


def velocities_figure(s: Scenario, arrays: Arrays) -> Figure:
    """The applied commands (what the robots did); where the world changed a command (limits,
    faults on commands, a lost robot) the commanded one is drawn dotted, and the limits are
    dashed lines. Run folders from before `cmd_applied` show the commands."""
    cmd = arrays["cmd"]
    applied = arrays.get("cmd_applied", cmd)
    differs = bool(np.any(applied != cmd))
    limits = (s.limits.v_max, s.limits.omega_max)
    colours = _colours(len(s.robots))
    named = named_in(s, arrays)
    drawn_robots = named if len(s.robots) > FIGURE_ROBOTS else range(len(s.robots))

    def decorate(panel: int, ax: Axes) -> list[tuple[object, str]]:
        drawn: list[tuple[object, str]] = []
        if differs:
            for i in drawn_robots:
                if np.any(applied[:, i, panel] != cmd[:, i, panel]):
                    ax.plot(*envelope(arrays["t"], cmd[:, i, panel]), ":", color=colours[i],
                            lw=0.8)
            drawn.append((Line2D([], [], ls=":", color="k", lw=0.8),
                          "commanded"))
        if limits[panel] is not None:
            for sign in (1.0, -1.0):
                ax.axhline(sign * limits[panel], ls="--", color="k", lw=0.8)
            drawn.append((Line2D([], [], ls="--", color="k", lw=0.8),
                          "actuator limit"))
        return drawn

    title = "velocities applied" if "cmd_applied" in arrays else "velocities commanded"
    fig = _per_robot(s, arrays["t"], [(applied[..., 0], "$v$ [m/s]"),
                                      (applied[..., 1], r"$\omega$ [rad/s]")], title, decorate,
                     named)
    _fit_after_start(fig, s, arrays["t"], applied)
    return fig


START_UP_S = 2.0
"""The first seconds of a run, in which robots far from their formation turn and speed up
hardest: past them the avoidance is what the velocities show."""


def _fit_after_start(fig: Figure, s: Scenario, t: np.ndarray, values: np.ndarray) -> None:
    """Each panel's y range fitted to what comes after the start-up, when the start-up's peak
    would squash it (over twice as large); the title says what was cut and how high it went."""
    after = t >= min(START_UP_S, 0.05 * s.duration)
    if after.sum() < 2 or after.all():
        return
    cut = []
    for panel, ax in enumerate(fig.axes):
        rest = values[after, :, panel]
        peak = float(np.abs(values[~after, :, panel]).max(initial=0.0))
        span = float(np.abs(rest).max(initial=0.0))
        if span > 0 and peak > 2.0 * span:
            ax.set_ylim(-1.15 * span, 1.15 * span)
            cut.append(f"{peak:.2g}")
    if cut:
        first = float(t[after][0])
        fig.suptitle(f"{fig.get_suptitle()} (y fitted after the first {first:g} s; the "
                     f"start-up reaches |{'|, |'.join(cut)}|)", fontsize=10)


ZOOMS = 4
"""Activations of the avoidance task drawn zoomed in, below the whole run."""


def activations(t: np.ndarray, h: np.ndarray, most: int = ZOOMS) -> list[tuple[int, float]]:
    """The first `most` times a robot's h rises from 0, as (robot, time), earliest first."""
    found = []
    for i in range(h.shape[1]):
        rising = np.flatnonzero((h[1:, i] > 0.0) & (h[:-1, i] == 0.0)) + 1
        if h.shape[0] and h[0, i] > 0.0:
            rising = np.concatenate([[0], rising])
        found += [(i, float(t[k])) for k in rising]
    return sorted(found, key=lambda a: a[1])[:most]


def pulse_end(t: np.ndarray, h: np.ndarray, start: float) -> float:
    """When the pulse of h [T] that rises at `start` is back at 0 (the run's last row if it
    never is) [s]."""
    later = np.flatnonzero((t > start) & (h == 0.0))
    return float(t[later[0]]) if len(later) else float(t[-1])


def transition_figure(s: Scenario, arrays: Arrays) -> Figure:
    """h(t) over the whole run for the robots that ever avoided, and below it the first
    activations zoomed in, where the smooth ramp (the paper's point) can be seen: each panel
    from just before h leaves 0 to just after it is back at 0 (or the run's end), the whole
    pulse, up and down."""
    t, h = arrays["t"], arrays["h"]
    dv = Derived(s)
    colours = _colours(dv.robot_count)
    zooms = activations(t, h)
    fig = _new_figure(10.0, 6.2 if zooms else 3.4)
    grid = fig.add_gridspec(2 if zooms else 1, max(1, len(zooms)), height_ratios=(
        [1.3, 1.0] if zooms else [1.0]))
    whole = fig.add_subplot(grid[0, :])
    _shade(whole, fault_spans(s))
    active = [i for i in range(dv.robot_count) if np.any(h[:, i] > 0.0)]
    counted = None
    if len(active) > FIGURE_ROBOTS:       # a line per robot would be a wall: how many, how far
        whole.plot(*envelope(t, h.max(axis=1)), color="0.3", lw=1,
                   label=f"largest $h$ over the {dv.robot_count} robots")
        counted = whole.twinx()
        counted.plot(*envelope(t, (h > 0.0).sum(axis=1).astype(float)), color="tab:orange",
                     lw=0.8, label="robots avoiding ($h > 0$)")
        counted.set_ylabel("robots avoiding [count]", fontsize=8)
        counted.set_ylim(bottom=0)
    else:
        for i in active:
            whole.plot(*envelope(t, h[:, i]), color=colours[i], lw=1, label=dv.ids[i])
    if not active:
        whole.text(0.5, 0.5, "no robot avoided ($h = 0$ throughout)", ha="center",
                   va="center", transform=whole.transAxes, color="0.4")
    whole.set_ylim(-0.05, 1.05)
    _time_axis(whole, s)
    whole.set_ylabel("$h$ [-]")
    whole.grid(alpha=0.3)
    for n, (i, start) in enumerate(zooms):
        _zoom(fig.add_subplot(grid[1, n]), t, h[:, i], start, s.transition_time, colours[i],
              f"{dv.ids[i]} at {start:.2f} s")
    handles, labels = whole.get_legend_handles_labels()
    if counted is not None:
        more, more_labels = counted.get_legend_handles_labels()
        handles, labels = handles + more, labels + more_labels
    never = [rid for i, rid in enumerate(dv.ids) if i not in active]
    if never:
        handles.append(Line2D([], [], ls="none"))
        labels.append(f"never avoided: {len(never)} of {dv.robot_count} robots" if dv.robot_count > FIGURE_ROBOTS
                      else "never avoided: " + ", ".join(never[:6])
                      + (" ..." if len(never) > 6 else ""))
    fig.suptitle(f"{s.name}: transition $h$ (0: formation only, 1: obstacle avoidance)"
                 + (f"; below: the first activations, {s.transition_time:g} s ramps"
                    if zooms else ""), fontsize=10)
    height = fig.get_figheight()
    fig.subplots_adjust(left=0.08, bottom=BOTTOM_IN / height, top=1.0 - 0.45 / height,
                        hspace=0.45, wspace=0.35)
    _legend_beside(fig, handles, labels)
    return fig


def _zoom(ax: Axes, t: np.ndarray, h: np.ndarray, start: float, ramp: float, colour: object,
          title: str) -> None:
    """One activation of h [T]: from 0.3 ramps before it rises to 0.3 ramps after it is back
    at 0 (at least one ramp long)."""
    end = max(pulse_end(t, h, start), start + ramp)
    window = (t >= start - 0.3 * ramp) & (t <= end + 0.3 * ramp)
    ax.plot(t[window], h[window], color=colour, lw=1.4)
    ax.set_xlim(max(float(t[0]), start - 0.3 * ramp), min(float(t[-1]), end + 0.3 * ramp))
    ax.set_title(title, fontsize=8)
    ax.set_xlabel("t [s]", fontsize=8)
    ax.set_ylabel("$h$ [-]", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.set_ylim(-0.05, 1.05)
    ax.grid(alpha=0.3)


CLEARANCE_POSITIONS = 500_000
"""The smallest gap between robots is measured at every row while rows x robots stays under
this, else at evenly spread rows plus every row with a contact between robots (a k-d tree a
row, about 1 ms per thousand robots: half a second at most; the title says when rows were
skipped)."""


def obstacle_clearance(s: Scenario, alpha: np.ndarray) -> np.ndarray:
    """[T,N] each control point's distance to the most urgent static obstacle minus that
    obstacle's sigma [m] (the least distance - sigma, as the robot senses it: a circle's surface,
    a polygon's boundary, negative inside); inf without obstacles. The trajectory's `clearance`
    is the same measure over the obstacles and the other robots together."""
    out = np.full(alpha.shape[:2], np.inf)
    rows = max(1, CLEARANCE_POSITIONS // max(1, alpha.shape[1]))    # memory O(this), not T N V
    for first in range(0, alpha.shape[0], rows):
        part = alpha[first:first + rows]
        for o in s.obstacles:
            if isinstance(o, CircleObstacle):
                d = np.hypot(part[..., 0] - o.center[0], part[..., 1] - o.center[1]) - o.radius
            else:
                _, dist, inside = polygon_nearest(part, np.array(o.vertices, dtype=float))
                d = np.where(inside, -dist, dist)
            np.minimum(out[first:first + rows], d - o.sigma, out=out[first:first + rows])
    return out


def gap_rows(s: Scenario, pose: np.ndarray, positions: int = CLEARANCE_POSITIONS
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, gap [m], touching): the smallest gap between two robot bodies (centre distance
    minus two radii, `orchestrator.experiments.gaps.robot_gaps`) at every row, or past
    `positions` robot positions at evenly spread rows, the last and every row at which two
    bodies begin to touch (found by `engine.metrics.contact_events`, compiled: a large fleet
    only); `touching`, those of `rows` at which the smallest gap goes below 0."""
    steps, n = pose.shape[:2]
    every = max(1, math.ceil(steps * n / positions))
    rows = np.arange(steps)
    if every > 1:
        events = contact_events(s, pose)
        rows = np.unique(np.concatenate([rows[::every], [steps - 1],
                                         events[events[:, 2] < n, 0]]).astype(np.int64))
    gap, _, _ = robot_gaps(np.asarray(pose[rows, :, :2], dtype=float), float(s.robot_radius))
    return rows, gap, rows[onsets(gap < 0.0)]


def touching_obstacles(s: Scenario, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows, robots) at which a robot's body begins to touch a static obstacle (its gap to
    one goes below 0: `orchestrator.experiments.gaps.obstacle_gaps`)."""
    touching = np.zeros(pose.shape[:2], dtype=bool)
    for _, gap in obstacle_gaps(s, np.asarray(pose[..., :2], dtype=float)):
        touching |= gap < 0.0
    return np.nonzero(onsets(touching))


def onsets(flags: np.ndarray) -> np.ndarray:
    """flags [T,...] -> where each becomes true (true at row 0 counts)."""
    before = np.zeros_like(flags)
    before[1:] = flags[:-1]
    return flags & ~before


def clearance_figure(s: Scenario, arrays: Arrays) -> Figure:
    """Above (with obstacles): each robot's clearance to the static obstacles
    (`obstacle_clearance`), a line per robot or past `FIGURE_ROBOTS` the band, with the moments
    a robot enters a security distance (clearance goes below 0) and the contacts of a body with
    an obstacle marked; below: the smallest gap between two robot bodies at each row
    (`gap_rows`), with the rows at which two bodies begin to touch marked. Contacts are those of
    the recorded rows (`fleet sim --record-every` keeps some steps only).
    0 drawn on both: below it is inside a security distance (above), bodies overlapping
    (below)."""
    t, pose = arrays["t"], np.asarray(arrays["pose"], dtype=float)
    dv = Derived(s)
    n = dv.robot_count
    spans = fault_spans(s)
    fig = _new_figure(10.0, 0.6 + 2.6 * (2 if s.obstacles else 1))
    axes = list(fig.subplots(2 if s.obstacles else 1, 1, sharex=True, squeeze=False)[:, 0])
    drawn: dict[str, object] = {}
    if s.obstacles:
        ax = axes[0]
        clear = obstacle_clearance(s, dv.alpha(pose))
        if n > FIGURE_ROBOTS:
            _draw_band(ax, t, clear, named_in(s, arrays), dv.ids, _colours(n))
        else:
            for i, rid in enumerate(dv.ids):
                ax.plot(*envelope(t, clear[:, i]), color=_colours(n)[i], lw=1, label=rid)
        k, i = np.nonzero(onsets(clear < 0.0))
        _mark(ax, t[k], clear[k, i], "v", OBSTACLE_COLOUR,
              "enters a security distance (clearance < 0)", drawn)
        k, i = touching_obstacles(s, pose)
        _mark(ax, t[k], clear[k, i], "X", "k", "contact (bodies touch)", drawn)
        ax.set_ylabel("to obstacles:\ndistance - $\\sigma$ [m]")
    rows, gap, touching = gap_rows(s, pose)
    ax = axes[-1]
    ax.plot(*envelope(t[rows], gap), color="0.2", lw=1, label="smallest gap between robots")
    _mark(ax, t[touching], gap[np.isin(rows, touching)], "X", "k", "contact (bodies touch)",
          drawn)
    ax.set_ylabel("between robots:\ncentres - 2 radii [m]")
    if n < 2:
        ax.text(0.5, 0.5, "one robot: no gap", ha="center", va="center",
                transform=ax.transAxes, color="0.4")
    zeros = ([("0: at the security distance $\\sigma$", "--")] if s.obstacles else []) + [
        ("0: bodies touch", ":")]
    for ax, (label, style) in zip(axes, zeros):
        _shade(ax, spans)
        ax.axhline(0.0, color="k", lw=0.8, ls=style, label=label)
        ax.grid(alpha=0.3)
    _time_axis(axes[-1], s)
    skipped = f" (gaps at {len(rows)} of {len(t)} rows)" if len(rows) < len(t) else ""
    what = "clearance to the obstacles and gaps" if s.obstacles else "no obstacles; gaps"
    fig.suptitle(f"{s.name}: {what} between robots{skipped}", fontsize=10)
    return _clearance_legend(fig, axes, spans, drawn)


def _mark(ax: Axes, t: np.ndarray, y: np.ndarray, marker: str, colour: str, label: str,
          drawn: dict[str, object]) -> None:
    """Points (t, y), if any, under `label` in `drawn` (one legend entry per label)."""
    if len(t):
        (drawn[label],) = ax.plot(t, y, marker, color=colour, ms=6, mfc="none", ls="none",
                                  label=label, zorder=4)


def _clearance_legend(fig: Figure, axes: list[Axes], spans: list[Span],
                      drawn: dict[str, object]) -> Figure:
    """The series of both panels once each, then the marks (`drawn`), then the fault windows."""
    handles, labels = [], []
    shaded = {span.label for span in spans}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            if label not in labels and label not in drawn and label not in shaded:
                handles.append(handle)
                labels.append(label)
    span_handles, span_labels = _span_handles(spans)
    height = fig.get_figheight()
    fig.subplots_adjust(left=0.11, bottom=BOTTOM_IN / height, top=1.0 - 0.45 / height,
                        hspace=0.12)
    _legend_beside(fig, handles + list(drawn.values()) + span_handles,
                   labels + list(drawn) + span_labels,
                   max(1, math.ceil((len(labels) + len(drawn) + len(spans)) / 22)))
    return fig


FIGURES: dict[str, Callable[[Scenario, Arrays], Figure]] = {
    "trajectories": trajectories_figure,
    "tracking_error": tracking_figure,
    "consensus": consensus_figure,
    "velocities": velocities_figure,
    "transition": transition_figure,
    "clearance": clearance_figure,
}


def render_figures(s: Scenario, arrays: Arrays) -> dict[str, bytes]:
    """Every figure of `FIGURES` as PNG bytes, by name (nothing is written)."""
    import io
    rendered = {}
    for name, build in FIGURES.items():
        buffer = io.BytesIO()
        build(s, arrays).savefig(buffer, format="png", dpi=DPI, pil_kwargs=PNG_OPTIONS)
        rendered[name] = buffer.getvalue()
    return rendered


FORMATS = ("png", "pdf", "svg")
"""What `fleet report --format` writes: PNG, or vectors for a paper (PDF, SVG)."""


def write_figures(s: Scenario, arrays: Arrays, out_dir: str | Path, fmt: str = "png",
                  dpi: int = DPI) -> list[Path]:
    """Every figure of `FIGURES` as `<name>.<fmt>` in out_dir; returns the paths."""
    if fmt not in FORMATS:
        raise ValueError(f"format {fmt!r} is not one of {', '.join(FORMATS)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, build in FIGURES.items():
        path = out / f"{name}.{fmt}"
        options = {"pil_kwargs": PNG_OPTIONS} if fmt == "png" else {}
        build(s, arrays).savefig(path, format=fmt, dpi=dpi, **options)
        written.append(path)
    return written
