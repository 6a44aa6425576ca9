"""Plain data (from YAML, or from the wire) to a validated `Scenario`.

Each section has its own parser (`protocol.scenario.sections`); this module reads the top-level
keys, calls the sections in the order of a scenario file, and checks what relates several
sections. Anything wrong is a `ScenarioError` naming the key path; checks run in a fixed order,
so a scenario with several mistakes always reports the same one first.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from faults.spec import FaultSpec
from protocol.scenario.preflight import check_starts
from protocol.scenario.errors import ScenarioError, shown
from protocol.scenario.limits import MAX_STEPS
from protocol.scenario.reader import MappingReader
from protocol.scenario.sections.faults import parse_faults
from protocol.scenario.sections.graph import parse_graph
from protocol.scenario.sections.obstacles import parse_obstacles
from protocol.scenario.sections.placement import parse_placement
from protocol.scenario.sections.process_events import parse_process_events
from protocol.scenario.sections.reference import parse_reference
from protocol.scenario.sections.ros2 import parse_ros2
from protocol.scenario.sections.robots import parse_leader, parse_robots
from protocol.scenario.sections.settings import (parse_controller, parse_gains, parse_limits,
                                                 parse_metrics, parse_robot_loss, parse_sensing)
from protocol.scenario.spec import (SCHEMA_VERSION, ControllerSpec, ProcessEvent, RobotLossSpec,
                                    Scenario)

NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
"""A scenario's name is the run folder's name (`runs/<name>`): one path component, never `..`,
`.`, a hidden name or an absolute path."""


def parse_scenario(data: Any, source: str = "<scenario>") -> Scenario:
    """Validate a plain mapping into a `Scenario`; raises `ScenarioError` naming the key path."""
    try:
        return _parse_scenario(data)
    except ScenarioError as err:
        raise err.with_source(source) from None


TOP_LEVEL_KEYS = frozenset({
    "schema", "name", "robots", "leader", "graph", "gains", "control_point_distance", "dt",
    "duration", "transition_time", "reference", "obstacles", "robot_security_distance",
    "robot_radius", "controller", "sensing", "limits", "faults", "seed", "process_events",
    "placement", "on_robot_loss", "metrics", "ros2"})
"""Every key a scenario's top level may have."""


def _parse_scenario(data: Any) -> Scenario:
    if isinstance(data, dict) and "base" in data and "robots" not in data:
        raise ScenarioError("", "this is an experiment (a base scenario and no robots of its "
                            "own): run it with `fleet experiment FILE`")
    root = MappingReader(data, "", TOP_LEVEL_KEYS)
    schema = _parse_schema(root)
    name = _parse_name(root)
    robots, positions = parse_robots(root)
    leader = parse_leader(root, positions)
    edges = parse_graph(root, positions)
    gains = parse_gains(root)
    timing = _parse_timing(root)
    reference = parse_reference(root)
    obstacles = parse_obstacles(root)
    robot_sigma = root.number("robot_security_distance", 0.4, positive=True)
    robot_radius = root.number("robot_radius", 0.105, positive=True)
    controller = parse_controller(root)
    sensing = parse_sensing(root, obstacles)
    limits = parse_limits(root)
    faults = parse_faults(root, set(positions))
    seed = root.integer("seed", 0, minimum=0)
    _check_faults(faults, controller)
    events = parse_process_events(root, positions, timing.duration)
    placement = parse_placement(root, positions)
    on_loss = parse_robot_loss(root)
    _check_process_events(events, on_loss, controller)
    metrics = parse_metrics(root)
    ros2 = parse_ros2(root, {r.id: r.pose for r in robots}, sensing.mode)
    assert root.used <= TOP_LEVEL_KEYS, sorted(root.used - TOP_LEVEL_KEYS)
    root.finish()

    scenario = Scenario(name, robots, leader, edges, gains, timing.control_point_distance,
                        timing.dt, timing.duration, timing.transition_time, reference,
                        obstacles, robot_sigma, robot_radius, controller, sensing, limits, metrics,
                        faults, events, on_loss, seed, schema, placement, ros2)
    check_starts(scenario)
    return scenario


def _parse_schema(root: MappingReader) -> int:
    schema = root.integer("schema", SCHEMA_VERSION)
    if schema != SCHEMA_VERSION:
        raise ScenarioError("schema", f"unsupported schema version {schema} "
                            f"(this program reads {SCHEMA_VERSION})")
    return schema


def _parse_name(root: MappingReader) -> str:
    name = root.string("name", "scenario")
    if not NAME_PATTERN.fullmatch(name):
        raise ScenarioError("name", f"{shown(name)} must be 1 to 64 letters, digits, '.', '_' or "
                            "'-', starting with a letter or digit (it names the run folder "
                            "runs/<name>)")
    return name


@dataclass(frozen=True)
class _Timing:
    control_point_distance: float
    dt: float
    duration: float
    transition_time: float


def _parse_timing(root: MappingReader) -> _Timing:
    """The top-level numbers: d, the step, the run's length (whole steps, within MAX_STEPS) and
    the transition time t_d."""
    d = root.number("control_point_distance", positive=True)
    dt = root.number("dt", positive=True)
    duration = root.number("duration", positive=True)
    if duration < dt:
        raise ScenarioError("duration", f"must be at least one step (dt = {dt:g}), "
                            f"got {duration:g}")
    if duration / dt > MAX_STEPS + 0.5:
        raise ScenarioError("duration", f"{duration:g} s in steps of dt = {dt:g} s is "
                            f"{duration / dt:.3g} steps; at most {MAX_STEPS:.0e} steps "
                            "(a shorter duration or a larger dt)")
    return _Timing(d, dt, duration, root.number("transition_time", positive=True))


def _check_faults(faults: tuple[FaultSpec, ...], controller: ControllerSpec) -> None:
    if faults and controller.neighbour_velocity == "exact":
        raise ScenarioError("faults", "network faults need controller.neighbour_velocity: "
                            "delayed (exchange rounds under faults are not modelled)")


def _check_process_events(events: tuple[ProcessEvent, ...], on_loss: RobotLossSpec,
                          controller: ControllerSpec) -> None:
    if events and on_loss.action != "continue":
        raise ScenarioError("process_events", "killing a robot needs on_robot_loss.action: "
                            "continue (with abort the run would end there)")
    if events and controller.neighbour_velocity == "exact":
        raise ScenarioError("process_events", "process events need "
                            "controller.neighbour_velocity: delayed")

