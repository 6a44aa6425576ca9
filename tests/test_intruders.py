"""Nothing hijacked: forged traffic against a live fleet is rejected, counted, never obeyed.

Two attackers. An outsider: a separate process on the machine that finds the fleet's listening
loopback ports, connects to every process and sends correctly encoded messages made with the
project's own encoder but not with the run's key. An insider: messages made with the run's key
(the orchestrator's own session holds it), so only the receivers' bounds and the nemesis' rules
stand between them and the loops. In both cases the run must equal `fleet sim` bit for bit."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from conftest import CONFIGS, ROOT
from watched_run import WatchedRun
from orchestrator.run.hold import HoldSwitch
from orchestrator.run.fleet_run import run_fleet
from engine.runner import simulate
from protocol.wire import keys
from protocol.wire.messages import Command, NemesisOp, Progress, Sense, State, encode
from protocol.scenario.loading import load_scenario


def _assert_equal_to_sim(scenario, out: Path) -> None:
    reference = simulate(scenario).arrays()
    with np.load(out / "trajectory.npz") as fleet:
        for key, expected in reference.items():
            if key == "robots":
                assert list(fleet[key]) == list(expected)
            else:
                np.testing.assert_array_equal(fleet[key], expected, err_msg=key)


def listening_endpoints(pids: list[int]) -> list[str]:
    """The TCP ports these processes listen on, as an attacker on the machine finds them:
    socket inodes in /proc/<pid>/fd matched against the LISTEN rows of /proc/net/tcp."""
    inodes = set()
    for pid in pids:
        fd_dir = Path(f"/proc/{pid}/fd")
        for fd in fd_dir.iterdir():
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
    ports = set()
    with open("/proc/net/tcp") as table:
        for line in table.readlines()[1:]:
            cols = line.split()
            if cols[3] == "0A" and cols[9] in inodes:
                ports.add(int(cols[1].split(":")[1], 16))
    return [f"tcp/127.0.0.1:{port}" for port in sorted(ports)]


def _auth_rejected(process_stats: dict, key: str) -> int:
    return process_stats.get("rejected", {}).get(key, {}).get("auth", 0)


def test_an_outsider_without_the_run_key_is_rejected_everywhere_and_changes_nothing(
        tmp_path) -> None:
    """The reviewer's attack on the old main: a command for r4 with step 10^9 (the world kept
    it and r4 spun in place), a state with a huge step (drove a robot off), a nemesis order to
    kill r2 (obeyed), one with a non-JSON detail (crashed the orchestrator), a stop (obeyed).
    Now every one is rejected as `auth` by the process it reached, and the run is unchanged."""
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", ["duration=20"])
    out = tmp_path / "run"
    intruder: list[subprocess.Popen] = []

    def attack(transport, run: str) -> None:
        pids = [pid for name, pid in json.loads((out / "pids.json").read_text()).items()]
        endpoints = listening_endpoints(pids)
        assert len(endpoints) >= len(s.robots) + 2          # every process listens
        argv = [sys.executable, str(ROOT / "tests" / "intruder.py"), "--run", run,
                "--robots", ",".join(s.robot_ids), "--steps", str(s.steps)]
        for endpoint in endpoints:
            argv += ["--connect", endpoint]
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True,
                                start_new_session=True)
        intruder.append(proc)
        assert proc.stdout.readline().strip() == "first round sent"   # connected, sending

    try:
        result = run_fleet(s, out, show_progress=False, before_start=attack)
    finally:
        for proc in intruder:
            proc.terminate()
    (proc,) = intruder
    stdout, _ = proc.communicate(timeout=10)
    sent = json.loads(stdout.strip().splitlines()[-1])
    _assert_equal_to_sim(s, out)
    run = result.stats["run"]
    procs = result.stats["processes"]
    orchestrator = result.stats["orchestrator"]
    assert orchestrator["nemesis"] == [] and orchestrator["nemesis_refused"] == []
    assert all(code == 0 for code in orchestrator["exit_codes"].values())
    victim, other, sensed = s.robot_ids[-1], s.robot_ids[0], s.robot_ids[1]
    reached = {
        keys.command(run, victim): [procs["world"]],
        keys.state(run, other): [procs[n] for n, _ in s.neighbours(other)],
        keys.sense(run, sensed): [procs[sensed]],
        keys.control(run): [procs[p] for p in (keys.WORLD, *s.robot_ids)],
        keys.progress(run): [result.stats["orchestrator_messages"]],
        keys.nemesis(run): [result.stats["orchestrator_messages"]],
    }
    for key, receivers in reached.items():
        assert sent[key] > 0
        for counters in receivers:
            rejected = _auth_rejected(counters, key)
            # everything that reached it was refused; it was reached at least by the first
            # round, which went out before the start
            assert 0 < rejected <= sent[key], (key, counters.get("rejected", {}).get(key))
            assert set(counters["rejected"][key]) == {"auth"}, counters["rejected"][key]


def test_a_captured_message_put_on_another_key_is_rejected_and_changes_nothing(
        tmp_path) -> None:
    """An outsider without the run key captures every message of a lockstep run and puts
    each again on every other key of its type (r1's sensing on r2's key, ...), and on its own
    key where its type has only one. Each message is bound to the key it was made for, and
    each control message and progress report is taken once: every replay is rejected and
    counted by reason (`auth` elsewhere, `duplicate` on its own key), and the run equals
    `fleet sim`. The run is held before step 200 until the outsider has replayed a sensing, a
    state and a command, so the replays meet a running fleet however fast it steps."""
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", ["duration=10"])
    out = tmp_path / "run"
    hold = HoldSwitch(at=200)
    replayer: list[WatchedRun] = []

    def listen(_transport, run: str) -> None:
        pids = [pid for pid in json.loads((out / "pids.json").read_text()).values()]
        argv = [sys.executable, str(ROOT / "tests" / "replayer.py"), "--run", run,
                "--robots", ",".join(s.robot_ids)]
        for endpoint in listening_endpoints(pids):
            argv += ["--connect", endpoint]
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, text=True,
                                start_new_session=True)
        replayer.append(WatchedRun(proc, proc.stdout))
        replayer[0].wait_for_line("^listening", "the replayer connected", 60)

    def release_once_replayed(_transport, _run: str) -> None:
        replayer[0].wait_for_line("^replayed every kind", "a replay of every kind", 60)
        hold.release()

    try:
        result = run_fleet(s, out, show_progress=False, before_start=listen,
                           after_start=release_once_replayed, hold=hold)
    finally:
        for watched in replayer:
            if watched.proc.poll() is None:
                watched.proc.terminate()
    (watched,) = replayer
    assert watched.wait(20) == 0
    put = json.loads(watched.lines[-1])
    _assert_equal_to_sim(s, out)
    run, procs = result.stats["run"], result.stats["processes"]
    for rid in s.robot_ids:
        receivers = {keys.sense(run, rid): [procs[rid]],
                     keys.state(run, rid): [procs[n] for n, _ in s.neighbours(rid)],
                     keys.command(run, rid): [procs[keys.WORLD]]}
        for key, taken_by in receivers.items():
            assert put[key] > 0, key
            for counters in taken_by:
                rejected = counters["rejected"][key]
                assert set(rejected) == {"auth"} and 0 < rejected["auth"] <= put[key], \
                    (key, rejected)
    for process in (keys.WORLD, *s.robot_ids):     # each control message once, in order
        rejected = procs[process]["rejected"][keys.control(run)]
        assert set(rejected) == {"duplicate"} and 0 < rejected["duplicate"] <= \
            put[keys.control(run)], (process, rejected)
    own = result.stats["orchestrator_messages"]["rejected"]
    assert set(own[keys.progress(run)]) == {"duplicate"}, own[keys.progress(run)]
    for key, reasons in own.items():         # statistics replayed under another's name
        if "/stats/" in key:
            assert set(reasons) == {"auth"}, (key, reasons)
    assert all(code == 0 for code in result.stats["orchestrator"]["exit_codes"].values())


def test_an_insider_with_the_key_meets_the_bounds_and_the_nemesis_rules(tmp_path) -> None:
    """Made with the run's key and sent from the orchestrator's own session (connected to
    every process): what no honest sender can send now is rejected by reason and counted
    exactly; a nemesis order the scenario does not schedule is refused, never carried out:
    one for an event it has not, one for its scheduled kill at another step, one that is not
    an action, one from a robot (its sender is not the world's), and the old way of asking (a
    progress report with status `nemesis`). The scheduled kill is carried out, once."""
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", [
        "duration=20", "on_robot_loss.action=continue",
        "process_events=[{action: kill, robot: r3, at: 19}]"])
    victim, other = s.robot_ids[-1], s.robot_ids[0]
    steps = s.steps

    def forge(transport, run: str) -> None:
        key, now = transport.key, time.time()

        def put(k: str, msg) -> None:
            transport.session.put(k, encode(msg, key, k))

        for step, rnd in ((10 ** 9, 1), (-1, 1), (5, 2)):          # outside the run
            put(keys.command(run, victim), Command(victim, 1, now, step, rnd, 0.0, 3.0,
                                                   (0.0, 0.0), 0.0, 0.0, (0.0, 0.0), [], []))
            put(keys.state(run, other), State(other, 1, now, step, rnd, (50.0, 50.0),
                                              (5.0, 5.0), 0.0))
        put(keys.command(run, victim), Command(victim, 1, now, steps - 1, 1, 0.0, 3.0,
                                               (0.0, 0.0), 0.0, 0.0, (0.0, 0.0), [], []))
        put(keys.state(run, other), State(other, 1, now, steps - 1, 1, (50.0, 50.0),
                                          (5.0, 5.0), 0.0))
        put(keys.sense(run, victim), Sense(keys.WORLD, 1, now, steps - 1, 0.0, (9.0, 9.0, 0.0),
                                           (0.1, 0.0), True, 0.5, True, []))
        put(keys.nemesis(run), NemesisOp(keys.WORLD, 1, now, 3, 1, "kill", "r2"))
        put(keys.nemesis(run), NemesisOp(keys.WORLD, 2, now, 3, 0, "kill", "r3"))
        put(keys.nemesis(run), NemesisOp(keys.WORLD, 3, now, 3, 0, "explode", "r3"))
        put(keys.nemesis(run), NemesisOp("r2", 1, now, 760, 0, "kill", "r3"))
        put(keys.progress(run), Progress(keys.WORLD, 1, now, 3, steps, "nemesis",
                                         json.dumps({"action": "kill", "robot": "r2"})))
        put(keys.progress(run), Progress(keys.WORLD, 3, now, 3, steps, "finished", ""))
        put(keys.progress(run), Progress(keys.WORLD, 4, now, 10 ** 6, steps, "running", ""))

    result = run_fleet(s, tmp_path / "run", show_progress=False, after_start=forge)
    _assert_equal_to_sim(s, tmp_path / "run")
    run, procs = result.stats["run"], result.stats["processes"]
    orchestrator = result.stats["orchestrator"]
    assert all(code == 0 for name, code in orchestrator["exit_codes"].items() if name != "r3")
    # only the scheduled kill, once, at its step (760), by the world's request
    assert [(n["event"], n["robot"], n["step"]) for n in orchestrator["nemesis"]] == [
        ("kill", "r3", 760)]
    assert orchestrator["killed"] == ["r3"]
    assert sorted(r["reason"] for r in orchestrator["nemesis_refused"]) == [
        "malformed", "unscheduled", "unscheduled"]
    assert procs["world"]["events"][0] == {"step": 760, "t": 19.0, "event": "robot_lost",
                                           "robot": "r3"}
    nemesis = result.stats["orchestrator_messages"]["rejected"][keys.nemesis(run)]
    assert nemesis == {"unscheduled": 2, "malformed": 1, "sender": 1}, nemesis
    history = [json.loads(line) for line in open(tmp_path / "run" / "history.jsonl")]
    assert [h["reason"] for h in history if h["event"] == "nemesis_refused"] == [
        "unscheduled", "unscheduled", "malformed"]
    assert [(h["type"], h["robot"], h["step"]) for h in history if h["event"] == "nemesis"] \
        == [("invoke", "r3", 760), ("ok", "r3", 760)]
    world_cmd = procs["world"]["rejected"][keys.command(run, victim)]
    assert world_cmd == {"out_of_range": 3, "ahead": 1}, world_cmd
    for neighbour, _ in s.neighbours(other):
        at = procs[neighbour]["rejected"][keys.state(run, other)]
        assert at == {"out_of_range": 3, "ahead": 1}, (neighbour, at)
    assert procs[victim]["rejected"][keys.sense(run, victim)] == {"ahead": 1}
    progress = result.stats["orchestrator_messages"]["rejected"][keys.progress(run)]
    assert progress == {"unexpected": 2, "out_of_range": 1}, progress
    assert math.isclose(result.metrics["steps"], steps)


def test_realtime_receivers_bound_steps_by_the_clock(tmp_path) -> None:
    """Realtime keeps the latest value: there a forged far-ahead step used to pin a robot's
    command for the rest of the run. Now it is refused as ahead of the clock, and the robots
    keep being driven by their own commands."""
    s = load_scenario(CONFIGS / "paper-3-line.yaml", ["duration=3"])
    victim = s.robot_ids[-1]

    def forge(transport, run: str) -> None:
        now = time.time()
        for step in (s.steps - 1, s.steps // 2):
            where = keys.command(run, victim)
            transport.session.put(where, encode(Command(
                victim, 1, now, step, 1, 0.0, 3.0, (0.0, 0.0), 0.0, 0.0, (0.0, 0.0), [], []),
                transport.key, where))

    result = run_fleet(s, tmp_path / "run", realtime=True, show_progress=False,
                       after_start=forge)
    run = result.stats["run"]
    assert result.stats["processes"]["world"]["rejected"][keys.command(run, victim)].get(
        "ahead") == 2
    with np.load(tmp_path / "run" / "trajectory.npz") as fleet:
        omega = fleet["cmd"][:, list(s.robot_ids).index(victim), 1]
    assert not np.any(omega == 3.0)         # the forged turn rate was never applied
