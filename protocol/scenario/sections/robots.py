"""The `robots` list and the `leader` among them."""

from __future__ import annotations

import re
from typing import Any

from protocol.scenario.errors import ScenarioError, shown
from protocol.scenario.limits import MAX_ROBOTS
from protocol.scenario.reader import MappingReader, check_count, read_vector, some
from protocol.scenario.spec import RobotSpec

ROBOT_ID_PATTERN = re.compile(r"[a-z0-9_-]{1,32}")


def parse_robots(root: MappingReader) -> tuple[tuple[RobotSpec, ...], dict[str, int]]:
    """The robots, and each id's position in the list (ids are unique)."""
    robots_raw = root.sequence("robots")
    if not robots_raw:
        raise ScenarioError("robots", "at least one robot is needed")
    check_count(len(robots_raw), MAX_ROBOTS, "robots", "robots")
    robots = tuple(_parse_robot(r, f"robots[{i}]") for i, r in enumerate(robots_raw))
    positions: dict[str, int] = {}
    for i, r in enumerate(robots):
        if r.id in positions:
            raise ScenarioError(f"robots[{i}].id", f"duplicate robot id {shown(r.id)} "
                                f"(also robots[{positions[r.id]}])")
        positions[r.id] = i
    return robots, positions


def _parse_robot(value: Any, path: str) -> RobotSpec:
    n = MappingReader(value, path)
    robot_id = n.raw("id")
    if not isinstance(robot_id, str) or not ROBOT_ID_PATTERN.fullmatch(robot_id):
        raise ScenarioError(n.sub("id"), f"robot id {shown(robot_id)} must match "
                            "[a-z0-9_-]{1,32} (it is used as a Zenoh key chunk)")
    pose = read_vector(n.raw("pose"), n.sub("pose"), 3)
    z = n.vec2("z")
    n.finish()
    return RobotSpec(robot_id, pose, z)  # type: ignore[arg-type]


def parse_leader(root: MappingReader, positions: dict[str, int]) -> str:
    leader = root.raw("leader")
    if not isinstance(leader, str) or leader not in positions:
        raise ScenarioError("leader", f"leader {shown(leader)} is not one of the robots "
                            f"({some(list(positions))})")
    return leader
