"""Run metrics computed from a recorded trajectory (pure; the same for `fleet sim` and runs of
the fleet).

Velocity metrics (`max_dv`, `max_dw`, `velocity_jumps`, `max_omega_dt`) describe what the robots
did: the applied commands `cmd_applied` (after the command links' faults, the loss policy and the
actuator limits), not what the controllers asked for (`cmd`). `saturation` says how often the
limits bit.
"""

from __future__ import annotations

import math
import os
import queue
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from protocol.scenario.spec import MetricsSpec, Scenario
from model.sensing import ObstacleField

OMEGA_DT_WARNING = 0.5
"""|omega| dt above this [rad per step] means the control-point law is outrunning the sampling
(it needs |omega| dt << 1: docs/decisions.md D8)."""

PAPER_DT = 0.025
"""The paper's sampling period [s], at which the old per-step jump thresholds were set."""
ACCEL_JUMP_DEFAULT = 0.05 / PAPER_DT
"""|dv|/dt above this is a velocity jump [m/s^2]: 2.0, i.e. 0.05 m/s in one 25 ms step."""
ALPHA_JUMP_DEFAULT = 0.5 / PAPER_DT
"""|domega|/dt above this is a velocity jump [rad/s^2]: 20, i.e. 0.5 rad/s in one 25 ms step."""

SPREAD_WARNING = 0.10
"""A final formation spread (the virtual agents' largest distance from their centre) above this
fraction of the formation's radius (the offsets z's largest distance from theirs) is warned
about: the robots did not reach the formation. The paper's five cases end at most 2.5 % (the
3-robot line; the 4 and 10 agents 0.5 % and 0.3 %), so 10 % is four times the worst of them and
still a robot a tenth of the formation's size away from its place."""
STILL_SPEED_FRACTION = 0.10
"""A robot stands still at a step when its applied |v| is below this fraction of the
reference's speed |dm/dt| at that step: once formed, every robot moves with m(t) (the formation
translates), so a tenth of its speed is far from following it."""
STILL_WARNING = 0.25
"""The median robot standing still (`STILL_SPEED_FRACTION`) for more than this fraction of the
time after `metrics.startup_window` in which the reference moved is warned about: most of the
fleet is not following m(t). The paper's cases: at most 0.7 % (the 10 agents' median robot,
1.1 s of 175 s, while it avoids); a generated ring of 1000 robots: 72 % (40 s of 55 s), its
far side waiting for the formation's error to reach it along the graph."""


def jump_thresholds(spec: MetricsSpec) -> tuple[float, float]:
    """(linear [m/s^2], angular [rad/s^2]) acceleration above which a step is a velocity jump
    (`metrics.accel_jump_threshold`, `metrics.alpha_jump_threshold`). Accelerations, so a dt
    sweep counts the same motion the same way (a per-step threshold counts more jumps at small
    dt); the defaults are 0.05 m/s and 0.5 rad/s in one of the paper's 25 ms steps."""
    return float(spec.accel_jump_threshold), float(spec.alpha_jump_threshold)


def applied_commands(s: Scenario, arrays: dict[str, np.ndarray]) -> tuple[np.ndarray, bool]:
    """[T,N,2] what the world integrated, and whether the run recorded it. Run folders from
    before `cmd_applied` was recorded get the commands clipped to the limits (exact without
    command faults or lost robots)."""
    if "cmd_applied" in arrays:
        return arrays["cmd_applied"], True
    limits = np.array([s.limits.v_max or math.inf, s.limits.omega_max or math.inf])
    return np.clip(arrays["cmd"], -limits, limits), False


CLEARANCE_ROUNDING_M = 1e-6
"""What `contact_free_clearance` adds for rounding: the clearances and the contacts are
computed from the same poses by different sums, each off by about 1e-16 of the coordinates'
size, so this holds for any arena smaller than 1e8 m."""


def contact_free_clearance(s: Scenario) -> float:
    """A clearance [m] above which a robot touches nothing: the clearance the ideal sensing
    records (`model.sensing.nearest_obstacle`: from the control point, at d from the body's
    centre, to the nearest obstacle or other robot's control point, less its security
    distance sigma) is at most each one's, and a body touching a robot (centres closer than
    2 r), a circle or a polygon (nearer than r) has its control point within 2 r + 2 d of the
    other's, or within r + d of the obstacle. So a clearance above the largest of
    2 r + 2 d - sigma_robot and r + d - sigma of each obstacle rules every contact out."""
    field = ObstacleField.from_scenario(s)
    r, d = float(s.robot_radius), abs(float(s.control_point_distance))
    sigmas = np.concatenate([field.circle_sigma, field.polygon_sigma])
    bounds = [2.0 * r + 2.0 * d - float(s.robot_security_distance)]
    if sigmas.size:
        bounds.append(r + d - float(sigmas.min()))
    return max(bounds) + CLEARANCE_ROUNDING_M


