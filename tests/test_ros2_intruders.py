"""The ROS 2 side is a trust boundary: a foreign node on a robot's odometry or command topic, a
body that does something else than it is told, odometry slower than the run's steps. Each
case is one the world used to run through to "completed" (rc 0) with nothing said. The
loopback namespaces, the simulator and the listener of `tests/test_ros2.py`; the foreign node
is `tests/ros2_intruder.py`."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, wait_for
from netns import why_not_available
from test_ros2 import _fleet, _run_over_ros2, _scenario_file, _sim, _stop, ns  # noqa: F401
from watched_run import WatchedRun
from ros2.node import ros2_missing
from ros2.trust import UNNAMED_GRACE_S

_NO_NETNS = why_not_available()
pytestmark = [
    pytest.mark.skipif(ros2_missing() is not None, reason=f"{ros2_missing()}"),
    pytest.mark.skipif(_NO_NETNS is not None, reason=f"{_NO_NETNS}"),
]

INTRUDER = ROOT / "tests" / "ros2_intruder.py"


def _intruder(ns, config: Path, *args: str) -> WatchedRun:  # noqa: F811
    """`tests/ros2_intruder.py CONFIG r1 ARGS...`, started (it says `publishing` once a
    subscriber has matched)."""
    return WatchedRun(ns.start([sys.executable, str(INTRUDER), str(config), "r1", *args],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))


def _kill(proc: subprocess.Popen) -> None:
    """The intruder ends at once: it owes nobody an orderly exit (a publisher with reliable
    QoS can sit in rclpy's shutdown long after SIGTERM)."""
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)


def _world(out: Path) -> dict:
    return json.loads((out / "stats" / "world.json").read_text())


@pytest.mark.parametrize("stamp", ["now", "2038", "1901-megabyte-frame", "lockstep-68-years"])
def test_a_foreign_odometry_publisher_loses_the_robot_naming_the_node(ns, tmp_path,
                                                                        stamp) -> None:
    """A node publishing r1's odometry at (2.5, 2.5), at 100 Hz, stamped now, in 2038, in 1901
    with a 1 MB frame name, or (lockstep) 68 years after the steps: its odometry is never used,
    r1 is lost (abort: the run's error names the topic and the node), and no step the run saved
    has r1 at the foreign pose."""
    config = _scenario_file(tmp_path, "paper-4-agents", duration=20.0)
    extra = {"now": [], "2038": ["2145916800"],     # the frame's megabyte at 10 Hz, not 100
             "1901-megabyte-frame": ["-2208988800", "1000000", "10"],
             "lockstep-68-years": ["2145916800"]}[stamp]    # lockstep stamps start at 1970
    lockstep = ["--lockstep"] if stamp.startswith("lockstep") else []
    sim = _sim(ns, config, *lockstep)
    sim.wait_for_line("robots of", "the simulator's start", timeout=120)   # the driver first
    run = WatchedRun(ns.start(_fleet("run", str(config), "--world", "ros2", *lockstep,
                                     "--out", str(tmp_path / "run"), "--quiet",
                                     "--no-figures", "--no-recording"),
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))
    intruder = _intruder(ns, config, "odometry", "2.5", "2.5", *extra)
    intruder.wait_for_line("^publishing", "the intruder's publisher", timeout=120)
    assert run.proc.wait(timeout=180) == 1
    wait_for(lambda: not run._reader.is_alive(), 10, "the run's stderr to end")
    _kill(intruder.proc)
    _stop(sim.proc)
    error = run.stderr()
    # named, or by its gid where megabyte messages kept discovery from naming the node within
    # the 2 s grace (seen under CI's load): the robot is lost either way
    named = "/intruder" in error or (stamp == "1901-megabyte-frame" and
                                     "a node not yet named (gid" in error)
    assert "r1 was lost" in error and "/r1/odom has more than one publisher" in error and \
        named, error
    with np.load(tmp_path / "run" / "trajectory.npz") as got:     # the steps it saved
        poses = got["pose"][:, 0, :2]
    assert (np.hypot(*(poses - 2.5).T) > 0.5).all()                  # never the foreign pose


