"""The robot launcher: robots forked from one pre-imported process are processes of their own,
exactly as spawned ones (process group, log, run key on standard input, exit codes), and none
outlives the launcher. That a forked fleet computes what `fleet sim` does is held by the fleet
tests, which all run through it."""

from __future__ import annotations

import os
import signal
import time

from conftest import CONFIGS, wait_for
from orchestrator.run.processes import free_ports
from protocol.shell import process_state
from orchestrator.run.launcher import RobotLauncher
from protocol.wire.messages import new_run_key



def _robot_args(port: int) -> list[str]:
    return ["--run", "launchertest", "--start-timeout", "30", "--scenario",
            str(CONFIGS / "paper-4-agents.yaml"), "--id", "r1",
            "--listen", f"tcp/127.0.0.1:{port}"]


def test_a_forked_robot_is_a_process_of_its_own_with_its_log_key_and_exit_code(tmp_path) -> None:
    launcher = RobotLauncher(tmp_path / "launcher.log")
    try:
        port, = free_ports(1)
        # bad arguments: argparse's exit code and message, in the robot's own log
        bad = launcher.spawn("r9", ["--run", "launchertest"], tmp_path / "r9.log", new_run_key())
        assert bad.wait(30) == 2
        assert "the following arguments are required: --id" in (tmp_path / "r9.log").read_text()
        # the key travels on standard input: a robot handed a malformed one says so
        keyless = launcher.spawn("r8", _robot_args(port), tmp_path / "r8.log", b"short")
        assert keyless.wait(30) == 2
        assert "no run key on standard input" in (tmp_path / "r8.log").read_text()

        robot = launcher.spawn("r1", _robot_args(port), tmp_path / "r1.log", new_run_key())
        assert robot.poll() is None and robot.state() in ("R", "S")
        assert os.getpgid(robot.pid) == robot.pid            # its own group
        assert os.getsid(robot.pid) == os.getsid(0)          # the orchestrator's session
        with open(f"/proc/{robot.pid}/stat") as f:
            assert int(f.read().rsplit(")", 1)[1].split()[1]) == launcher.pid    # its parent
        robot.send_signal(signal.SIGSTOP)
        wait_for(lambda: robot.state() == "T", 5, "stopped")
        robot.send_signal(signal.SIGCONT)
        robot.send_signal(signal.SIGKILL)
        assert robot.wait(10) == -signal.SIGKILL
        assert robot.state() is None
    finally:
        launcher.close()
    assert launcher.popen.returncode == 0


def test_no_forked_robot_outlives_its_launcher(tmp_path) -> None:
    """Closed by the orchestrator, or SIGKILLed: every robot it forked is gone within 2 s."""
    for end in ("close", "SIGKILL"):
        launcher = RobotLauncher(tmp_path / f"launcher-{end}.log")
        try:
            ports = free_ports(2)
            robots = [launcher.spawn(f"r{i}", _robot_args(port), tmp_path / f"{end}-{i}.log",
                                     new_run_key()) for i, port in enumerate(ports)]
            assert all(r.poll() is None for r in robots)
            ended = time.monotonic()
            if end == "close":
                launcher.close()
            else:
                os.kill(launcher.pid, signal.SIGKILL)
                launcher.popen.wait(5)
            wait_for(lambda: all(process_state(r.pid) in (None, "Z") for r in robots), 5,
                      f"every robot gone after the launcher's {end}")
            assert time.monotonic() - ended < 2.0 + 0.5         # 0.5 s of polling slack
        finally:
            launcher.close()
            for r in robots:
                r.send_signal(signal.SIGKILL)


def test_spawns_asked_for_together_are_answered_each_with_its_own_robot(tmp_path) -> None:
    """The orchestrator asks for every robot before reading any answer: each handle gets the
    pid of its own request, even under one name (a restarted robot's), and each robot of the
    batch runs what it was asked (its own arguments, its own log)."""
    launcher = RobotLauncher(tmp_path / "launcher.log")
    try:
        port, = free_ports(1)
        asked = [("r9", ["--help"], "a"), ("r9", ["--run", "launchertest"], "b"),
                 ("r8", _robot_args(port), "c")]
        handles = [launcher.spawn(name, argv, tmp_path / f"{log}.log",
                                  b"short" if name == "r8" else new_run_key())
                   for name, argv, log in asked]
        assert all(h.forked is None for h in handles)      # nothing read yet
        assert handles[2].pid != handles[1].pid != handles[0].pid != handles[2].pid
        assert [h.wait(30) for h in handles] == [0, 2, 2]     # each its own robot's code
        assert "usage:" in (tmp_path / "a.log").read_text()
        assert "the following arguments are required: --id" in (tmp_path / "b.log").read_text()
        assert "no run key on standard input" in (tmp_path / "c.log").read_text()
    finally:
        launcher.close()
    assert launcher.popen.returncode == 0
