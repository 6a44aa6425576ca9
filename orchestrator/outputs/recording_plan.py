"""What a finished run's recording keeps: a budget of logged points, spent in a fixed order.

A recording grows with robots x steps in three places: the time series (a value per robot,
quantity and step), the scenes (every layer of every robot, and its trail, at each scene
logged) and the whole paths (a point per robot and step, static). Within the budget nothing
changes: the scene at most `MAX_SCENES` times with a `TRAIL_S` trail, every series at every
step, as the paper's cases have always been recorded. Over it, in this order: the whole paths
are thinned in time, the trails shortened (to none), the scenes made fewer, the series thinned
in time. Past `ENVELOPE_ROBOTS` the series are each quantity's minimum, median and maximum over
the robots plus a few named robots, and past `LABEL_ROBOTS` the robots are not labelled (a
thousand names cover the view). `full` keeps everything: every robot's series at every step
and a scene at every step.

Pure arithmetic on sizes: no Rerun here, so `fleet check` can say what a run will record.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

MAX_SCENES = 1000
"""Scenes of a bounded recording at most (scrubbing stays smooth, the file small)."""
TRAIL_S = 5.0
"""The trail behind each robot in a scene [s]."""
DEFAULT_POINTS = 5_000_000
"""The default budget of logged points (a scalar, a 2D position or an arrow each): about
25 MB of recording. The paper's cases (at most about 3 million) fit whole."""
ENVELOPE_ROBOTS = 20
"""Past this many robots, each quantity is logged as min / median / max over the robots (and
the named robots), not a series per robot."""
LABEL_ROBOTS = 50
"""Past this many robots, the robots are drawn without their names."""
SCENE_LAYERS = 5
"""Points per robot in a scene besides its trail: body, heading, control point, virtual agent,
desired formation point (the name, where drawn, is one more)."""
QUANTITY_COUNT = 6
"""Time series per robot: consensus x and y, v, omega, h, clearance."""
ENVELOPE_SERIES = 3
"""min, median, max."""
NAMED_ROBOTS = 3
"""The robots drawn by name beside an envelope: the leader, the worst consensus error, the
closest approach."""
PATH_SHARE = 0.25
"""At most this share of the budget goes to the whole paths."""
SERIES_SHARE = 0.25
"""At most this share to the time series before the scenes are cut."""


@dataclass(frozen=True)
class RecordingPlan:
    """What the recording of a run of `robots` x `steps` keeps."""

    robots: int
    steps: int
    budget: int | None
    """Logged points allowed (None: `full`, no budget)."""
    scene_every: int
    """A scene every this many steps."""
    trail_points: int
    """Points of each robot's trail in a scene, its current position included (0: none)."""
    series_every: int
    """A time-series value every this many steps."""
    per_robot_series: bool
    """A series per robot; else min / median / max and the named robots."""
    labels: bool
    path_every: int
    """The whole paths keep every this many steps (and the last)."""
    points: int
    """The points this plan logs (estimated from the sizes; the edges' and obstacles' too)."""

    @property
    def scenes(self) -> int:
        return -(-self.steps // self.scene_every) if self.steps else 0

    def decimated(self, trail_steps: int) -> list[str]:
        """What this plan leaves out, in words ([]: nothing beyond the usual scene spacing)."""
        said = []
        if not self.per_robot_series:
            said.append(f"time series as min / median / max over {self.robots} robots and "
                        f"{NAMED_ROBOTS} named ones")
        if self.series_every > 1:
            said.append(f"time series every {self.series_every} steps")
        usual_every = max(1, self.steps // MAX_SCENES) if self.budget is not None else 1
        if self.scene_every > usual_every:
            said.append(f"a scene every {self.scene_every} steps ({self.scenes} scenes)")
        usual_trail = trail_steps // self.scene_every + 1
        if self.trail_points == 0:
            said.append("no trails")
        elif self.trail_points < usual_trail:
            said.append(f"trails of {self.trail_points} points")
        if self.path_every > 1:
            said.append(f"whole paths every {self.path_every} steps")
        if not self.labels:
            said.append("robots not labelled")
        return said

    def summary(self, trail_steps: int) -> dict[str, object]:
        """For metrics.json."""
        return {"budget_points": self.budget, "points": self.points,
                "scene_every_steps": self.scene_every, "scenes": self.scenes,
                "trail_points": self.trail_points, "series_every_steps": self.series_every,
                "per_robot_series": self.per_robot_series, "labels": self.labels,
                "path_every_steps": self.path_every,
                "decimated": self.decimated(trail_steps)}


def kept_rows(steps: int, every: int) -> int:
    """Rows of every `every`-th step and the last."""
    if not steps:
        return 0
    return -(-steps // every) + int((steps - 1) % every != 0)


def trail_steps(dt: float) -> int:
    return max(2, int(TRAIL_S / dt))


def plan_recording(robots: int, steps: int, edges: int, dt: float,
                   budget: int | None = DEFAULT_POINTS) -> RecordingPlan:
    """The plan for a run of `robots` x `steps` with `edges` links, at step `dt`, within
    `budget` logged points (None: keep everything)."""
    n, t = robots, steps
    labels = n <= LABEL_ROBOTS
    per_robot = n <= ENVELOPE_ROBOTS or budget is None
    series_count = QUANTITY_COUNT * (n if per_robot else ENVELOPE_SERIES + NAMED_ROBOTS) + 2
    layers = SCENE_LAYERS + int(labels)
    if budget is None:
        trail = trail_steps(dt) + 1
        points = series_count * t + t * (n * (layers + trail) + 2 * edges + 1) + n * t
        return RecordingPlan(n, t, None, 1, trail, 1, per_robot, labels, 1, points)
    budget = max(1, budget)
    path_every = max(1, math.ceil(n * t / (PATH_SHARE * budget)))
    paths = n * kept_rows(t, path_every)
    series_every = max(1, math.ceil(series_count * t / (SERIES_SHARE * budget)))
    series = series_count * -(-t // series_every)
    every = max(1, t // MAX_SCENES)
    trail = trail_steps(dt) // every + 1
    left = max(0, budget - paths - series)
    scenes = -(-t // every) if t else 0
    fixed = n * layers + 2 * edges + 1               # a scene without the trails
    if scenes and scenes * (fixed + n * trail) > left:
        trail = max(0, (left // scenes - fixed) // n) if n else 0
        trail = trail if trail >= 2 else 0          # a trail of one point is no trail
        if scenes * (fixed + n * trail) > left:
            scenes = max(1, left // fixed)
            every = max(every, -(-t // scenes))
    points = paths + series + (-(-t // every) if t else 0) * (fixed + n * trail)
    return RecordingPlan(n, t, budget, every, trail, series_every, per_robot, labels,
                         path_every, points)
