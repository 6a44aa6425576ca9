"""The orchestrator of a ROS 2 run is the robots' second stopper (`orchestrator.run.ros2_stop`):
a world that is killed (SIGKILL) or frozen (SIGSTOP beyond its Zenoh lease) sends nothing, and
the orchestrator sends every robot a zero command; a frozen world is the run's error, named,
not the robots that left because of it. The loopback namespaces and the independent listener
of `tests/test_ros2.py`."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from conftest import wait_for
from netns import why_not_available
from test_ros2 import _commands, _fleet, _listener, _scenario_file, _sim, _stop, ns  # noqa: F401
from watched_run import WatchedRun

from protocol.scenario.loading import load_scenario
from protocol.session.transport import DEFAULT_LEASE_MS
from ros2.node import ros2_missing

_NO_NETNS = why_not_available()
pytestmark = [
    pytest.mark.skipif(ros2_missing() is not None, reason=f"{ros2_missing()}"),
    pytest.mark.skipif(_NO_NETNS is not None, reason=f"{_NO_NETNS}"),
]

KILLED_STOP_S = 0.5
"""A killed world's robots have a zero command within this of the kill."""
FROZEN_STOP_S = DEFAULT_LEASE_MS / 1000 + 1.5
"""A frozen world's within this of the freeze: its liveliness token lapses after a Zenoh lease
(checked a few times a lease), then the orchestrator sends at once."""


def _start_run(ns, config: Path, out: Path, *extra: str) -> WatchedRun:  # noqa: F811
    """`fleet run CONFIG --world ros2 EXTRA...`, quiet, its stderr watched."""
    return WatchedRun(ns.start(_fleet("run", str(config), "--world", "ros2", *extra, "--out",
                                      str(out), "--quiet", "--no-figures", "--no-recording"),
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))


def _moving(listener: WatchedRun) -> int:
    return sum(c["v"] != 0.0 for c in _commands(listener))


def _zeros_after(listener: WatchedRun, rid: str, since: float) -> list[dict]:
    return [c for c in _commands(listener) if c["robot"] == rid and c["t"] >= since
            and c["v"] == 0.0 and c["omega"] == 0.0]


def _assert_stopped_within(listener: WatchedRun, ids: tuple[str, ...], since: float,
                           bound_s: float) -> list[dict]:
    """Every robot's last command is zero and its first zero after `since` came within
    `bound_s`; those first zeros."""
    wait_for(lambda: all(_zeros_after(listener, rid, since) for rid in ids), 10,
             "a zero command to every robot after the world went",
             what_else=lambda: {rid: len(_zeros_after(listener, rid, since)) for rid in ids})
    firsts = []
    commands = _commands(listener)
    for rid in ids:
        mine = [c for c in commands if c["robot"] == rid]
        assert mine[-1]["v"] == 0.0 and mine[-1]["omega"] == 0.0, (rid, mine[-3:])
        first = _zeros_after(listener, rid, since)[0]
        assert first["t"] - since <= bound_s, (rid, first["t"] - since)
        firsts.append(first)
    return firsts


@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_a_killed_world_leaves_every_robot_a_zero_command(ns, tmp_path, mode) -> None:  # noqa: F811
    """The world SIGKILLed mid-run: every robot's last command is zero, the first within 0.5 s
    of the kill, sent by the orchestrator (the world could send nothing). Lockstep, each zero
    is stamped with a step `fleet ros2-sim --lockstep` takes: the one it waits for, at most
    two past the robot's last moving command (the sim's step moves on as the zeros come)."""
    config = _scenario_file(tmp_path, "paper-4-agents", duration=120.0)
    ids = load_scenario(config).robot_ids
    lockstep = ("--lockstep",) if mode == "lockstep" else ()
    listener = _listener(ns, config)
    sim = _sim(ns, config, *lockstep)
    run = _start_run(ns, config, tmp_path / "run", *lockstep)
    wait_for(lambda: _moving(listener) >= 40, 120, "40 moving commands", what_else=run.stderr)
    world = json.loads((tmp_path / "run" / "pids.json").read_text())["world"]
    killed = time.monotonic()
    os.kill(world, signal.SIGKILL)
    assert run.wait(60) == 1
    assert f"the world (pid {world}) killed by SIGKILL" in run.stderr(), run.stderr()
    firsts = _assert_stopped_within(listener, ids, killed, KILLED_STOP_S)
    if mode == "lockstep":
        for rid, first in zip(ids, firsts):
            moved = max(c["step"] for c in _commands(listener)
                        if c["robot"] == rid and c["v"] != 0.0)
            assert moved <= first["step"] <= moved + 2, (rid, moved, first["step"])
    _stop(sim.proc)
    _stop(listener.proc)


def test_a_frozen_world_is_named_and_its_robots_are_stopped(ns, tmp_path) -> None:  # noqa: F811
    """The world SIGSTOPped (realtime) past its Zenoh lease: the run's error names the world
    as stopped answering, not a robot that left because of it, and every robot's last command
    is a zero the orchestrator sent once the world's token lapsed."""
    config = _scenario_file(tmp_path, "paper-4-agents", duration=120.0)
    ids = load_scenario(config).robot_ids
    listener = _listener(ns, config)
    sim = _sim(ns, config)
    run = _start_run(ns, config, tmp_path / "run")
    wait_for(lambda: _moving(listener) >= 40, 120, "40 moving commands", what_else=run.stderr)
    world = json.loads((tmp_path / "run" / "pids.json").read_text())["world"]
    frozen = time.monotonic()
    os.kill(world, signal.SIGSTOP)
    try:
        assert run.wait(60) == 1
    finally:
        if run.proc.poll() is None:
            os.kill(world, signal.SIGKILL)
    error = next(line for line in run.lines if line.startswith("fleet run: error:"))
    assert error.startswith(f"fleet run: error: the world (pid {world}) stopped answering"), \
        run.stderr()
    assert "exited with code" not in error.split(";")[0], error
    _assert_stopped_within(listener, ids, frozen, FROZEN_STOP_S)
    _stop(sim.proc)
    _stop(listener.proc)
