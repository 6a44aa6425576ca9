"""Rerun layout of a run: entities, colours, blueprint, and the two ways to fill it.

* `log_run` writes a finished run (`trajectory.npz` arrays) in bulk, each entity's whole run
  in one `send_columns` call (replays and the recording every run leaves behind);
* `FrameLogger` logs one frame at a time for the live dashboard.

Both write the same entities, so a live view and a replay look the same:

    /world/map                  Transform3D scale y by -1 (Rerun's 2D views are y-down)
    /world/map/obstacles        obstacle outlines (static)        .../security  security circles
    /world/map/reference_path   the whole m(t) path (static)      .../reference  m(t) now
    /world/map/robots           bodies (one batch, labelled)      .../heading    arrows
    /world/map/control_points   alpha                             .../virtual    alpha_v
    /world/map/formation        the desired formation at the current virtual centre
    /world/map/graph            communication edges, coloured by measured health
    /world/map/paths            each robot's recent trail     .../paths_full  whole paths
    /plots/<quantity>/<robot>   tracking_x/y (leader), consensus_x/y, v, omega, h, clearance
Timelines: `step` (sequence) and `sim_time` (duration).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from rerun.encodings import TimeRange

from orchestrator.outputs.scene import (  # noqa: F401 (the colours, for the tests)
    EDGE_BAD_RGB, EDGE_HEALTHY_RGB, EDGE_SLOW_RGB, FORMATION_RGB, LOST_RGB, OBSTACLE_RGB,
    REFERENCE_RGB, TAB10, SECURITY_ACTIVE_RGB, SECURITY_RGB, BACKGROUND_RGB, Derived,
    Layers, edge_colours, label_offset, label_rgb, layers, live_colours, named_robots,
    obstacle_outlines, path_colours, robot_colours, security_outline, virtual_colours)
from orchestrator.outputs.recording_plan import DEFAULT_POINTS, RecordingPlan, plan_recording
from protocol.scenario.spec import Scenario
from protocol.rules.steps import step_of

QUANTITIES = ("consensus_x", "consensus_y", "v", "omega", "h", "clearance")
LIVE_QUANTITIES = ("command_rate",)
"""Only in live dashboards (a finished run's trajectory has no message timing)."""


def blueprint(s: Scenario, live: bool = True, follow: bool = False) -> rrb.Blueprint:
    """The dashboard's layout: the formation, and a time series per quantity over the whole
    run in seconds (`sim_time`), each robot in its formation colour (no legend over the curves:
    the formation view names the robots); the command rate only in a live dashboard.

    `follow`: the time cursor follows the newest data (Rerun's "following" play state), so a
    viewer opened in the middle of a run, or after it, shows its live end (or its end) at once,
    not a replay from t = 0 at real time. Without it (a recording file) the viewer plays the run
    from the start."""
    everything = (rrb.TimeRangeBoundary.infinite(), rrb.TimeRangeBoundary.infinite())
    whole_run = rrb.VisibleTimeRange("sim_time", start=everything[0], end=everything[1])
    # the x axis shows all of it too (by default it follows the cursor over a few seconds)
    x_axis = rrb.archetypes.TimeAxis(view_range=TimeRange(start=everything[0],
                                                          end=everything[1]))

    def series(origin: str, name: str, legend: bool = False) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(origin=origin, name=name, time_ranges=whole_run,
                                  axis_x=x_axis, plot_legend=rrb.PlotLegend(visible=legend))

    plots = [series("/plots/tracking", "leader tracking error [m] (x, y)", legend=True)]
    names = {"consensus_x": "consensus error x [m]", "consensus_y": "consensus error y [m]",
             "v": "v [m/s]", "omega": "omega [rad/s]", "h": "h (0: formation, 1: avoidance)",
             "clearance": "clearance: distance - sigma [m]"}
    plots += [series(f"/plots/{q}", names[q]) for q in QUANTITIES]
    if live:
        plots.append(series("/plots/command_rate", "commands received [1/s] (live)"))
    plots.append(rrb.TextLogView(origin="/events", name="events (faults, robots lost)"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin="/world", name="Formation", background=list(BACKGROUND_RGB)),
            rrb.Grid(*plots, grid_columns=2),
            column_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="sim_time",
                      play_state="following" if follow else None))


