"""Checks of a parsed scenario beyond its keys' own values: where the robots start (against the
obstacles and each other), obstacles whose security regions overlap, and how much memory a run
of it needs.

The start checks bucket points (a grid of cells as wide as the distance checked, or a sweep
along x), so a fleet of 10^5 robots is checked in linear time, not by comparing every pair.
"""

from __future__ import annotations

import bisect
import math
import os
from dataclasses import dataclass
from pathlib import Path

from protocol.scenario.errors import ScenarioError
from protocol.scenario.geometry import obstacle_distance
from protocol.scenario.spec import CircleObstacle, ObstacleSpec, PolygonObstacle, Scenario, Vec2
from protocol.rules.control_point import control_point


def control_points(s: Scenario) -> list[Vec2]:
    """Each robot's initial control point: its wheel-axis centre moved d along its heading."""
    d = s.control_point_distance
    return [control_point(*r.pose, d)[:2] for r in s.robots]


def _cell(value: float, size: float) -> int:
    q = value / size
    return math.floor(q) if math.isfinite(q) else (1 << 1000) * (1 if q > 0 else -1)


def first_close_pair(points: list[Vec2], limit: float) -> tuple[int, int, float] | None:
    """(j, i, distance) of the first pair of points closer than `limit`: the smallest i that has
    a closer point before it, and the smallest such j < i; None if there is none.

    Points go into square cells a little wider than `limit`, so a close pair is in the same or
    adjacent cells; until one is found, no two points in a cell are closer than `limit`, so a
    cell holds at most four and each point costs O(1)."""
    if limit <= 0 or len(points) < 2:
        return None
    size = limit * (1.0 + 1e-9)
    cells: dict[tuple[int, int], list[int]] = {}
    for i, (x, y) in enumerate(points):
        cx, cy = _cell(x, size), _cell(y, size)
        best: tuple[int, float] | None = None
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for j in cells.get((cx + dx, cy + dy), ()):
                    distance = math.hypot(x - points[j][0], y - points[j][1])
                    if distance < limit and (best is None or j < best[0]):
                        best = (j, distance)
        if best is not None:
            return best[0], i, best[1]
        cells.setdefault((cx, cy), []).append(i)
    return None


def _box(o: ObstacleSpec, margin: float) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) of the obstacle grown by `margin` [m]."""
    if isinstance(o, CircleObstacle):
        r = o.radius + margin
        return o.center[0] - r, o.center[0] + r, o.center[1] - r, o.center[1] + r
    xs = [v[0] for v in o.vertices]
    ys = [v[1] for v in o.vertices]
    return min(xs) - margin, max(xs) + margin, min(ys) - margin, max(ys) + margin


def first_start_in_obstacle(points: list[Vec2], obstacles: tuple[ObstacleSpec, ...]
                            ) -> tuple[int, int, float] | None:
    """(point i, obstacle j, distance) for the first point (then obstacle) within an obstacle's
    security distance sigma; each obstacle looks only at the points inside its box grown by
    sigma (a slice of the points sorted by x)."""
    order = sorted(range(len(points)), key=lambda k: points[k][0])
    xs = [points[k][0] for k in order]
    found: tuple[int, int, float] | None = None
    for j, o in enumerate(obstacles):
        x0, x1, y0, y1 = _box(o, o.sigma)
        for k in order[bisect.bisect_left(xs, x0):bisect.bisect_right(xs, x1)]:
            p = points[k]
            if not y0 <= p[1] <= y1 or (found is not None and k > found[0]):
                continue
            distance = obstacle_distance(o, p)
            if distance <= o.sigma and (found is None or k < found[0]):
                found = (k, j, distance)
    return found


def check_starts(s: Scenario) -> None:
    """Refuse a start where a control point is inside an obstacle's security distance, two
    bodies (discs of robot_radius at the wheel-axis centres) overlap, or two control points are
    closer than robot_security_distance: the run would begin with a collision or with the
    avoidance law already fighting."""
    points = control_points(s)
    inside = first_start_in_obstacle(points, s.obstacles)
    if inside is not None:
        i, j, distance = inside
        raise ScenarioError(f"robots[{i}].pose", f"robot {s.robots[i].id!r} starts inside the "
                            f"security distance of obstacles[{j}] (distance {distance:.3f} m "
                            f"<= sigma {s.obstacles[j].sigma:g} m)")
    centres = [(r.pose[0], r.pose[1]) for r in s.robots]
    body = first_close_pair(centres, 2.0 * s.robot_radius)
    if body is not None:
        j, i, distance = body
        raise ScenarioError(f"robots[{i}].pose", f"robot {s.robots[i].id!r} starts with its "
                            f"body overlapping robot {s.robots[j].id!r}'s (robots[{j}].pose): "
                            f"wheel-axis centres {distance:.3f} m apart < 2 robot_radius = "
                            f"{2.0 * s.robot_radius:g} m")
    close = first_close_pair(points, s.robot_security_distance)
    if close is not None:
        j, i, distance = close
        raise ScenarioError(f"robots[{i}].pose", f"robot {s.robots[i].id!r} starts with its "
                            f"control point {distance:.3f} m from robot {s.robots[j].id!r}'s "
                            f"(robots[{j}].pose), closer than robot_security_distance "
                            f"{s.robot_security_distance:g} m")


# ---------------------------------------------------------------------------------------------
# Warnings


def _polygons_intersect(a: tuple[Vec2, ...], b: tuple[Vec2, ...]) -> bool:
    """Separating-axis test of two convex polygons (touching counts as intersecting)."""
    for poly in (a, b):
        for k in range(len(poly)):
            p, q = poly[k], poly[(k + 1) % len(poly)]
            nx, ny = q[1] - p[1], p[0] - q[0]
            pa = [nx * v[0] + ny * v[1] for v in a]
            pb = [nx * v[0] + ny * v[1] for v in b]
            if max(pa) < min(pb) or max(pb) < min(pa):
                return False
    return True


def surface_distance(a: ObstacleSpec, b: ObstacleSpec) -> float:
    """Distance between two obstacles' surfaces [m]; <= 0 when they touch or overlap."""
    if isinstance(a, CircleObstacle) and isinstance(b, CircleObstacle):
        return math.hypot(a.center[0] - b.center[0], a.center[1] - b.center[1]) \
            - a.radius - b.radius
    if isinstance(a, CircleObstacle) or isinstance(b, CircleObstacle):
        circle, polygon = (a, b) if isinstance(a, CircleObstacle) else (b, a)
        assert isinstance(circle, CircleObstacle)
        return obstacle_distance(polygon, circle.center) - circle.radius
    assert isinstance(a, PolygonObstacle) and isinstance(b, PolygonObstacle)
    if _polygons_intersect(a.vertices, b.vertices):
        return 0.0
    # disjoint convex polygons: the nearest points include a vertex of one of them
    return min(min(obstacle_distance(b, v) for v in a.vertices),
               min(obstacle_distance(a, v) for v in b.vertices))


