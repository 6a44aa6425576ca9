"""The `process_events` list: kills, restarts, freezes and thaws the orchestrator's nemesis
carries out, in an order each robot's process can go through."""

from __future__ import annotations

from protocol.scenario.errors import ScenarioError, shown
from protocol.scenario.limits import MAX_PROCESS_EVENTS
from protocol.scenario.reader import MappingReader, check_count
from protocol.scenario.spec import PROCESS_ACTIONS, ProcessEvent

STATE_AFTER = {"kill": "killed", "restart": "running", "freeze": "frozen", "thaw": "running"}
"""What a robot's process is after each action..."""
NEXT_ACTIONS = {"running": ("kill", "freeze"), "killed": ("restart",), "frozen": ("thaw",)}
"""...and which actions can come next in each state."""


def parse_process_events(root: MappingReader, positions: dict[str, int],
                         duration: float) -> tuple[ProcessEvent, ...]:
    events = []
    last_event: dict[str, ProcessEvent] = {}
    events_raw = root.sequence("process_events", [])
    check_count(len(events_raw), MAX_PROCESS_EVENTS, "process_events", "process events")
    for i, raw_event in enumerate(events_raw):
        e = MappingReader(raw_event, f"process_events[{i}]")
        action = e.string("action", choices=PROCESS_ACTIONS)
        robot = e.raw("robot")
        if robot not in positions:
            raise ScenarioError(e.sub("robot"), f"{shown(robot)} is not one of the robots")
        at = e.number("at", non_negative=True)
        if at >= duration:
            raise ScenarioError(e.sub("at"), f"must be before the end of the run "
                                f"({duration:g} s), got {at:g}")
        e.finish()
        before = last_event.get(robot)
        if before is not None and before.at >= at:
            raise ScenarioError(e.sub("at"), f"events of {shown(robot)} must be in time order, "
                                f"got {at:g} after {before.at:g}")
        state = STATE_AFTER[before.action] if before is not None else "running"
        if action not in NEXT_ACTIONS[state]:
            raise ScenarioError(e.sub("action"), f"{shown(robot)} is {state} at {at:g} s; its next "
                                f"event can only be {' or '.join(NEXT_ACTIONS[state])} "
                                f"(a restart follows a kill, a thaw a freeze)")
        event = ProcessEvent(action, robot, at)
        events.append(event)
        last_event[robot] = event
    for robot in sorted(last_event, key=positions.__getitem__):
        last = last_event[robot]
        if last.action == "freeze":
            raise ScenarioError("process_events", f"{shown(robot)} is frozen at {last.at:g} s and "
                                "never thawed (add a thaw before the end)")
    return tuple(events)
