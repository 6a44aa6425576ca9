"""The sections of knobs: `gains`, `controller`, `sensing`, `limits`, `on_robot_loss` and
`metrics`, each a flat mapping of numbers and choices with defaults."""

from __future__ import annotations

import importlib.util
import re

from protocol.scenario.errors import ScenarioError
from protocol.scenario.limits import MAX_BEAMS, MAX_EXACT_ROUNDS
from protocol.scenario.reader import MappingReader
from protocol.scenario.spec import (DEFAULT_LAW, CircleObstacle, ControllerSpec, Gains,
                                    LimitsSpec, MetricsSpec, ObstacleSpec, RobotLossSpec,
                                    SensingSpec)


def parse_gains(root: MappingReader) -> Gains:
    g = root.node("gains", default_empty=False)
    gains = Gains(g.number("gamma", positive=True), g.number("lambda", positive=True),
                  g.number("k", positive=True))
    g.finish()
    return gains


def parse_controller(root: MappingReader) -> ControllerSpec:
    c = root.node("controller")
    controller = ControllerSpec(
        c.string("transition", "continuous", ("continuous", "literal")),
        c.string("release", "inward", ("inward", "paper")),
        c.string("neighbour_velocity", "delayed", ("delayed", "exact")),
        c.number("exact_tolerance", 1e-9, positive=True),
        c.integer("exact_max_rounds", 100, minimum=1, maximum=MAX_EXACT_ROUNDS),
        _law(c),
    )
    c.finish()
    return controller


LAW_PATTERN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*:[A-Za-z_][A-Za-z0-9_]*")


def _law(c: MappingReader) -> str:
    """`controller.law`: `package.module:function`, its module findable on the path (the
    function itself is looked up where the law runs: `model.law.load_law`)."""
    law = c.string("law", DEFAULT_LAW)
    if not LAW_PATTERN.fullmatch(law):
        raise ScenarioError(c.sub("law"), f"expected package.module:function, got {law!r}")
    module = law.partition(":")[0]
    try:
        found = importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):          # a parent package that is not one
        found = False
    if not found:
        raise ScenarioError(c.sub("law"), f"no module {module!r} on the Python path")
    return law


def parse_sensing(root: MappingReader, obstacles: tuple[ObstacleSpec, ...]) -> SensingSpec:
    """The sensing mode; a range finder also needs obstacles its beams can hit and see."""
    s = root.node("sensing")
    sensing = SensingSpec(
        s.string("mode", "ideal", ("ideal", "range_finder")),
        s.integer("beams", 360, minimum=4, maximum=MAX_BEAMS),
        s.number("max_range", 4.0, positive=True),
        s.number("noise_std", 0.0, non_negative=True),
        s.integer("seed", 0, minimum=0),
    )
    s.finish()
    if sensing.mode == "range_finder":
        for i, o in enumerate(obstacles):
            if isinstance(o, CircleObstacle) and o.radius <= 0:
                raise ScenarioError(f"obstacles[{i}].radius", "must be > 0 with "
                                    "sensing.mode range_finder (a beam cannot hit a point)")
            if o.sigma >= sensing.max_range:
                raise ScenarioError(f"obstacles[{i}].sigma", f"must be below "
                                    f"sensing.max_range ({sensing.max_range:g})")
    return sensing


def parse_limits(root: MappingReader) -> LimitsSpec:
    lim = root.node("limits")
    limits = LimitsSpec(lim.number("v_max", None, positive=True),
                        lim.number("omega_max", None, positive=True))
    lim.finish()
    return limits


def parse_robot_loss(root: MappingReader) -> RobotLossSpec:
    loss = root.node("on_robot_loss")
    on_loss = RobotLossSpec(loss.string("action", "abort", ("abort", "continue")),
                            loss.string("command", "stop", ("stop", "hold")),
                            loss.number("hold_s", 1.0, non_negative=True))
    loss.finish()
    return on_loss


def parse_metrics(root: MappingReader) -> MetricsSpec:
    mt = root.node("metrics")
    metrics = MetricsSpec(mt.number("startup_window", 5.0, non_negative=True),
                          mt.number("accel_jump_threshold", 2.0, positive=True),
                          mt.number("alpha_jump_threshold", 20.0, positive=True))
    mt.finish()
    return metrics
