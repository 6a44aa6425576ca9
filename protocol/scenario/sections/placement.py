"""The `placement` section: which `fleet host` each process runs on, for runs across machines."""

from __future__ import annotations

from protocol.names import HOST_NAME_PATTERN
from protocol.scenario.errors import ScenarioError, shown
from protocol.scenario.reader import MappingReader


def parse_placement(root: MappingReader, positions: dict[str, int]) -> tuple[tuple[str, str], ...]:
    """(process, host) pairs sorted by process: the world, the dashboard or a robot id."""
    place = root.node("placement")
    placement = []
    for process in sorted(map(str, place.value)):
        if process not in positions and process not in ("world", "dashboard"):
            raise ScenarioError(f"placement.{process}", "not a process of this run (world, "
                                "dashboard or a robot id)")
        host = place.raw(process)
        if not isinstance(host, str) or not HOST_NAME_PATTERN.fullmatch(host):
            raise ScenarioError(f"placement.{process}", f"a host name ([a-z0-9_-]{{1,64}}), "
                                f"got {shown(host)}")
        placement.append((process, host))
    place.finish()
    return tuple(placement)