def test_a_foreign_commander_in_realtime_loses_the_robot_and_the_simulator_ignores_it(
        ns, tmp_path) -> None:
    """A second publisher on r1's command topic (omega 1.5 at 100 Hz): the graph names it,
    r1 is lost with `continue` (the event says why) and `fleet ros2-sim`, which takes commands
    only from the fleet's nodes, never applied one of them."""
    config = _scenario_file(tmp_path, "paper-4-agents", duration=6.0,
                            on_robot_loss={"action": "continue"})
    sim = _sim(ns, config)
    intruder = _intruder(ns, config, "commands", "1.5")
    intruder.wait_for_line("^publishing", "the intruder's publisher", timeout=120)
    done = _run_over_ros2(ns, config, tmp_path / "run")
    assert done.returncode == 0, done.stderr
    _kill(intruder.proc)
    _stop(sim.proc)
    lost = [e for e in _world(tmp_path / "run")["events"] if e["event"] == "robot_lost"]
    assert [e["robot"] for e in lost] == ["r1"], lost
    assert "/r1/cmd_vel" in lost[0]["why"] and "/intruder" in lost[0]["why"], lost
    # found by a graph check (every 0.25 s), once the graph names the node or its grace ends
    assert lost[0]["t"] <= UNNAMED_GRACE_S + 1.0, lost
    assert _world(tmp_path / "run")["bodies"]["untrusted"] == {"r1": lost[0]["why"]}
    ignored = [line for line in sim.lines if "ignored" in line and "/intruder" in line]
    assert ignored and "/r1/cmd_vel" in ignored[0], sim.lines


def test_a_lockstep_intruder_answering_each_odometry_is_never_applied(ns, tmp_path) -> None:
    """Lockstep: a node answers each r1 odometry with a command of the same stamp (18 m/s).
    The simulator used to keep the first command of a stamp, the intruder's; now it applies
    the world's only (and says how many it ignored, from whom), and the world loses r1 naming
    the intruder."""
    config = _scenario_file(tmp_path, "paper-4-agents", duration=6.0)
    sim = _sim(ns, config, "--lockstep")
    intruder = _intruder(ns, config, "answer", "18")
    intruder.wait_for_line("^publishing", "the intruder's publisher", timeout=120)
    done = _run_over_ros2(ns, config, tmp_path / "run", "--lockstep")
    _kill(intruder.proc)
    _stop(sim.proc)
    assert done.returncode == 1, done.stderr
    assert "r1 was lost" in done.stderr and "/r1/cmd_vel" in done.stderr and \
        "/intruder" in done.stderr, done.stderr
    ignored = [line for line in sim.lines if "ignored" in line and "/intruder" in line]
    assert ignored and "/r1/cmd_vel" in ignored[0], sim.lines
    with np.load(tmp_path / "run" / "trajectory.npz") as got:   # the steps it saved, if any
        assert (np.abs(got["cmd_applied"][:, :, 0]) < 1.0).all()   # never the intruder's 18


def test_a_base_that_does_not_follow_its_commands_is_lost(ns, tmp_path) -> None:
    """r1's base saturates at 0.02 m/s (`fleet ros2-sim --cap-speed`): its odometry reports
    that speed where it was sent more; counted, and after `ros2.mismatch_lost_after` lost."""
    config = _scenario_file(tmp_path, "paper-4-agents", duration=10.0)
    sim = _sim(ns, config, "--cap-speed", "r1:0.02")
    done = _run_over_ros2(ns, config, tmp_path / "run")
    _stop(sim.proc)
    assert done.returncode == 1, done.stderr
    assert "r1 was lost: it reports (v, omega) = (0.02 m/s" in done.stderr, done.stderr
    bodies = _world(tmp_path / "run")["bodies"]
    assert bodies["velocity_mismatches"]["r1"] >= 0.5 / 0.025 - 2
    assert set(bodies["untrusted"]) == {"r1"}, bodies   # a late report of another is no loss


def test_odometry_slower_than_the_steps_is_named_in_the_summary(ns, tmp_path) -> None:
    """Odometry at 2 Hz against a 40 Hz run (the robots given the time not to be lost): the
    summary and stats/world.json name it with its rate."""
    config = _scenario_file(tmp_path, "paper-4-agents", duration=5.0,
                            ros2={"odometry_max_age": 1.0, "odometry_lost_after": 3.0})
    sim = _sim(ns, config, "--odometry-every", "20")
    out = tmp_path / "run"
    done = ns.run(_fleet("run", str(config), "--world", "ros2", "--out", str(out),
                         "--no-figures", "--no-recording"))
    _stop(sim.proc)
    assert done.returncode == 0, done.stderr
    slow = _world(out)["bodies"]["odometry_slow"]
    assert [s["robot"] for s in slow] == ["r1", "r2", "r3", "r4"], slow
    assert all(1.5 <= s["hz"] <= 2.5 and s["needed_hz"] == 40 for s in slow), slow
    line = next(line for line in done.stdout.splitlines() if "r1's odometry" in line)
    assert "/r1/odom came at" in line and "slower than the run's 40 Hz steps" in line, line