def scenario_warnings(s: Scenario) -> list[str]:
    """What a scenario allows but probably does not mean: obstacles whose security regions
    overlap (surfaces closer than sigma_a + sigma_b). The law avoids the nearest obstacle only,
    so between two such obstacles a robot can be steered into the other one."""
    boxes = sorted((_box(o, o.sigma), j) for j, o in enumerate(s.obstacles))
    pairs = []
    for k, (box, j) in enumerate(boxes):
        for other, m in boxes[k + 1:]:
            if other[0] > box[1]:
                break
            if other[2] > box[3] or other[3] < box[2]:
                continue
            a, b = s.obstacles[j], s.obstacles[m]
            gap = surface_distance(a, b)
            if gap < a.sigma + b.sigma:
                pairs.append((min(j, m), max(j, m), gap))
    warnings = []
    for j, m, gap in sorted(pairs):
        a, b = s.obstacles[j], s.obstacles[m]
        apart = "overlap" if gap <= 0 else f"are {gap:.3f} m apart"
        warnings.append(f"obstacles[{j}] and obstacles[{m}]: their surfaces {apart}, less than "
                        f"sigma {a.sigma:g} + {b.sigma:g} m, so their security regions overlap; "
                        "the law avoids only the nearest obstacle and may drive a robot "
                        "through the union (README, Known limitations)")
    return warnings


# ---------------------------------------------------------------------------------------------
# Memory


PROCESS_BYTES = 200_000_000
"""A `fleet sim` process before it holds a run: Python, numpy, numba and the compiled kernels,
PyYAML (a 4-robot run without outputs peaks at about 170 MB, measured with
`protocol.measured`)."""
RECORDING_BYTES = 100_000_000
"""Rerun loaded and its recording stream set up (the 4-robot run's recording adds 113 MB with
0.4 million points)."""
RECORDING_POINT_BYTES = 40
"""Per logged point of the recording: the arrays handed to Rerun, its own copies and the
encoded stream (24-50 bytes a point measured, from 4 to 10,000 robots)."""
FIGURE_BYTES = 70_000_000
"""matplotlib loaded and a figure drawn (the figures add 44-82 MB)."""
FIGURE_ROW_BYTES = 48
"""Per robot and step while a figure is drawn: a consensus error [T,N,2] and a few [T,N]
reductions."""


@dataclass(frozen=True)
class RunMemory:
    """What a run of a scenario holds in memory, estimated from its sizes [bytes]."""

    trajectory: int
    """The arrays of trajectory.npz: per robot and step pose (3), alpha, alpha_v, alpha_dot,
    cmd (2 each), h and clearance (1 each) as float64 and `live` as bool; per step t, the
    reference (2) and exact_rounds."""
    peak: int
    """The largest amount a process of the run holds at once: the process itself, the
    trajectory (the engine's arrays, or the ones read back from the world), the metrics'
    temporaries (a few arrays per robot and step: contacts are counted step by step) or the
    range finder's beams (every robot, beam and object, one step), and the outputs: the
    recording (Rerun, and bytes per logged point) and the figures (matplotlib, and a few
    arrays per robot and step) — in `fleet sim`, whose figures a child draws, the larger of
    the two processes."""
    outputs: int = 0
    """The recording's and the figures' part of `peak`."""