def contact_events(s: Scenario, pose: np.ndarray, continues: bool = False,
                   threads: int = 1, clearance: np.ndarray | None = None) -> np.ndarray:
    """Contact events [E,3] (step, robot i, what it touched: robot j > i, or N + circle c, or
    N + C + polygon p: circles, then polygons) along poses [T,N,3], sorted: a pair of bodies,
    or a body and an obstacle, going from apart to touching. Step by step on a grid, O(T N)
    time and O(N) memory. With `continues`, row 0 is only the step before (see
    `model.compiled.contact_onsets`). `threads` > 1 cuts the steps into that many pieces, one
    a thread, each but the first starting with the step before it: the same events.

    `clearance` [T,N]: the clearances the ideal sensing found at these poses (an engine's run
    without faults or a range finder, whose rows hold the truth); the robots whose clearance
    rules contact out (`contact_free_clearance`) are then left out of each step's search. The
    same events: in a run where nothing comes near, the count costs a pass over the
    clearances instead of a grid a step."""
    from model import compiled      # numba: imported when a trajectory is measured

    field = ObstacleField.from_scenario(s)
    pose = np.ascontiguousarray(pose, dtype=float)
    if clearance is None:
        clearance, apart = np.empty((0, 0)), math.inf
    else:
        clearance = np.ascontiguousarray(clearance, dtype=float)
        if clearance.shape != pose.shape[:2]:
            raise ValueError(f"clearance {clearance.shape} does not match poses {pose.shape}")
        apart = contact_free_clearance(s)

    def onsets(first: int, end: int, after: bool) -> np.ndarray:
        """Rows first..end-1's events, their steps counted from row 0."""
        events = compiled.contact_onsets(
            pose[first:end], float(s.robot_radius), field.circle_x, field.circle_y,
            field.circle_radius, field.vertex_x, field.vertex_y, field.polygon_start,
            field.polygon_count, after, clearance[first:end] if clearance.size else clearance,
            apart)
        events[:, 0] += first
        return events

    # pieces of at least 2 rows: one is only the step before the rest
    cuts = np.linspace(0, len(pose), min(threads, len(pose) // 2) + 1).round().astype(int)
    if len(cuts) <= 2:
        events = onsets(0, len(pose), continues)
    else:
        with ThreadPoolExecutor(len(cuts) - 2) as pool:   # the kernel releases the GIL
            later = [pool.submit(onsets, int(a) - 1, int(b), True)
                     for a, b in zip(cuts[1:-1], cuts[2:])]
            events = np.concatenate([onsets(0, int(cuts[1]), continues),
                                     *(piece.result() for piece in later)])
    compiled.remember_cached(compiled.contact_kernels_mark())
    return events[np.lexsort((events[:, 2], events[:, 1], events[:, 0]))]


def count_collisions(s: Scenario, pose: np.ndarray, continues: bool = False,
                     threads: int = 1, clearance: np.ndarray | None = None) -> int:
    """The number of `contact_events`."""
    return int(contact_events(s, pose, continues, threads, clearance).shape[0])


def load_kernels(s: Scenario, only_if_cached: bool = False) -> bool:
    """Load the compiled kernels `compute_metrics` calls for `s` (the contact events), on a
    two-step trajectory of its robots: a process that measures a run at its end calls this while
    the run goes, because numba's first call in a process costs about a second (setting up its
    CPU target and loading the cache), which would otherwise come after the run's stop.
    `only_if_cached`: not if they have never been compiled in this cache (the compile takes
    seconds of a core); returns whether they were loaded."""
    from model import compiled

    if only_if_cached and not compiled.contact_kernels_mark().exists():
        return False
    with compiled.loading_kernels():
        count_collisions(s, np.zeros((2, len(s.robot_ids), 3)))
    return True


class BackgroundCounter:
    """Collisions of pieces of a run counted on a thread of their own at the lowest priority
    (Linux: nice 19), so that it takes only what the threads stepping the fleet leave of the
    cores (while they wait for each other or for Python); `finish` counts what is left on the
    caller's thread too."""

    MOST_PENDING = 4
    """Pieces left to count past which the caller counts one itself (a machine too busy): at
    16, a busy machine's 10,000-robot run peaked 30-40 MB higher with the poses kept."""

    def __init__(self, s: Scenario) -> None:
        self.scenario = s
        self.pending: queue.Queue[tuple[np.ndarray, bool, np.ndarray | None] | None] = \
            queue.Queue()
        self.counts: list[int] = []          # appended by either thread (atomic)
        self.failed: BaseException | None = None
        self.worker = threading.Thread(target=self._count_pending, name="collisions",
                                       daemon=True)
        self.worker.start()

    def add(self, pose: np.ndarray, continues: bool, owned: bool = False,
            clearance: np.ndarray | None = None) -> None:
        """Count the contact events along pose [T,N,3] (and its `clearance`, see
        `contact_events`) some time soon: a copy of them, unless `owned` (nothing else writes
        them)."""
        if not owned:
            pose = np.array(pose)
            clearance = None if clearance is None else np.array(clearance)
        self.pending.put((pose, continues, clearance))
        if self.pending.qsize() > self.MOST_PENDING:
            self._count_one()

    def finish(self) -> int:
        """Every piece's collisions, once all are counted (here and on the worker)."""
        while self._count_one():
            pass
        self.pending.put(None)
        self.worker.join()
        if self.failed is not None:          # a count lost on the worker: not a wrong total
            raise self.failed
        return sum(self.counts)

    def _count_one(self) -> bool:
        try:
            item = self.pending.get_nowait()
        except queue.Empty:
            return False
        if item is None:                     # the worker's stop, put back for it
            self.pending.put(None)
            return False
        self._count(*item)
        return True

    def _count(self, pose: np.ndarray, continues: bool, clearance: np.ndarray | None) -> None:
        self.counts.append(count_collisions(self.scenario, pose, continues,
                                            clearance=clearance))

    def _count_pending(self) -> None:
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 19)
        except (AttributeError, OSError):    # not Linux: a thread like the others
            pass
        try:
            while (item := self.pending.get()) is not None:
                self._count(*item)
        except BaseException as error:       # noqa: BLE001 (raised again by `finish`)
            self.failed = error


class RunningMetrics:
    """The aggregates behind `compute_metrics`, fed a run's rows in order, in pieces of any
    size (one step, K steps, or the whole trajectory at once: the same values). For a run that
    records only every K-th step (`fleet sim --record-every K`), the metrics are still those of
    every step.

    A piece is a dict of [T,...] arrays: t, pose, alpha, alpha_v, h, clearance, reference,
    exact_rounds and the applied commands `applied`. `threads`: those each piece's collisions
    are counted on (`contact_events`); with `background`, they are counted on a thread beside
    the caller's (`BackgroundCounter`) until `finish`. `true_clearance`: the pieces'
    clearances are the ideal sensing's at their poses (an engine's run without faults or a
    range finder), which the count of collisions may then rely on (`contact_events`)."""

    def __init__(self, s: Scenario, threads: int = 1, background: bool = False,
                 true_clearance: bool = False) -> None:
        self.scenario = s
        self.threads = threads
        self.true_clearance = true_clearance
        self.counter = BackgroundCounter(s) if background else None
        self.leader = s.index_of(s.leader)
        n = len(s.robots)
        self.rows = 0
        self.last_alpha_v: np.ndarray | None = None
        self.last_tracking: float | None = None
        self.tracking_max = 0.0
        self.previous: tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        """The last row seen: t, applied, pose, reference, clearance."""
        self.max_dv = 0.0
        self.max_dw = 0.0
        self.jumps = 0
        self.counted = 0
        """The collisions counted so far (`collisions`: of every piece)."""
        self.h_max = np.zeros(n)
        self.max_omega = 0.0
        self.rounds_max = 0
        self.min_clearance: float | None = None
        self.at_limit = {name: np.zeros(n, dtype=np.int64) for name in ("v", "omega")}
        self.moving_steps = 0
        """Steps after the start-up window in which the reference moved."""
        self.still_steps = np.zeros(n, dtype=np.int64)
        """Of those, the steps each robot stood still (`STILL_SPEED_FRACTION`)."""

    def add(self, piece: dict[str, np.ndarray]) -> None:
        s = self.scenario
        t, applied, pose = piece["t"], piece["applied"], piece["pose"]
        rows = int(t.shape[0])
        if rows == 0:
            return
        tracking = np.sqrt(((piece["alpha"][:, self.leader] - piece["reference"]) ** 2).sum(-1))
        self.last_tracking = float(tracking[-1])
        self.tracking_max = max(self.tracking_max, float(
            tracking[t >= s.metrics.startup_window].max(initial=0.0)))
        self.last_alpha_v = piece["alpha_v"][-1].copy()
        reference, clearance = piece["reference"], piece["clearance"]
        if self.previous is not None:      # the step before this piece, for its changes
            t = np.concatenate([[self.previous[0]], t])
            applied = np.concatenate([self.previous[1][None], applied])
            pose = np.concatenate([self.previous[2][None], pose])
            reference = np.concatenate([self.previous[3][None], reference])
            if self.true_clearance:        # only the count of collisions reads it
                clearance = np.concatenate([self.previous[4][None], clearance])
        self._add_motion(t, applied, reference)
        after = t[:-1] >= s.metrics.startup_window     # step k -> k+1 with t_k past start-up
        dcmd = np.abs(np.diff(applied, axis=0))[after]  # [T',N,2]
        self.max_dv = max(self.max_dv, float(dcmd[..., 0].max(initial=0.0)))
        self.max_dw = max(self.max_dw, float(dcmd[..., 1].max(initial=0.0)))
        accel, angular = jump_thresholds(s.metrics)
        self.jumps += int(((dcmd[..., 0] > accel * s.dt) | (dcmd[..., 1] > angular * s.dt)).sum())
        hint = clearance if self.true_clearance else None
        if self.counter is not None:
            # a piece after the first is a new array (the row before it joined on)
            self.counter.add(pose, self.previous is not None, owned=self.previous is not None,
                             clearance=hint)
        else:
            self.counted += count_collisions(s, pose, self.previous is not None, self.threads,
                                             hint)
        self.previous = (float(t[-1]), applied[-1].copy(), pose[-1].copy(),
                         reference[-1].copy(), clearance[-1].copy())
        self.h_max = np.maximum(self.h_max, piece["h"].max(axis=0, initial=0.0))
        own = applied[1:] if applied.shape[0] > rows else applied     # this piece's rows
        self.max_omega = max(self.max_omega, float(np.abs(own[..., 1]).max(initial=0.0)))
        self.rounds_max = max(self.rounds_max, int(piece["exact_rounds"].max(initial=0)))
        clearance = piece["clearance"]
        if clearance.size:
            low = float(clearance.min())
            self.min_clearance = low if self.min_clearance is None else min(self.min_clearance,
                                                                            low)
        for column, (name, limit) in enumerate((("v", s.limits.v_max),
                                                ("omega", s.limits.omega_max))):
            if limit is not None:
                self.at_limit[name] += (np.abs(own[..., column]) >= limit).sum(axis=0)
        self.rows += rows

    @property
    def collisions(self) -> int:
        """The contact events of every piece added (`contact_events`)."""
        self.finish()
        return self.counted

    def finish(self) -> None:
        """Wait for the collisions counted in the background (`background`)."""
        if self.counter is not None:
            self.counted += self.counter.finish()
            self.counter = None

    def _add_motion(self, t: np.ndarray, applied: np.ndarray, reference: np.ndarray) -> None:
        """Each change k-1 -> k past the start-up window in which the reference moved counts
        as (t_k - t_(k-1)) / dt steps (1 at every step, K in rows kept every K-th), in integers
        so that pieces add up to the whole exactly; and for each robot whose applied |v| at k
        is below `STILL_SPEED_FRACTION` of the reference's speed, as still."""
        if len(t) < 2:
            return
        span = np.diff(t)
        steps = np.rint(span / self.scenario.dt).astype(np.int64)
        speed = np.sqrt((np.diff(reference, axis=0) ** 2).sum(-1)) / np.where(span > 0, span,
                                                                               np.inf)
        moving = np.where((t[1:] >= self.scenario.metrics.startup_window) & (speed > 1e-9), steps, 0)
        still = np.abs(applied[1:, :, 0]) < STILL_SPEED_FRACTION * speed[:, None]
        self.moving_steps += int(moving.sum())
        self.still_steps += (still * moving[:, None]).sum(axis=0)

    def saturation(self) -> dict[str, dict[str, float]]:
        """Per limit set (`v`, `omega`) and robot, the fraction of steps whose applied command
        sits at the limit (the world clipped it, or the robot asked for exactly that)."""
        out: dict[str, dict[str, float]] = {}
        for name, limit in (("v", self.scenario.limits.v_max), ("omega", self.scenario.limits.omega_max)):
            if limit is None or self.rows == 0:
                continue
            out[name] = {rid: float(self.at_limit[name][i] / self.rows)
                         for i, rid in enumerate(self.scenario.robot_ids)}
        return out


def running_metrics(s: Scenario, arrays: dict[str, np.ndarray], threads: int = 1,
                    true_clearance: bool = False) -> RunningMetrics:
    """The aggregates of a whole `trajectory.npz` (the collisions counted on `threads`;
    `true_clearance`: see `RunningMetrics`)."""
    applied, _ = applied_commands(s, arrays)
    running = RunningMetrics(s, threads, true_clearance=true_clearance)
    running.add({**arrays, "applied": applied})
    return running


def compute_metrics(s: Scenario, arrays: dict[str, np.ndarray], wall_s: float,
                    running: RunningMetrics | None = None, threads: int = 1,
                    true_clearance: bool = False) -> dict[str, Any]:
    """Metrics of one run from the `trajectory.npz` arrays (their collisions counted on
    `threads`, and with `true_clearance` only among the robots that the recorded clearance
    does not rule out: `Trajectory.true_clearance`), or from `running` (every step's
    aggregates, when the arrays hold only some steps).

    `max_dv` [m/s], `max_dw` [rad/s]: the largest change of the applied command from one step
    to the next after `metrics.startup_window`; `velocity_jumps`: steps (per robot) whose
    change, divided by dt, exceeds the acceleration thresholds of `jump_thresholds`;
    `max_omega_dt` [rad]: the largest turn in one step, from the applied omega.

    Also of an unfinished run's few or no rows (what is undefined without a row, such as the
    final centre, is None)."""
    recorded = running is not None or applied_commands(s, arrays)[1]
    m = running if running is not None else running_metrics(s, arrays, threads, true_clearance)
    rows = m.rows
    centre: list[float] | None = None
    spread: float | None = None
    if m.last_alpha_v is not None:
        last = m.last_alpha_v.mean(axis=0)
        centre = [float(last[0]), float(last[1])]
        spread = float(np.sqrt(((m.last_alpha_v - last) ** 2).sum(-1)).max())
    z = np.array([r.z for r in s.robots], dtype=float).reshape(-1, 2)
    radius = float(np.sqrt(((z - z.mean(axis=0)) ** 2).sum(-1)).max(initial=0.0))
    still_s = float(np.median(m.still_steps) * s.dt) if len(m.still_steps) else 0.0
    accel, angular = jump_thresholds(s.metrics)
    activated = [rid for i, rid in enumerate(s.robot_ids) if float(m.h_max[i]) > 0.0]
    max_omega_dt = float(m.max_omega * s.dt)
    metrics: dict[str, Any] = {
        "scenario": s.name,
        "robots": list(s.robot_ids),
        "steps": rows,
        "sim_time_s": float(rows * s.dt),
        "wall_s": float(wall_s),
        "real_time_factor": float(rows * s.dt / wall_s) if wall_s > 0 and rows else None,
        "final_virtual_centre": centre,
        "final_formation_spread": spread,
        "formation_radius": radius,
        "median_robot_still_s": still_s,
        "reference_moving_s": float(m.moving_steps * s.dt),
        "leader_tracking_error_final": m.last_tracking,
        "leader_tracking_error_max_after_startup": m.tracking_max,
        "min_clearance": m.min_clearance,
        "min_clearance_is": "the least distance to the nearest obstacle or robot minus its "
                            "security distance sigma [m]; below 0 is inside a security "
                            "circle, not a contact (collisions counts those)",
        "collisions": m.collisions,
        "max_dv": m.max_dv,
        "max_dw": m.max_dw,
        "velocity_jumps": m.jumps,
        "jump_thresholds": {"accel_m_s2": accel, "alpha_rad_s2": angular},
        "avoidance_activated": activated,
        "max_omega_dt": max_omega_dt,
        "exact_rounds_max": m.rounds_max,
        "warnings": [],
    }
    if s.limits.v_max is not None or s.limits.omega_max is not None:
        metrics["saturation"] = m.saturation()
    if not recorded:
        metrics["warnings"].append(
            "the run folder has no cmd_applied (recorded before it existed): velocity metrics "
            "use the commands clipped to the limits, which ignores command faults and lost "
            "robots")
    metrics["warnings"] += motion_warnings(metrics, s.robot_radius)
    if max_omega_dt > OMEGA_DT_WARNING:
        hint = ("a smaller dt" if s.limits.omega_max is not None
                else "a smaller dt or limits.omega_max")
        metrics["warnings"].append(
            f"largest applied |omega| dt is {max_omega_dt:.2f} rad per step "
            f"(> {OMEGA_DT_WARNING}): the sampling period is too long for these turn rates; "
            f"consider {hint} (docs/decisions.md D8)")
    return metrics


def motion_warnings(m: dict[str, Any], robot_radius: float) -> list[str]:
    """What a researcher should know before reading the figures: a formation that did not
    form (`SPREAD_WARNING`; against a body's diameter when every offset is the same), a fleet
    that mostly stood while the reference moved (`STILL_WARNING`). Each says what was measured
    and against what."""
    found = []
    spread, radius = m["final_formation_spread"], m["formation_radius"]
    scale = max(radius, 2.0 * robot_radius)
    if spread is not None and spread > SPREAD_WARNING * scale:
        against = (f"the formation's radius {radius:.3g} m (the offsets z's largest distance "
                   "from their centre)" if radius >= 2.0 * robot_radius
                   else f"a body's diameter {scale:.3g} m (the offsets z are all alike)")
        found.append(
            f"final formation spread {spread:.3g} m (the virtual agents' largest distance from "
            f"their centre) is {spread / scale:.0%} of {against}, over "
            f"{SPREAD_WARNING:.0%}: the robots did not reach their formation")
    moving, still = m["reference_moving_s"], m["median_robot_still_s"]
    if moving > 0 and still > STILL_WARNING * moving:
        found.append(
            f"the median robot stood still (applied |v| below {STILL_SPEED_FRACTION:.0%} of the "
            f"reference's speed) for {still:.1f} s of the {moving:.1f} s after the start-up "
            f"window in which the reference moved ({still / moving:.0%}, over "
            f"{STILL_WARNING:.0%}): most of the fleet is not following m(t)")
    return found


def summary_table(m: dict[str, Any]) -> str:
    if m["steps"] == 0:
        return f"  scenario  {m['scenario']}\n  no step was run"
    rows = [
        ("scenario", m["scenario"]),
        ("steps / sim time", f"{m['steps']} / {m['sim_time_s']:.1f} s"),
        ("wall time (stepping)", f"{m['wall_s']:.3f} s"
         + (f"  ({m['real_time_factor']:.0f}x real time)" if m["real_time_factor"] else "")),
        ("final virtual centre", "({:.4f}, {:.4f}) m".format(*m["final_virtual_centre"])),
        ("final formation spread", f"{m['final_formation_spread']:.4f} m"),
        ("leader tracking error (final)", f"{m['leader_tracking_error_final']:.4f} m"),
        ("min clearance (distance - sigma)", f"{m['min_clearance']:.4f} m"
         + (" (inside a security circle; collisions counts contacts)"
            if m["min_clearance"] < 0 else "")),
        ("collisions", str(m["collisions"])),
        ("max |dv| / |domega| per step", f"{m['max_dv']:.4f} m/s / {m['max_dw']:.4f} rad/s"
         " (applied)"),
        ("velocity jumps", str(m["velocity_jumps"]) + (
            " (|dv|/dt > {accel_m_s2:g} m/s^2 or |domega|/dt > {alpha_rad_s2:g} rad/s^2)"
            .format(**m["jump_thresholds"]) if "jump_thresholds" in m else "")),
        ("avoidance activated", ", ".join(m["avoidance_activated"]) or "none"),
        ("max |omega| dt", f"{m['max_omega_dt']:.3f} rad"),
    ]
    for name, unit in (("v", "v_max"), ("omega", "omega_max")):
        fractions = m.get("saturation", {}).get(name)
        if fractions:
            worst = max(fractions, key=fractions.get)
            rows.append((f"at {unit} (worst robot)", f"{100 * fractions[worst]:.1f} % of steps "
                         f"({worst})"))
    width = max(len(k) for k, _ in rows)
    lines = [f"  {k.ljust(width)}  {v}" for k, v in rows]
    lines += [f"  warning: {w}" for w in m["warnings"]]
    return "\n".join(lines)
