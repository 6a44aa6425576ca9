"""The ROS 2 world (`fleet run --world ros2`) against `fleet ros2-sim`.

DDS discovery is multicast: every ROS 2 process of these tests runs inside a network namespace
that has only loopback, made and removed by the test, with a domain id of its own; nothing
leaves the machine. An independent subscriber (`tests/ros2_listener.py`) reads what the robots
are sent and what `--ros2-publish` sends."""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import CONFIGS, PAPER_CASES, ROOT, wait_for
from netns import why_not_available
from watched_run import WatchedRun
from engine.metrics import compute_metrics
from engine.runner import simulate
from protocol.scenario.loading import load_scenario
from ros2.node import ros2_missing

_NO_NETNS = why_not_available()
pytestmark = [
    pytest.mark.skipif(ros2_missing() is not None, reason=f"{ros2_missing()}"),
    pytest.mark.skipif(_NO_NETNS is not None, reason=f"{_NO_NETNS}"),
]

LISTENER = ROOT / "tests" / "ros2_listener.py"
RUN_TIMEOUT_S = 300


class LoopbackNamespace:
    """A network namespace with only loopback (up), and the processes started in it."""

    def __init__(self) -> None:
        self.name = f"flros{os.getpid() % 100000}-{random.randrange(10**6)}"
        self.domain_id = random.randrange(1, 100)
        self.started: list[subprocess.Popen] = []

    def __enter__(self) -> "LoopbackNamespace":
        subprocess.run(["ip", "netns", "add", self.name], check=True)
        subprocess.run(["ip", "-n", self.name, "link", "set", "lo", "up"], check=True)
        return self

    def env(self) -> dict[str, str]:
        return {**os.environ, "ROS_DOMAIN_ID": str(self.domain_id),
                "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}

    def start(self, argv: list[str], **popen) -> subprocess.Popen:
        proc = subprocess.Popen(["ip", "netns", "exec", self.name, *argv], cwd=ROOT,
                                env=self.env(), start_new_session=True, **popen)
        self.started.append(proc)
        return proc

    def run(self, argv: list[str], timeout: float = RUN_TIMEOUT_S) -> subprocess.CompletedProcess:
        return subprocess.run(["ip", "netns", "exec", self.name, *argv], cwd=ROOT,
                              env=self.env(), capture_output=True, text=True, timeout=timeout)

    def pids(self) -> list[str]:
        return subprocess.run(["ip", "netns", "pids", self.name], capture_output=True,
                              text=True).stdout.split()

    def __exit__(self, *exc: object) -> None:
        started = {str(proc.pid) for proc in self.started}
        try:        # what the started processes started themselves has a moment to leave
            wait_for(lambda: set(self.pids()) <= started, 15, "the run's processes to leave")
        except AssertionError:
            pass
        for proc in self.started:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
        for proc in self.started:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        left = self.pids()
        for pid in left:
            os.kill(int(pid), signal.SIGKILL)
        subprocess.run(["ip", "netns", "del", self.name], capture_output=True)
        assert not left, f"processes left in the namespace: {left}"


@pytest.fixture
def ns():
    with LoopbackNamespace() as namespace:
        yield namespace


def _fleet(*args: str) -> list[str]:
    return [sys.executable, "-m", "orchestrator.cli", *args]


def _scenario_file(tmp_path: Path, name: str, **changes) -> Path:
    data = yaml.safe_load((CONFIGS / f"{name}.yaml").read_text())
    data.update(changes)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _run_over_ros2(ns: LoopbackNamespace, config: Path, out: Path,
                   *extra: str) -> subprocess.CompletedProcess:
    """`fleet run CONFIG --world ros2 EXTRA...` into `out`, quiet, without figures or
    recording."""
    return ns.run(_fleet("run", str(config), "--world", "ros2", *extra, "--out", str(out),
                         "--quiet", "--no-figures", "--no-recording"))


def _sim(ns: LoopbackNamespace, config: Path, *args: str) -> WatchedRun:
    return WatchedRun(ns.start(_fleet("ros2-sim", str(config), "--quiet", *args),
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))


def _stop(proc: subprocess.Popen) -> None:
    os.killpg(proc.pid, signal.SIGTERM)
    proc.wait(timeout=30)


LOCKSTEP_SECONDS = {"paper-4-agents": 8.0, "paper-10-agents": 6.0, "paper-5-polygons": 20.0,
                    "paper-3-line": 8.0, "paper-3-circle": 8.0}
"""How much of each paper case the lockstep equality runs (paper-5-polygons whole: its
range finder, its polygons and the transitions all come within it)."""


@pytest.mark.parametrize("name", PAPER_CASES)
def test_a_lockstep_ros2_run_equals_fleet_sim(ns, tmp_path, name) -> None:
    """`fleet run --world ros2 --lockstep` against `fleet ros2-sim --lockstep`: the trajectory
    is `fleet sim`'s to 1e-9 (every pose crossed a quaternion both ways). The 3-robot line's
    robots have odometry from zero where they start (`odom_origin: start`) in namespaces of
    their own: the frames cancel out. The range-finder case senses with the world's range
    finder at the reported poses (`ros2.sensing: scenario`): a LaserScan's float32 ranges
    could not be equal to 1e-9 m."""
    ros2 = {"odom_origin": "start", "namespace": "/tb3_{id}"} if name == "paper-3-line" else \
        {"sensing": "scenario"} if name == "paper-5-polygons" else {}
    config = _scenario_file(tmp_path, name, duration=LOCKSTEP_SECONDS[name],
                            **({"ros2": ros2} if ros2 else {}))
    sim = _sim(ns, config, "--lockstep")
    done = _run_over_ros2(ns, config, tmp_path / "run", "--lockstep")
    assert done.returncode == 0, done.stderr
    _stop(sim.proc)
    reference = simulate(load_scenario(config)).arrays()
    with np.load(tmp_path / "run" / "trajectory.npz") as got:
        for key in ("pose", "alpha", "alpha_v", "alpha_dot", "cmd", "cmd_applied", "h",
                    "reference"):
            np.testing.assert_allclose(got[key], reference[key], rtol=0, atol=1e-9, err_msg=key)
    stats = json.loads((tmp_path / "run" / "stats" / "world.json").read_text())["bodies"]
    assert stats["backend"] == "ros2" and stats["odometry_rejected"] == {}
    assert stats["domain_id"] == ns.domain_id


@pytest.mark.parametrize("name, seconds", [("paper-4-agents", 60.0), ("paper-10-agents", 20.0)])
def test_a_realtime_ros2_run_converges_like_fleet_sim(ns, tmp_path, name, seconds) -> None:
    """Realtime at 40 Hz against `fleet ros2-sim`: no collision, and the formation's spread
    at the end within 5 mm of `fleet sim`'s (each run long enough for the formation to have
    formed: 11 mm and 5 mm in `fleet sim`)."""
    config = _scenario_file(tmp_path, name, duration=seconds)
    sim = _sim(ns, config)
    done = _run_over_ros2(ns, config, tmp_path / "run")
    assert done.returncode == 0, done.stderr
    _stop(sim.proc)
    s = load_scenario(config)
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["collisions"] == 0
    reference = compute_metrics(s, simulate(s).arrays(), 1.0)
    ours, theirs = metrics["final_formation_spread"], reference["final_formation_spread"]
    assert abs(ours - theirs) <= 0.005, (ours, theirs)
    # the ticks followed the odometry's phase (ros2.tick: odometry, the default)
    moved = json.loads((tmp_path / "run" / "stats" / "world.json").read_text())[
        "ticks_moved_earlier_ms"]
    assert moved != 0.0


def _listener(ns: LoopbackNamespace, config: Path) -> WatchedRun:
    listener = WatchedRun(ns.start([sys.executable, str(LISTENER), str(config), "commands"],
                                   stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True))
    listener.wait_for_line("^listening", "the listener's subscriptions", timeout=60)
    return listener


def _commands(listener: WatchedRun) -> list[dict]:
    return [json.loads(line) for line in listener.lines if line.startswith("{")]


ENDS = ["completed", "sigint", "sigterm", "orchestrator-killed", "robot-killed",
        "world-terminated"]


@pytest.mark.parametrize("end", ENDS)
def test_every_end_of_a_run_leaves_every_robot_a_zero_command(ns, tmp_path, end) -> None:
    """However a realtime ROS 2 run ends, every robot's last command is zero, sent within
    0.2 s of the end (its last step, or what the test did); and a zero again after it."""
    config = _scenario_file(tmp_path, "paper-4-agents",
                            duration=4.0 if end == "completed" else 120.0)
    s = load_scenario(config)
    listener = _listener(ns, config)
    sim = _sim(ns, config)
    run = WatchedRun(ns.start(_fleet("run", str(config), "--world", "ros2", "--out",
                                     str(tmp_path / "run"), "--no-figures", "--no-recording"),
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))
    if end == "completed":
        run.proc.wait(timeout=RUN_TIMEOUT_S)
        # each robot's end is its last moving command (the topics of different robots are
        # delivered in no common order: another robot's last may come after this one's zero)
        def ended_of(rid: str) -> float:
            return max(c["t"] for c in _commands(listener)
                       if c["robot"] == rid and c["v"] != 0.0)
    else:
        wait_for(lambda: sum(c["v"] != 0.0 for c in _commands(listener)) >= 40, 120,
                 "40 moving commands", what_else=run.stderr)
        pids = json.loads((tmp_path / "run" / "pids.json").read_text())
        signalled = time.monotonic()

        def ended_of(rid: str) -> float:
            return signalled
        if end == "sigint":             # Ctrl-C: the terminal signals the whole group
            os.killpg(run.proc.pid, signal.SIGINT)
        elif end == "sigterm":          # `ip netns exec` execs: this is the orchestrator
            os.kill(run.proc.pid, signal.SIGTERM)
        elif end == "orchestrator-killed":
            os.kill(run.proc.pid, signal.SIGKILL)
        elif end == "robot-killed":
            os.kill(pids["r2"], signal.SIGKILL)
        else:
            os.kill(pids["world"], signal.SIGTERM)
        run.proc.wait(timeout=60)
    def zeros_after_end(rid: str) -> list[dict]:
        return [c for c in _commands(listener) if c["robot"] == rid and c["t"] >= ended_of(rid)
                and c["v"] == 0.0 and c["omega"] == 0.0]
    # the run's processes are gone (its orchestrator waited for them): nothing more is sent
    wait_for(lambda: all(len(zeros_after_end(rid)) >= 2 for rid in s.robot_ids), 10,
             "two zero commands to every robot after the end",
             what_else=lambda: {rid: len(zeros_after_end(rid)) for rid in s.robot_ids})
    commands = _commands(listener)
    for rid in s.robot_ids:
        mine = [c for c in commands if c["robot"] == rid]
        assert mine[-1]["v"] == 0.0 and mine[-1]["omega"] == 0.0, (rid, mine[-3:])
        first_zero = zeros_after_end(rid)[0]
        assert first_zero["t"] - ended_of(rid) <= 0.2, (rid, first_zero["t"] - ended_of(rid))
    _stop(sim.proc)
    _stop(listener.proc)


@pytest.mark.parametrize("action", ["abort", "continue"])
def test_a_robot_whose_odometry_stops_is_lost(ns, tmp_path, action) -> None:
    """r2's odometry stops 3 s into the run: after `ros2.odometry_lost_after` it is lost, and
    the run follows `on_robot_loss` (abort: an error naming its topic; continue: on without
    it, its body stopped)."""
    config = _scenario_file(tmp_path, "paper-4-agents", duration=8.0,
                            on_robot_loss={"action": action},
                            ros2={"odometry_lost_after": 0.5})
    sim = _sim(ns, config, "--silence", "r2:3.0")
    done = _run_over_ros2(ns, config, tmp_path / "run")
    _stop(sim.proc)
    if action == "abort":
        assert done.returncode == 1
        assert "r2 was lost: no odometry on /r2/odom for 0.5 s" in done.stderr, done.stderr
        return
    assert done.returncode == 0, done.stderr
    world = json.loads((tmp_path / "run" / "stats" / "world.json").read_text())
    lost = [e for e in world["events"] if e["event"] == "robot_lost"]
    assert [e["robot"] for e in lost] == ["r2"]
    assert 3.0 <= lost[0]["t"] <= 3.0 + 0.5 + 0.5, lost
    with np.load(tmp_path / "run" / "trajectory.npz") as got:
        k = int(round(lost[0]["t"] / 0.025)) + 1
        assert not got["live"][k:, 1].any()
        np.testing.assert_array_equal(got["cmd_applied"][k:, 1], 0.0)


def test_a_robot_whose_odometry_comes_back_rejoins(ns, tmp_path) -> None:
    """r2's odometry stops 3 s into the run for 2 s: it is lost (its body stopped by the loss
    policy) and, its process being there all along, rejoins once its odometry is fresh again;
    from then on the world applies its controller's commands."""
    config = _scenario_file(tmp_path, "paper-4-agents", duration=10.0,
                            on_robot_loss={"action": "continue"},
                            ros2={"odometry_lost_after": 0.5})
    sim = _sim(ns, config, "--silence", "r2:3.0:2.0")
    done = _run_over_ros2(ns, config, tmp_path / "run")
    _stop(sim.proc)
    assert done.returncode == 0, done.stderr
    world = json.loads((tmp_path / "run" / "stats" / "world.json").read_text())
    changes = [(e["event"], e["robot"], e["step"]) for e in world["events"]
               if e["event"] in ("robot_lost", "robot_rejoined")]
    assert [c[:2] for c in changes] == [("robot_lost", "r2"), ("robot_rejoined", "r2")], changes
    lost, back = changes[0][2], changes[1][2]
    # silent for 2 s, of which 0.5 s before it counts as lost: out for about 1.5 s
    assert back - lost >= round(1.0 / 0.025), changes
    with np.load(tmp_path / "run" / "trajectory.npz") as got:
        live = got["live"][:, 1]
        assert not live[lost + 1:back].any() and live[back + 1:].all()
        np.testing.assert_array_equal(got["cmd_applied"][lost + 1:back, 1], 0.0)
        assert np.abs(got["cmd_applied"][back + 1:, 1]).max() > 0.01   # driven again
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["collisions"] == 0


def test_a_robot_whose_scans_stop_is_lost_not_driven_blind(ns, tmp_path) -> None:
    """Readings from the robots' own scans (`sensing.mode: range_finder`): tb3_1's scans stop
    2 s into the run while its odometry goes on; after `ros2.odometry_lost_after` it is lost
    (abort: the run ends naming its scan topic) instead of driving on without seeing."""
    config = _scenario_file(
        tmp_path, "turtlebot3-4", duration=12.0, on_robot_loss={"action": "abort"},
        sensing={"mode": "range_finder", "beams": 360, "max_range": 3.0},
        ros2={"odom_origin": "start", "namespace": "/{id}", "odometry_lost_after": 0.5})
    sim = _sim(ns, config, "--silence-scan", "tb3_1:2.0")
    done = _run_over_ros2(ns, config, tmp_path / "run")
    _stop(sim.proc)
    assert done.returncode == 1, done.stderr
    assert "tb3_1 was lost: no scan on /tb3_1/scan for 0.5 s" in done.stderr, done.stderr


def test_a_robot_without_odometry_stops_the_run_before_anything_moves(ns, tmp_path) -> None:
    """No `fleet ros2-sim`: the run ends at its start timeout, naming every silent topic, and
    no command was ever sent but the zeros."""
    config = _scenario_file(tmp_path, "paper-4-agents", duration=5.0)
    listener = _listener(ns, config)
    done = _run_over_ros2(ns, config, tmp_path / "run", "--start-timeout", "8")
    assert done.returncode == 1
    assert "no odometry on /r1/odom" in done.stderr and "/r4/odom" in done.stderr, done.stderr
    assert all(c["v"] == 0.0 and c["omega"] == 0.0 for c in _commands(listener))
    _stop(listener.proc)


def _reader(ns: LoopbackNamespace, config: Path) -> WatchedRun:
    reader = WatchedRun(ns.start([sys.executable, str(LISTENER), str(config), "fleet"],
                                 stdout=subprocess.PIPE,
                                 stderr=subprocess.DEVNULL, text=True))
    reader.wait_for_line("^listening", "the reader's subscriptions", timeout=60)
    return reader


def _latest(reader: WatchedRun) -> dict[str, dict]:
    """The newest message of each topic the reader heard."""
    latest: dict[str, dict] = {}
    for line in list(reader.lines):
        if line.startswith("{"):
            message = json.loads(line)
            latest[message["topic"]] = message
    return latest


def _wrapped(angle: float) -> float:
    return math.remainder(angle, 2 * math.pi)


def test_a_replay_published_on_ros2_is_read_back_as_recorded(ns, tmp_path) -> None:
    """`fleet replay --ros2-publish 10`: an independent subscriber reads every robot's final
    pose, control point and virtual agent as the trajectory has them, the reference path to
    its last point, and markers of every obstacle, body, security circle and edge, all in
    the scenario's frame."""
    config = _scenario_file(tmp_path, "paper-4-agents", duration=4.0)
    s = load_scenario(config)
    made = subprocess.run(_fleet("sim", str(config), "--out", str(tmp_path / "run"), "--quiet",
                                 "--no-figures", "--no-recording"), cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert made.returncode == 0, made.stderr
    reader = _reader(ns, config)
    done = ns.run(_fleet("replay", str(tmp_path / "run"), "--ros2-publish", "10"))
    assert done.returncode == 0, done.stderr
    with np.load(tmp_path / "run" / "trajectory.npz") as got:
        pose, alpha, alpha_v, reference = (got[k][-1] for k in ("pose", "alpha", "alpha_v",
                                                                "reference"))
    wait_for(lambda: all(f"/fleet/{rid}/virtual_agent" in _latest(reader)
                         for rid in s.robot_ids) and "/fleet/markers" in _latest(reader), 10,
             "every topic")
    latest = _latest(reader)
    for i, rid in enumerate(s.robot_ids):
        odom = latest[f"/fleet/{rid}/odom"]
        assert (odom["x"], odom["y"]) == pytest.approx(tuple(pose[i, :2]), abs=1e-12)
        assert _wrapped(odom["yaw"] - pose[i, 2]) == pytest.approx(0.0, abs=1e-12)
        cp, va = latest[f"/fleet/{rid}/control_point"], latest[f"/fleet/{rid}/virtual_agent"]
        assert (cp["x"], cp["y"]) == pytest.approx(tuple(alpha[i]), abs=1e-12)
        assert (va["x"], va["y"]) == pytest.approx(tuple(alpha_v[i]), abs=1e-12)
        assert odom["frame"] == cp["frame"] == "odom"
    path = latest["/fleet/reference"]
    assert path["last"] == pytest.approx(list(reference), abs=1e-12) and path["poses"] > 100
    markers = latest["/fleet/markers"]
    assert markers["count"] == {"obstacles": 1, "obstacle_security": 1, "robots": 4,
                                "robot_security": 4, "graph": 1}
    assert markers["graph_points"] == [2 * len(s.edges)] and markers["frames"] == ["odom"]
    _stop(reader.proc)


def test_a_fleet_run_publishes_its_steps_on_ros2_as_it_goes(ns, tmp_path) -> None:
    """`fleet run --ros2-publish` (the world's own bodies, lockstep paced at real time): the
    subscriber hears the markers and every robot's odometry while the run goes."""
    config = _scenario_file(tmp_path, "paper-10-agents", duration=3.0)
    s = load_scenario(config)
    reader = _reader(ns, config)
    done = ns.run(_fleet("run", str(config), "--ros2-publish", "--pace", "1", "--out",
                         str(tmp_path / "run"), "--quiet", "--no-figures", "--no-recording"))
    assert done.returncode == 0, done.stderr
    wait_for(lambda: "/fleet/markers" in _latest(reader), 10, "the markers")
    heard = [json.loads(line) for line in reader.lines if line.startswith("{")]
    views = [m for m in heard if m["topic"] == "/fleet/markers"]
    assert len(views) >= 20, len(views)          # 20 a second over 3 s, less what discovery took
    assert views[-1]["count"]["robots"] == len(s.robots) == 10
    assert {m["topic"] for m in heard} >= {f"/fleet/{rid}/odom" for rid in s.robot_ids}
    _stop(reader.proc)


def test_robots_avoid_what_their_own_scans_see(ns, tmp_path) -> None:
    """Robots with range finders (`sensing.mode: range_finder`) read their own LaserScans over
    ROS 2 (`ros2.sensing: scan` by default), which `fleet ros2-sim` then publishes: the
    readings come from each robot's scan alone (a column put on the leader's way early), and
    the leader avoids it without a contact."""
    config = _scenario_file(
        tmp_path, "turtlebot3-4", duration=12.0,
        obstacles=[{"kind": "circle", "center": [1.15, 0.6], "sigma": 0.35, "radius": 0.05}],
        sensing={"mode": "range_finder", "beams": 360, "max_range": 3.0},
        ros2={"odom_origin": "start", "namespace": "/{id}"})
    sim = _sim(ns, config)
    done = _run_over_ros2(ns, config, tmp_path / "run")
    assert done.returncode == 0, done.stderr
    _stop(sim.proc)
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    bodies = json.loads((tmp_path / "run" / "stats" / "world.json").read_text())["bodies"]
    assert metrics["collisions"] == 0
    assert "tb3_0" in metrics["avoidance_activated"], metrics["avoidance_activated"]
    steps = metrics["steps"] * 4
    assert bodies["scans"] >= steps / 2 and bodies["scan_stale"] <= steps / 20, bodies