def run_memory(s: Scenario, record_every: int = 1, recording_points: int | None = None,
               figures: bool = False, figure_child: bool = False) -> RunMemory:
    """The estimate for a run of `s`, with a recording of `recording_points` logged points
    (None: none) and the figures if `figures` (drawn by a child process of their own with
    `figure_child`, as `fleet sim` does when it writes both). With `record_every` K (`fleet sim
    --record-every`) and no faults, the trajectory holds every K-th step and the engine K
    steps at a time (with faults it holds every step)."""
    n, steps = len(s.robots), s.steps
    if record_every > 1 and not s.faults and not s.process_events:
        kept = -(-steps // record_every)
        buffer = min(record_every, steps)
        trajectory = kept * n * (15 * 8 + 1) + kept * 4 * 8
        # the recorded rows, a copy when they are written, the engine's K rows and the metrics'
        # temporaries over them
        held = 2 * trajectory + buffer * n * (15 * 8 + 1 + 3 * 16 + 3) + steps * 4 * 8
        rows = kept
    else:
        circles = sum(isinstance(o, CircleObstacle) for o in s.obstacles)
        polygons = [len(o.vertices) for o in s.obstacles if isinstance(o, PolygonObstacle)]
        trajectory = steps * n * (15 * 8 + 1) + steps * 4 * 8   # 15 floats: cmd_applied too
        # compute_metrics: the command changes |diff(cmd_applied)| and their selection after
        # start-up (float [T,N,2] each), the jump masks (bool [T,N]); contacts take O(N) a step
        metrics = steps * n * (3 * 16 + 3)
        scan = 0
        if s.sensing.mode == "range_finder":
            scan = 48 * n * s.sensing.beams * (n + circles + sum(polygons))
        held = trajectory + max(metrics, scan)
        rows = steps
    recording = 0 if recording_points is None else \
        RECORDING_BYTES + RECORDING_POINT_BYTES * recording_points
    drawing = FIGURE_BYTES + FIGURE_ROW_BYTES * rows * n if figures else 0
    main = PROCESS_BYTES + held + recording + (0 if figure_child else drawing)
    child = PROCESS_BYTES + trajectory + drawing if figures and figure_child else 0
    peak = max(main, child)
    return RunMemory(trajectory, peak, peak - PROCESS_BYTES - held)


def format_bytes(count: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if abs(count) < 1000 or unit == "PB":
            return f"{count:.0f} {unit}" if unit == "B" else f"{count:.3g} {unit}"
        count /= 1000
    raise AssertionError("unreachable")


def memory_problem(s: Scenario, memory: RunMemory, budget: int | None,
                   budget_given: bool = False) -> str | None:
    """Why a run would not fit in `budget` bytes (None: it fits, or the budget is unknown)."""
    if budget is None or memory.peak <= budget:
        return None
    where = "--max-memory" if budget_given else "available on this machine"
    outputs = (f"; the recording and the figures {format_bytes(memory.outputs)}"
               if memory.outputs else "")
    ways = "a shorter duration, a larger dt, fewer robots or fewer outputs (--no-recording, " \
        "--no-figures)" if memory.outputs else "a shorter duration, a larger dt or fewer robots"
    return (f"a run needs about {format_bytes(memory.peak)} of memory (trajectory "
            f"{format_bytes(memory.trajectory)}: {len(s.robots)} robots x {s.steps} steps, and "
            f"the metrics grow with robots x steps{outputs}) but {format_bytes(budget)} is "
            f"{where}; use {ways}, or pass --max-memory GB to allow more")


def available_memory(meminfo: Path = Path("/proc/meminfo"),
                     cgroup: Path = Path("/sys/fs/cgroup")) -> int | None:
    """Memory a new run can use [bytes]: MemAvailable, or the cgroup's remaining limit if that
    is lower; None where neither can be read."""
    found: list[int] = []
    try:
        for line in meminfo.read_text().splitlines():
            if line.startswith("MemAvailable:"):
                found.append(int(line.split()[1]) * 1024)
                break
    except (OSError, ValueError, IndexError):
        pass
    try:
        limit = (cgroup / "memory.max").read_text().strip()
        if limit != "max":
            found.append(int(limit) - int((cgroup / "memory.current").read_text()))
    except (OSError, ValueError):
        pass
    if not found and hasattr(os, "sysconf"):
        try:
            found.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (OSError, ValueError):
            pass
    return max(min(found), 0) if found else None


def check_run_memory(s: Scenario, max_memory_gb: float | None, source: str,
                     record_every: int = 1, recording_points: int | None = None,
                     figures: bool = False, figure_child: bool = False) -> RunMemory:
    """Refuse (ScenarioError) a run that would not fit: in `max_memory_gb` if given, else in
    the available memory; returns the estimate (`run_memory`'s arguments)."""
    memory = run_memory(s, record_every, recording_points, figures, figure_child)
    budget = int(max_memory_gb * 1e9) if max_memory_gb is not None else available_memory()
    problem = memory_problem(s, memory, budget, budget_given=max_memory_gb is not None)
    if problem:
        raise ScenarioError("", problem, source)
    return memory