def log_static(rec: rr.RecordingStream, s: Scenario, reference_path: np.ndarray,
               per_robot_series: bool = True) -> None:
    """The scene's fixed parts, and (`per_robot_series`) each robot's series style."""
    rec.log("world/map", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
    colours = robot_colours(len(s.robots))
    for q in (QUANTITIES + LIVE_QUANTITIES) if per_robot_series else ():
        for i, rid in enumerate(s.robot_ids):   # each robot's series in its own colour
            rec.log(f"plots/{q}/{rid}", rr.SeriesLines(colors=colours[i], names=rid),
                    static=True)
    outlines, fills, radii = obstacle_outlines(s)
    if outlines:
        rec.log("world/map/obstacles", rr.LineStrips2D(outlines, colors=OBSTACLE_RGB,
                                                       radii=0.04), static=True)
        rec.log("world/map/obstacles/centres", rr.Points2D(fills, colors=OBSTACLE_RGB,
                                                           radii=radii), static=True)
    rec.log("world/map/reference_path", rr.LineStrips2D([reference_path],
                                                        colors=REFERENCE_RGB, radii=0.01),
            static=True)


@dataclass(frozen=True)
class Frame:
    """What one instant of a run shows (world frame, SI units)."""

    step: int
    t: float
    pose: np.ndarray       # [N,3]
    alpha_v: np.ndarray    # [N,2]
    cmd: np.ndarray        # [N,2]
    h: np.ndarray          # [N]
    clearance: np.ndarray  # [N]
    reference: np.ndarray  # [2]
    edge_age_ms: np.ndarray | None = None   # [E]
    edge_loss: np.ndarray | None = None     # [E]
    command_rate_hz: np.ndarray | None = None  # [N]
    live: np.ndarray | None = None             # [N] bool: taking part (not lost)


class FrameLogger:
    """Live logging, one frame at a time, batched (one entity per layer)."""

    def __init__(self, rec: rr.RecordingStream, s: Scenario, trail: int = 200,
                 plot_every: int = 1) -> None:
        self.rec = rec
        self.scenario = s
        self.derived = Derived(s)
        self.trail = trail
        self.plot_every = plot_every
        self.history: list[np.ndarray] = []
        self.frames = 0
        self.static_logged = False
        self.was_live: np.ndarray | None = None
        self.fault_marks = fault_marks(s)

    def log_events(self, f: Frame) -> None:
        """Text events: robots lost and back (from the frame), faults starting and stopping
        (from the scenario's timeline), when the run passes them."""
        live = f.live if f.live is not None and len(f.live) == self.derived.robot_count else None
        if live is not None:
            before = self.was_live if self.was_live is not None else np.ones_like(live)
            for i in np.nonzero(before != live)[0]:
                _log_robot_event(self.rec, self.derived.ids[i], bool(live[i]))
            self.was_live = live.copy()
        while self.fault_marks and self.fault_marks[0][0] <= f.t + 1e-9:
            _, text = self.fault_marks.pop(0)
            self.rec.log("events", rr.TextLog(text, level=rr.TextLogLevel.INFO))

    def log(self, f: Frame) -> None:
        rec, dv = self.rec, self.derived
        rec.set_time("step", sequence=f.step)
        rec.set_time("sim_time", duration=f.t)
        self.history.append(f.pose[:, :2].copy())
        del self.history[:-self.trail]
        self.log_events(f)
        view = layers(dv, f.pose, f.alpha_v, f.reference, np.stack(self.history, axis=1),
                      f.live)
        alpha = view.control_points
        _log_geometry(rec, dv, view,
                      edge_colours(f.edge_age_ms, f.edge_loss, self.scenario.dt, len(dv.edges)))
        if self.frames % self.plot_every == 0:
            tracking = alpha[dv.leader] - f.reference
            rec.log("plots/tracking/x", rr.Scalars(float(tracking[0])))
            rec.log("plots/tracking/y", rr.Scalars(float(tracking[1])))
            consensus = dv.consensus_error(f.alpha_v)
            values = {"consensus_x": consensus[:, 0], "consensus_y": consensus[:, 1],
                      "v": f.cmd[:, 0], "omega": f.cmd[:, 1], "h": f.h,
                      "clearance": f.clearance}
            if f.command_rate_hz is not None and len(f.command_rate_hz) == dv.robot_count:
                values["command_rate"] = f.command_rate_hz
            for q, series in values.items():
                for i, rid in enumerate(dv.ids):
                    rec.log(f"plots/{q}/{rid}", rr.Scalars(float(series[i])))
        self.frames += 1


def fault_marks(s: Scenario) -> list[tuple[float, str]]:
    """(time, text) of every fault window's start and stop and every process event."""
    marks = []
    for f in s.faults:
        params = ", ".join(f"{k}={v}" for k, v in f.params)
        what = f"{f.model}({params}) on {'/'.join(f.kinds)}"
        marks.append((f.start, f"fault starts: {what}"))
        if f.stop < s.duration:
            marks.append((f.stop, f"fault stops: {what}"))
    marks += [(e.at, f"nemesis: {e.action} {e.robot}") for e in s.process_events]
    return sorted(marks, key=lambda m: m[0])


def _log_robot_event(rec: rr.RecordingStream, rid: str, live: bool) -> None:
    rec.log("events", rr.TextLog(f"{rid} back in the run" if live else
                                 f"{rid} lost: the run goes on without it",
                                 level=rr.TextLogLevel.INFO if live else rr.TextLogLevel.WARN))


def _log_geometry(rec: rr.RecordingStream, dv: Derived, view: Layers,
                  edge_rgb: np.ndarray) -> None:
    s = dv.scenario
    colours = view.colours
    rec.log("world/map/robots", rr.Points2D(view.robots, radii=s.robot_radius,
                                            colors=colours))
    rec.log("world/map/labels", rr.Points2D(view.robots + label_offset(s), radii=0.001,
                                            colors=label_rgb(colours), labels=list(dv.ids),
                                            show_labels=True))
    rec.log("world/map/robots/heading", rr.Arrows2D(origins=view.robots, vectors=view.heading,
                                                    colors=colours, radii=0.015))
    rec.log("world/map/control_points", rr.Points2D(view.control_points, radii=0.025,
                                                    colors=colours))
    rec.log("world/map/virtual", rr.Points2D(view.virtual, radii=0.04,
                                             colors=virtual_colours(dv.colours)))
    rec.log("world/map/formation", rr.Points2D(view.formation, radii=0.03,
                                               colors=FORMATION_RGB))
    rec.log("world/map/reference", rr.Points2D([view.reference], radii=0.06,
                                               colors=REFERENCE_RGB))
    rec.log("world/map/paths", rr.LineStrips2D(view.paths, colors=colours, radii=0.012))
    if len(dv.edges):
        rec.log("world/map/graph", rr.LineStrips2D(view.graph, colors=edge_rgb, radii=0.01))
    if s.obstacles:
        security = np.where(view.security_active[:, None], SECURITY_ACTIVE_RGB, SECURITY_RGB)
        rec.log("world/map/obstacles/security",
                rr.LineStrips2D(view.security, colors=security.astype(np.uint8), radii=0.015))


ENVELOPE_RGB = {"min": (150, 150, 160), "median": (235, 235, 240), "max": (150, 150, 160)}


def _log_series(rec: rr.RecordingStream, s: Scenario, dv: Derived, plan: RecordingPlan,
                t: np.ndarray, values: dict[str, np.ndarray], named: list[int]) -> None:
    """Each quantity: a series per robot, or (past `ENVELOPE_ROBOTS`) its min / median / max
    over the robots and the named robots, every `plan.series_every` steps."""
    ks = np.arange(0, len(t), plan.series_every)
    times = [rr.TimeColumn("step", sequence=ks), rr.TimeColumn("sim_time", duration=t[ks])]
    colours = dv.colours
    for q, series in values.items():
        series = series[ks]
        if plan.per_robot_series:
            drawn = {rid: series[:, i] for i, rid in enumerate(dv.ids)}
        else:
            drawn = {"min": np.min(series, axis=1), "median": np.median(series, axis=1),
                     "max": np.max(series, axis=1)}
            for name, rgb in ENVELOPE_RGB.items():
                rec.log(f"plots/{q}/{name}", rr.SeriesLines(colors=rgb, names=name),
                        static=True)
            drawn |= {dv.ids[i]: series[:, i] for i in named}
        for name, y in drawn.items():
            rec.send_columns(f"plots/{q}/{name}", indexes=times,
                             columns=rr.Scalars.columns(scalars=y))
    for i in (range(dv.robot_count) if plan.per_robot_series else named):
        for q in values:
            rec.log(f"plots/{q}/{dv.ids[i]}", rr.SeriesLines(colors=colours[i],
                                                           names=dv.ids[i]), static=True)


def log_run(rec: rr.RecordingStream, s: Scenario, arrays: dict[str, np.ndarray],
            links: dict[tuple[int, int], tuple[float, float]] | None = None,
            plan: RecordingPlan | None = None) -> RecordingPlan:
    """A finished run, in bulk: every entity's whole run in one `send_columns` call, within
    `plan` (by default `plan_recording` of the run's sizes: see `recording_plan`). Returns the
    plan followed."""
    dv = Derived(s)
    t, pose, alpha_v = arrays["t"], arrays["pose"], arrays["alpha_v"]
    cmd, h, clearance, reference = (arrays["cmd"], arrays["h"], arrays["clearance"],
                                    arrays["reference"])
    plan = plan or plan_for(s, len(t))
    log_static(rec, s, reference, per_robot_series=False)
    alpha = dv.alpha(pose)
    ks = np.arange(0, len(t), plan.series_every)
    tracking = alpha[ks, dv.leader] - reference[ks]
    times = [rr.TimeColumn("step", sequence=ks), rr.TimeColumn("sim_time", duration=t[ks])]
    rec.send_columns("plots/tracking/x", indexes=times,
                     columns=rr.Scalars.columns(scalars=tracking[:, 0]))
    rec.send_columns("plots/tracking/y", indexes=times,
                     columns=rr.Scalars.columns(scalars=tracking[:, 1]))
    consensus = dv.consensus_error(alpha_v)
    values = {"consensus_x": consensus[..., 0], "consensus_y": consensus[..., 1],
              "v": cmd[..., 0], "omega": cmd[..., 1], "h": h, "clearance": clearance}
    named = [] if plan.per_robot_series else list(named_robots(dv, consensus, clearance))
    _log_series(rec, s, dv, plan, t, values, named)
    edge_age = edge_loss = None
    if links is not None and len(dv.edges):
        edge_age = np.array([links.get((int(a), int(b)), (0.0, 0.0))[0] for a, b in dv.edges])
        edge_loss = np.array([links.get((int(a), int(b)), (0.0, 0.0))[1] for a, b in dv.edges])
    if len(t):
        kept = np.unique(np.append(np.arange(0, len(t), plan.path_every), len(t) - 1))
        rec.log("world/map/paths_full", rr.LineStrips2D(
            pose[kept][:, :, :2].transpose(1, 0, 2), colors=path_colours(dv.colours), radii=0.006),
            static=True)
    live = arrays.get("live")
    _log_run_events(rec, s, t, live)
    if len(t):
        _send_scenes(rec, dv, plan, t, pose, alpha, alpha_v, reference, live,
                     edge_colours(edge_age, edge_loss, s.dt, len(dv.edges)))
    return plan


def plan_for(s: Scenario, steps: int, budget: int | None = DEFAULT_POINTS) -> RecordingPlan:
    """The recording plan of a run of `s` that recorded `steps` steps."""
    return plan_recording(len(s.robots), steps, len(s.edges), s.dt, budget)


def _send_scenes(rec: rr.RecordingStream, dv: Derived, plan: RecordingPlan, t: np.ndarray,
                 pose: np.ndarray, alpha: np.ndarray, alpha_v: np.ndarray,
                 reference: np.ndarray, live: np.ndarray | None, edge_rgb: np.ndarray) -> None:
    """The scene layers of `_log_geometry` every `plan.scene_every` steps, one `send_columns`
    per entity: per-instance components are partitioned by robot (edge, obstacle), constants
    are one value per row (Rerun broadcasts a single value over the row's instances)."""
    s, n = dv.scenario, dv.robot_count
    every = plan.scene_every
    ks = np.arange(0, len(t), every)
    rows = len(ks)
    times = [rr.TimeColumn("step", sequence=ks), rr.TimeColumn("sim_time", duration=t[ks])]
    by_robot = np.full(rows, n)

    def one(value: float) -> np.ndarray:
        return np.full(rows, value, dtype=np.float32)

    colours = np.broadcast_to(dv.colours, (rows, n, 3)).copy()
    if live is not None and live.shape[1:] == (n,):
        colours[~live[ks]] = LOST_RGB
    colours = colours.reshape(-1, 3)
    xy = pose[ks, :, :2].reshape(-1, 2)
    heading = (np.stack([np.cos(pose[ks, :, 2]), np.sin(pose[ks, :, 2])], -1)
               * (2.0 * s.robot_radius)).reshape(-1, 2)
    rec.send_columns("world/map/robots", indexes=times, columns=[
        *rr.Points2D.columns(positions=xy, colors=colours).partition(by_robot),
        *rr.Points2D.columns(radii=one(s.robot_radius))])
    if plan.labels:
        rec.send_columns("world/map/labels", indexes=times, columns=[
            *rr.Points2D.columns(positions=xy + label_offset(s), colors=label_rgb(colours),
                                 labels=np.tile(np.array(dv.ids), rows)).partition(by_robot),
            *rr.Points2D.columns(radii=one(0.001), show_labels=np.ones(rows, bool))])
    rec.send_columns("world/map/robots/heading", indexes=times, columns=[
        *rr.Arrows2D.columns(origins=xy, vectors=heading, colors=colours).partition(by_robot),
        *rr.Arrows2D.columns(radii=one(0.015))])
    rec.send_columns("world/map/control_points", indexes=times, columns=[
        *rr.Points2D.columns(positions=alpha[ks].reshape(-1, 2),
                             colors=colours).partition(by_robot),
        *rr.Points2D.columns(radii=one(0.025))])
    virtual_rgb = np.tile(virtual_colours(dv.colours), (rows, 1))
    rec.send_columns("world/map/virtual", indexes=times, columns=[
        *rr.Points2D.columns(positions=alpha_v[ks].reshape(-1, 2),
                             colors=virtual_rgb).partition(by_robot),
        *rr.Points2D.columns(radii=one(0.04))])
    formation = alpha_v[ks].mean(axis=1, keepdims=True) + dv.offsets
    rec.send_columns("world/map/formation", indexes=times, columns=[
        *rr.Points2D.columns(positions=formation.reshape(-1, 2)).partition(by_robot),
        *rr.Points2D.columns(radii=one(0.03), colors=np.tile(FORMATION_RGB, (rows, 1)))])
    rec.send_columns("world/map/reference", indexes=times, columns=rr.Points2D.columns(
        positions=reference[ks], radii=one(0.06), colors=np.tile(REFERENCE_RGB, (rows, 1))))
    # trails: the scene samples of the last `trail` steps, ending at the scene's own step (held
    # at the first pose before the run is that long, so every strip has the same length)
    if plan.trail_points:
        back = np.clip(ks[:, None] - every * np.arange(plan.trail_points - 1, -1, -1), 0,
                       None)                                                       # [S,L]
        strips = pose[back][..., :2].transpose(0, 2, 1, 3).reshape(rows * n, -1, 2)
        rec.send_columns("world/map/paths", indexes=times, columns=[
            *rr.LineStrips2D.columns(strips=strips, colors=colours).partition(by_robot),
            *rr.LineStrips2D.columns(radii=one(0.012))])
    if len(dv.edges):
        e = len(dv.edges)
        segments = np.stack([alpha[ks][:, dv.edges[:, 0]], alpha[ks][:, dv.edges[:, 1]]],
                            axis=2).reshape(-1, 2, 2)
        rec.send_columns("world/map/graph", indexes=times, columns=[
            *rr.LineStrips2D.columns(strips=segments,
                                     colors=np.tile(edge_rgb, (rows, 1))).partition(
                                         np.full(rows, e)),
            *rr.LineStrips2D.columns(radii=one(0.01))])
    if s.obstacles:
        _send_security(rec, dv, ks, t, alpha)


def _send_security(rec: rr.RecordingStream, dv: Derived, ks: np.ndarray, t: np.ndarray,
                   alpha: np.ndarray) -> None:
    """The security circles at the scenes `ks`: they change colour only when a robot enters or
    leaves one, so a row where that happens (and the first) is enough (the viewer shows the
    latest row)."""
    s = dv.scenario
    rows = len(ks)
    active = dv.security_active(alpha[ks])                              # [S,K]
    changed = np.ones(rows, dtype=bool)
    changed[1:] = (active[1:] != active[:-1]).any(axis=1)
    picked = np.nonzero(changed)[0]
    k_obs = len(s.obstacles)
    outlines = [security_outline(o) for o in s.obstacles]
    security = np.where(active[picked][..., None], SECURITY_ACTIVE_RGB,
                        SECURITY_RGB).astype(np.uint8).reshape(-1, 3)
    rec.send_columns("world/map/obstacles/security",
                     indexes=[rr.TimeColumn("step", sequence=ks[picked]),
                              rr.TimeColumn("sim_time", duration=t[ks[picked]])],
                     columns=[*rr.LineStrips2D.columns(
                         strips=outlines * len(picked), colors=security).partition(
                             np.full(len(picked), k_obs)),
                         *rr.LineStrips2D.columns(
                             radii=np.full(len(picked), 0.015, dtype=np.float32))])


def _log_run_events(rec: rr.RecordingStream, s: Scenario, t: np.ndarray,
                    live: np.ndarray | None) -> None:
    """The text events of a finished run at their steps: the fault timeline and the robots
    lost and back (from the trajectory's `live`)."""
    for at, text in fault_marks(s):
        k = min(step_of(at, s.dt), len(t) - 1)
        rec.set_time("step", sequence=k)
        rec.set_time("sim_time", duration=float(t[k]))
        rec.log("events", rr.TextLog(text, level=rr.TextLogLevel.INFO))
    if live is None or live.all():
        return
    changes = np.argwhere(np.diff(live.astype(np.int8), axis=0) != 0)
    for step, i in changes:
        k = int(step) + 1
        rec.set_time("step", sequence=k)
        rec.set_time("sim_time", duration=float(t[k]))
        _log_robot_event(rec, s.robot_ids[i], bool(live[k, i]))


def write_recording(write: Callable[[bytes], object], s: Scenario,
                    arrays: dict[str, np.ndarray], recording_id: str,
                    links: dict[tuple[int, int], tuple[float, float]] | None = None,
                    plan: RecordingPlan | None = None) -> None:
    """A finished run as the bytes of an .rrd file, with the blueprint, handed to `write`:
    Rerun encodes into memory (a binary stream) and the caller's own file writes raise on a
    full disk, where Rerun's file sink only logged a failed write and then waited forever in
    `disconnect`. One read at the end: each read of the stream is an .rrd stream of its own,
    and the footer of the last does not cover the ones before. Written to a file, whole or
    not at all: `orchestrator.outputs.results.write_recording_file`."""
    rec = rr.RecordingStream("formation-lab", recording_id=recording_id)
    stream = rec.binary_stream()
    try:
        rec.send_blueprint(blueprint(s, live=False), make_active=True, make_default=True)
        log_run(rec, s, arrays, links, plan)
    finally:
        rec.disconnect()             # the stream then holds it all, the footer included
    write(stream.read(flush=False) or b"")
