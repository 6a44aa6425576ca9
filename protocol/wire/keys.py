"""Zenoh key expressions of a run. Everything lives under `fleet/<run>/`.

| key | publisher -> subscriber | message |
|---|---|---|
| `fleet/<run>/robot/<id>/sense` | world -> robot <id> | `Sense` (its pose, nearest obstacle) |
| `fleet/<run>/robot/<id>/state` | robot <id> -> its neighbours | `State` (alpha_v, alpha_dot, h) |
| `fleet/<run>/robot/<id>/cmd` | robot <id> -> world | `Command` (v, omega, ...) |
| `fleet/<run>/world/round` | world -> robots | `Round` (exact mode: another exchange round) |
| `fleet/<run>/world/progress` | world -> orchestrator | `Progress` |
| `fleet/<run>/world/nemesis` | world -> orchestrator | `NemesisOp` (carry out a scheduled process event) |
| `fleet/<run>/world/frame` | world -> dashboard | `Frame` (the whole fleet, one step) |
| `fleet/<run>/control` | orchestrator -> all | `Control` (start, stop) |
| `fleet/<run>/stats/<id>` | every process -> orchestrator | `Stats` (at the end) |
| `fleet/<run>/alive/<id>` | liveliness token of each process (`world`, `orchestrator`, robots) |
| `fleet/<run>/ready/<id>` | liveliness token: the process is connected to everyone it needs |
| `fleet/<run>/rejoined/<id>/<n>` | liveliness token: a thawed robot's n-th new session is ready |
| `fleet/<run>/params/<id>` | orchestrator's queryable -> a process a host started | `Params` (its scenario) |
| `fleet/hosts/<name>` | liveliness token of a `fleet host` daemon |
| `fleet/hosts/<name>/rpc` | orchestrator -> host daemon (queries) | spawn, signal, state, fetch, ... |

A robot subscribes only to exact keys: its own `sense`, each neighbour's `state`, `world/round`,
`control`, and the `alive` tokens of the world, the orchestrator and its neighbours.
"""

from __future__ import annotations

import re

from protocol.names import HOST_NAME_PATTERN

RUN_ID_PATTERN = re.compile(r"[a-z0-9_-]{1,64}")
WORLD = "world"
DASHBOARD = "dashboard"
ORCHESTRATOR = "orchestrator"


def _root(run: str) -> str:
    if not RUN_ID_PATTERN.fullmatch(run):
        raise ValueError(f"run id {run!r} must match [a-z0-9_-]{{1,64}}")
    return f"fleet/{run}"


def sense(run: str, robot: str) -> str:
    return f"{_root(run)}/robot/{robot}/sense"


def state(run: str, robot: str) -> str:
    return f"{_root(run)}/robot/{robot}/state"


def command(run: str, robot: str) -> str:
    return f"{_root(run)}/robot/{robot}/cmd"


def all_commands(run: str) -> str:
    """The world's one wildcard subscription (one channel keeps the samples in order)."""
    return f"{_root(run)}/robot/*/cmd"


def world_round(run: str) -> str:
    return f"{_root(run)}/world/round"


def frame(run: str) -> str:
    return f"{_root(run)}/world/frame"


def progress(run: str) -> str:
    return f"{_root(run)}/world/progress"


def nemesis(run: str) -> str:
    """The world's requests to the orchestrator's nemesis (one key: one publisher, one
    subscriber, so the access rules can give it to exactly those two)."""
    return f"{_root(run)}/world/nemesis"


def control(run: str) -> str:
    return f"{_root(run)}/control"


def stats(run: str, process: str) -> str:
    return f"{_root(run)}/stats/{process}"


def all_stats(run: str) -> str:
    return f"{_root(run)}/stats/*"


def alive(run: str, process: str) -> str:
    return f"{_root(run)}/alive/{process}"


def all_alive(run: str) -> str:
    return f"{_root(run)}/alive/*"


def ready(run: str, process: str) -> str:
    return f"{_root(run)}/ready/{process}"


def all_ready(run: str) -> str:
    return f"{_root(run)}/ready/*"


def rejoined(run: str, robot: str, session: int) -> str:
    """A thawed robot's token of its `session`-th new session (1, 2, ... in its process):
    the world lets it back on this, not on its ready token, which its old session also
    declares again when it comes back to life for a moment before the robot closes it."""
    return f"{_root(run)}/rejoined/{robot}/{session}"


def all_rejoined(run: str) -> str:
    return f"{_root(run)}/rejoined/*/*"


def params(run: str, process: str) -> str:
    """The orchestrator's queryable: a process's part of the resolved scenario."""
    return f"{_root(run)}/params/{process}"


def all_params(run: str) -> str:
    return f"{_root(run)}/params/*"


def host(name: str) -> str:
    """Liveliness token of a `fleet host` daemon."""
    if not HOST_NAME_PATTERN.fullmatch(name):
        raise ValueError(f"host name {name!r} must match [a-z0-9_-]{{1,64}}")
    return f"fleet/hosts/{name}"


def all_hosts() -> str:
    return "fleet/hosts/*"


def host_rpc(name: str) -> str:
    """A host daemon's queryable for requests (spawn, signal, state, fetch, ...)."""
    return f"{host(name)}/rpc"


def robot_of(key: str) -> str | None:
    """The robot id in a `.../robot/<id>/...` key, else None."""
    parts = key.split("/")
    if len(parts) >= 5 and parts[2] == "robot":
        return parts[3]
    return None


def last_chunk(key: str) -> str:
    return key.rsplit("/", 1)[-1]
