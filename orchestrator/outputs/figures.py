"""Paper-style figures of a run (PNG, matplotlib, no display needed).

Each figure is built by a function returning a matplotlib `Figure` (no pyplot state, so tests
can inspect the axes), from `trajectory.npz` and the scenario:
  trajectories.png   real and virtual agents' paths with the obstacles (Figs. 4, 10, 14, 17, 20)
  tracking_error.png the leader's tracking error x and y (Figs. 6a, 12a, 18a, 21a)
  consensus.png      consensus errors of the virtual agents in x and y (Figs. 6b-c, 12b-c)
  velocities.png     v and omega per robot, as applied (Figs. 7, 13, 18b-c)
  transition.png     h per robot that avoided, and its first activations zoomed (Figs. 5, 11)
Time plots shade the scenario's fault windows and the time a robot was away (killed, frozen).
`write_figures` builds and saves them one at a time.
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
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Polygon

from orchestrator.outputs.scene import Derived, named_robots, robot_colours, security_outline
from protocol.rules.steps import step_of
from protocol.scenario.spec import CircleObstacle, PolygonObstacle, Scenario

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
    colours = _colours(dv.n)
    many = dv.n > FIGURE_ROBOTS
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
            paths = _path_collection(data, width)
            ax.add_collection(paths)
            ax.autoscale_view()
        else:
            for i, rid in enumerate(dv.ids):
                ax.plot(data[:, i, 0], data[:, i, 1], color=colours[i], lw=width,
                        alpha=1.0 if width > 1 else 0.75, label=rid)
        if len(data):                    # an interrupted run may have no row
            # a large fleet's thousand markers would hide its paths: small and see-through
            size, see = (1.5, 0.35) if many else (6, 1.0)
            ax.plot(data[0, :, 0], data[0, :, 1], "kx", ms=size, ls="none", alpha=see,
                    label="start (t = 0)")
            ax.plot(data[-1, :, 0], data[-1, :, 1], "ko", ms=size, mfc="none", ls="none",
                    alpha=see, label=f"end (t = {arrays['t'][-1]:g} s)")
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
    fig.legend(handles, labels, loc="center right", fontsize=8,
               ncol=max(1, math.ceil(len(labels) / 24)))
    fig.suptitle(f"{s.name}: paths (both panels: same colours and markers)", fontsize=11)
    fig.subplots_adjust(left=0.05, right=0.86, bottom=0.1, top=0.88, wspace=0.18)
    if many and paths is not None:
        bar = fig.colorbar(paths, ax=list(axes), location="bottom", shrink=0.5, aspect=50,
                           pad=0.12)
        bar.set_label(f"robot index (1 to {dv.n}; {dv.ids[0]} ... {dv.ids[-1]})", fontsize=8)
    return fig


def _path_collection(data: np.ndarray, width: float) -> LineCollection:
    """Every robot's path as one collection, coloured by robot index, each path thinned to
    every k-th step (and the last) so that the whole is about `PATH_POINTS` points."""
    steps, n = data.shape[:2]
    every = max(1, math.ceil(steps * n / PATH_POINTS))
    kept = np.unique(np.append(np.arange(0, steps, every), steps - 1)) if steps else []
    lines = LineCollection(list(data[kept].transpose(1, 0, 2)), cmap="viridis",
                           linewidths=min(width, 0.6), alpha=0.8)
    lines.set_array(np.arange(1, n + 1))
    return lines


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
    ax.set_xlabel("t [s]")
    ax.set_ylabel("tracking error [m]")
    ax.grid(alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    extra, extra_labels = _span_handles(spans)
    lines = [(h, lab) for h, lab in zip(handles, labels) if lab in ("x", "y")]
    fig.legend([h for h, _ in lines] + extra, [lab for _, lab in lines] + extra_labels,
               loc="center left", bbox_to_anchor=(0.79, 0.5), fontsize=8)
    fig.subplots_adjust(left=0.09, right=0.78, bottom=0.15, top=0.88)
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
    colours = _colours(dv.n)
    spans = fault_spans(s)
    many = dv.n > FIGURE_ROBOTS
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
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"{s.name}: {title}", fontsize=10)
    handles, labels = axes[0].get_legend_handles_labels()
    robot_labels = ({f"{dv.ids[i]} ({role})" for i, role in (named or {}).items()}
                    | {"median", f"min to max over {dv.n} robots"}) if many else set(dv.ids)
    robots = [(h, lab) for h, lab in zip(handles, labels) if lab in robot_labels]
    span_handles, span_labels = _span_handles(spans)
    fig.legend([h for h, _ in robots] + span_handles + list(extra.values()),
               [lab for _, lab in robots] + span_labels + list(extra),
               loc="center left", bbox_to_anchor=(0.79, 0.5), fontsize=8,
               ncol=max(1, math.ceil((len(robots) + len(spans) + len(extra)) / 22)))
    height = fig.get_figheight()
    fig.subplots_adjust(left=0.1, right=0.78, bottom=0.5 / height + 0.02,
                        top=1.0 - 0.45 / height, hspace=0.12)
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


def transition_figure(s: Scenario, arrays: Arrays) -> Figure:
    """h(t) over the whole run for the robots that ever avoided, and below it the first
    activations zoomed in, where the smooth ramp (the paper's point) can be seen."""
    t, h = arrays["t"], arrays["h"]
    dv = Derived(s)
    colours = _colours(dv.n)
    zooms = activations(t, h)
    fig = _new_figure(10.0, 6.2 if zooms else 3.4)
    grid = fig.add_gridspec(2 if zooms else 1, max(1, len(zooms)), height_ratios=(
        [1.3, 1.0] if zooms else [1.0]))
    whole = fig.add_subplot(grid[0, :])
    _shade(whole, fault_spans(s))
    active = [i for i in range(dv.n) if np.any(h[:, i] > 0.0)]
    counted = None
    if len(active) > FIGURE_ROBOTS:       # a line per robot would be a wall: how many, how far
        whole.plot(*envelope(t, h.max(axis=1)), color="0.3", lw=1,
                   label=f"largest $h$ over the {dv.n} robots")
        counted = whole.twinx()
        counted.plot(*envelope(t, (h > 0.0).sum(axis=1).astype(float)), color="tab:orange",
                     lw=0.8, label="robots avoiding ($h > 0$)")
        counted.set_ylabel("robots avoiding [count]", fontsize=8)
        counted.set_ylim(bottom=0)
    else:
        for i in active:
            whole.plot(*envelope(t, h[:, i]), color=colours[i], lw=1, label=dv.ids[i])
    whole.set_ylim(-0.05, 1.05)
    whole.set_xlabel("t [s]")
    whole.set_ylabel("$h$ [-]")
    whole.grid(alpha=0.3)
    ramp = s.transition_time
    for n, (i, start) in enumerate(zooms):
        ax = fig.add_subplot(grid[1, n])
        # the whole pulse, back to 0 (at most 8 ramps: a robot that stays avoiding)
        later = np.flatnonzero((t > start) & (h[:, i] == 0.0))
        end = min(float(t[later[0]]) if len(later) else float(t[-1]), start + 8 * ramp)
        window = (t >= start - 0.3 * ramp) & (t <= max(end, start + ramp) + 0.3 * ramp)
        ax.plot(t[window], h[window, i], color=colours[i], lw=1.4)
        ax.set_title(f"{dv.ids[i]} at {start:.2f} s", fontsize=8)
        ax.set_xlabel("t [s]", fontsize=8)
        ax.set_ylabel("$h$ [-]", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
    never = [rid for i, rid in enumerate(dv.ids) if i not in active]
    handles, labels = whole.get_legend_handles_labels()
    if counted is not None:
        more, more_labels = counted.get_legend_handles_labels()
        handles, labels = handles + more, labels + more_labels
    if never:
        handles.append(Line2D([], [], ls="none"))
        labels.append(f"never avoided: {len(never)} of {dv.n} robots" if dv.n > FIGURE_ROBOTS
                      else "never avoided: " + ", ".join(never[:6])
                      + (" ..." if len(never) > 6 else ""))
    fig.legend(handles, labels, loc="center left", bbox_to_anchor=(0.79, 0.5), fontsize=8)
    fig.suptitle(f"{s.name}: transition $h$ (0: formation only, 1: obstacle avoidance); "
                 f"below: the first activations, {ramp:g} s ramps", fontsize=10)
    fig.subplots_adjust(left=0.08, right=0.78, bottom=0.1, top=0.9, hspace=0.45, wspace=0.35)
    return fig


FIGURES: dict[str, Callable[[Scenario, Arrays], Figure]] = {
    "trajectories": trajectories_figure,
    "tracking_error": tracking_figure,
    "consensus": consensus_figure,
    "velocities": velocities_figure,
    "transition": transition_figure,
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
