"""Parameters over Zenoh: a process that a `fleet host` started on another machine has no file
of the scenario; it asks the run's orchestrator for its part (`fleet/<run>/params/<process>`).

What each process gets: the world the whole resolved scenario (it is the ground truth); a robot
the scenario without what only the world needs to know (the obstacles and the process-event
schedule); the dashboard everything it draws. The answer is a `Params` message, tagged with
the run key like every message of the run, so a process takes its parameters only from its
own run's orchestrator.
"""

from __future__ import annotations

import json
import time
from typing import Any

from protocol.wire import keys
from protocol.wire.messages import Params, Rejected, decode, encode
from protocol.scenario.parse import parse_scenario
from protocol.scenario.serialise import scenario_to_dict
from protocol.scenario.spec import Scenario


class ParamsError(Exception):
    """No valid parameters arrived in time."""


def view_for(s: Scenario, process: str) -> dict[str, Any]:
    """The part of the scenario a process gets (a plain mapping, valid on its own)."""
    data = scenario_to_dict(s)
    if process in s.robot_ids:
        data["obstacles"] = []
        data["process_events"] = []
    return data


def answer_params(s: Scenario, run: str, key: bytes):
    """The orchestrator's answer to `params/<process>` queries (runs in Zenoh's thread)."""
    views: dict[str, bytes] = {}

    def answer(query_key: str, _payload: bytes) -> bytes | None:
        process = keys.last_chunk(query_key)
        if process not in (keys.WORLD, keys.DASHBOARD, *s.robot_ids):
            return None
        if process not in views:
            views[process] = encode(Params(keys.ORCHESTRATOR, 1, time.time(), process,
                                           json.dumps(view_for(s, process))), key,
                                    keys.params(run, process))   # this process's answer only
        return views[process]
    return answer


def fetch_params(transport: Any, run: str, process: str, timeout: float) -> Scenario:
    """Ask until the orchestrator answers (the session may still be connecting)."""
    deadline = time.monotonic() + timeout
    why = "no answer"
    while time.monotonic() < deadline:
        for payload in transport.query(keys.params(run, process), timeout=1.0):
            msg = decode(payload, Params, keys.ORCHESTRATOR, transport.key,
                         keys.params(run, process))
            if isinstance(msg, Rejected):
                why = f"rejected an answer ({msg.reason}: {msg.detail})"
                continue
            if msg.process != process:
                why = f"an answer for {msg.process!r}"
                continue
            return parse_scenario(json.loads(msg.body), f"params of run {run}")
        time.sleep(0.1)
    raise ParamsError(f"no parameters from the orchestrator of run {run} in {timeout:.0f} s "
                      f"({why})")
