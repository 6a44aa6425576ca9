"""The fleet of processes: equality with the reference run, teardown, failures.

Every test runs its fleet on loopback with free ports picked by the orchestrator, multicast
scouting off, and checks by pid that nothing it started is left."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import CONFIGS, ROOT, wait_for
from watched_run import RELEASED_LINE, WatchedRun
from orchestrator.run.outcome import FleetError
from orchestrator.run.stats import cpu_bound_hint, realtime_summary
from orchestrator.run.fleet_run import run_fleet
from engine.runner import simulate
from protocol.scenario.loading import load_scenario


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:   # a zombie is not a live process; reap it if it is our child
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False



def _pids(out: Path) -> dict[str, int]:
    return json.loads((out / "pids.json").read_text())


def _assert_equal_to_sim(scenario, out: Path) -> None:
    reference = simulate(scenario).arrays()
    with np.load(out / "trajectory.npz") as fleet:
        assert sorted(fleet.files) == sorted(reference)
        for key, expected in reference.items():
            got = fleet[key]
            assert got.shape == expected.shape, key
            if key == "robots":
                assert list(got) == list(expected)
            else:
                np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9, err_msg=key)


@pytest.mark.parametrize("name, overrides", [
    ("paper-3-line", []),
    ("paper-4-agents", ["duration=15"]),
    ("paper-4-agents", ["duration=2", "controller.neighbour_velocity=exact",
                        "controller.exact_tolerance=1e-6"]),   # ~25 rounds a step, not ~43
    ("paper-4-agents", ["duration=4", "dt=0.05", "limits.v_max=0.2", "limits.omega_max=0.5"]),
], ids=["3-line", "4-agents-15s", "4-agents-exact", "4-agents-limits"])
def test_lockstep_fleet_equals_the_reference_run(tmp_path, name, overrides) -> None:
    s = load_scenario(CONFIGS / f"{name}.yaml", overrides)
    result = run_fleet(s, tmp_path / "run", show_progress=False)
    _assert_equal_to_sim(s, tmp_path / "run")
    assert result.metrics["engine"] == "fleet-lockstep"
    assert result.stats["missing"] == []
    assert all(row["rejected"] == 0 for row in result.stats["links"])
    # the world's step by phase (world/step_phases.py): each timed, the work within the wall
    world = result.stats["processes"]["world"]
    phases = world["timing"]["phases_us_per_step"]
    assert set(phases) == {"faults", "sense", "publish", "receive", "admit", "record", "apply",
                           "sinks", "waiting"}
    assert all(phases[name] > 0 for name in ("sense", "publish", "receive", "record")), phases
    work_s = sum(v for name, v in phases.items() if name != "waiting") * world["steps"] / 1e6
    assert 0 < work_s < world["wall_s"]
    # every state a robot published reached each of its neighbours
    for row in result.stats["links"]:
        if row["key"].endswith("/state"):
            assert row["received"] == row["sent"], row
    for pid in _pids(tmp_path / "run").values():
        if pid != os.getpid():
            assert not _alive(pid)


HELD_AT = 100
"""The step the runs that race something against a run are held before (of 8000)."""


def _start_fleet(tmp_path: Path, *extra: str, config: Path = CONFIGS / "paper-4-agents.yaml"
                 ) -> tuple[WatchedRun, Path]:
    """The 4-agent fleet, held before step HELD_AT (the world waits there, every robot waits
    for its sensing) until the test releases it: whatever the test does next meets a run in
    the middle, however fast the machine steps."""
    out = tmp_path / "run"
    run = WatchedRun(subprocess.Popen(
        [sys.executable, "-m", "orchestrator.cli", "run", str(config),
         "--out", str(out), "--quiet", "--hold-at", str(HELD_AT), *extra], cwd=ROOT,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True))
    try:
        assert run.wait_held(60) == HELD_AT
    except AssertionError:
        run.kill()
        raise
    return run, out


def test_a_held_run_waits_between_steps_and_equals_the_reference(tmp_path) -> None:
    """Held before step 100, the world does no step and says so; SIGUSR1 releases it, holds it
    again before a later step and releases it; the run is the reference bit for bit. A
    realtime run cannot be held (refused with one line). The first 20 s of the 4-agent case
    (800 steps): what holds and releases do cannot depend on how long the run goes on."""
    data = yaml.safe_load((CONFIGS / "paper-4-agents.yaml").read_text())
    data["duration"] = 20.0
    config = tmp_path / "paper-4-agents-20s.yaml"
    config.write_text(yaml.safe_dump(data))
    run, out = _start_fleet(tmp_path, "--no-recording", "--no-figures", config=config)
    try:
        world_log = out / "logs" / "world.log"
        wait_for(lambda: "world: held before step 100" in world_log.read_text(), 10,
                  "the world's word that it holds")
        assert run.proc.poll() is None and not (out / "trajectory.npz").exists()
        run.release()
        assert int(run.wait_for_line(RELEASED_LINE, "the release").group(1)) == HELD_AT
        since = run.mark()
        run.release()                       # held again, before whatever step comes next
        again = run.wait_held(since=since)
        assert HELD_AT <= again < 800
        run.release()
        assert run.wait(120) == 0, run.stderr()
    finally:
        run.kill()
    assert f"released at step {again}" in run.stderr()
    _assert_equal_to_sim(load_scenario(config), out)
    refused = subprocess.run([sys.executable, "-m", "orchestrator.cli", "run",
                              str(CONFIGS / "paper-3-line.yaml"), "--realtime", "--hold",
                              "--out", str(tmp_path / "rt")], cwd=ROOT, capture_output=True,
                             text=True, timeout=60)
    assert refused.returncode == 2 and "a realtime run follows the wall clock" in \
        refused.stderr, refused.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_interrupt_stops_every_process_within_2_s(tmp_path, sig) -> None:
    run, out = _start_fleet(tmp_path)
    pids = _pids(out)
    assert len(pids) == 7                       # orchestrator, world, launcher, 4 robots
    sent = time.monotonic()
    run.proc.send_signal(sig)
    try:
        code = run.wait(timeout=5)
    finally:
        run.kill()
    wait_for(lambda: not any(_alive(p) for p in pids.values()), 3, "every process to exit")
    assert time.monotonic() - sent < 2.0 + 0.5   # 0.5 s of polling slack in this test
    assert code == 130
    assert "interrupted; every process was stopped" in run.stderr()
    status = json.loads((out / "status.json").read_text())
    assert (status["status"], status["steps_done"]) == ("interrupted", HELD_AT)


def test_a_killed_robot_is_reported_and_the_run_ends(tmp_path) -> None:
    run, out = _start_fleet(tmp_path)
    pids = _pids(out)
    os.kill(pids["r2"], signal.SIGKILL)
    run.release()
    try:
        code = run.wait(timeout=20)
    finally:
        run.kill()
    stderr = run.stderr()
    assert code == 1
    assert "robot r2" in stderr and "SIGKILL" in stderr, stderr
    wait_for(lambda: not any(_alive(p) for p in pids.values()), 3, "every process to exit")


def test_run_config_error_is_the_same_clear_message(tmp_path) -> None:
    args = [str(CONFIGS / "paper-4-agents.yaml"), "--set", "graph.edges=[[r1, r2], [r3, r4]]"]
    outs = [subprocess.run([sys.executable, "-m", "orchestrator.cli", cmd, *args, "--out",
                            str(tmp_path / cmd)], cwd=ROOT, capture_output=True, text=True,
                           timeout=60) for cmd in ("sim", "run")]
    for result in outs:
        assert result.returncode == 2 and "Traceback" not in result.stderr
    messages = [r.stderr.split("error: ", 1)[1] for r in outs]
    assert messages[0] == messages[1]
    assert "graph.edges: the communication graph is disconnected" in messages[0]
    assert not (tmp_path / "run" / "pids.json").exists()


def test_fleet_error_names_a_robot_that_cannot_start(tmp_path) -> None:
    """A robot process that dies before the start (here: its id is not in the scenario file it
    is given) ends the run with an error naming it, and nothing is left running."""
    s = load_scenario(CONFIGS / "paper-3-line.yaml", ["duration=1"])

    class BrokenHost:
        name = "broken"

        def __init__(self) -> None:
            from orchestrator.run.processes import LocalHost
            self.local = LocalHost()

        def reserve(self, run, names):
            return self.local.reserve(run, names)

        def spawn(self, spec, log_path, key):
            from orchestrator.run.processes import spawn_process
            from orchestrator.run.process_spec import command_line
            argv = command_line(spec)
            if spec.name == "r3":
                argv = [a if a != "r3" else "r9" for a in argv]
            return spawn_process(spec.name, argv, log_path, key)

    with pytest.raises(FleetError, match=r"robot r3 \(pid \d+\) exited with code 2"):
        run_fleet(s, tmp_path / "run", host=BrokenHost(), show_progress=False)
    for pid in _pids(tmp_path / "run").values():
        if pid != os.getpid():
            assert not _alive(pid)


def test_realtime_run_tracks_the_reference_and_reports_its_health(tmp_path) -> None:
    """Realtime is not deterministic, but with commands mostly on time it stays close to the
    lockstep result; the run reports missed periods and message ages."""
    s = load_scenario(CONFIGS / "paper-3-line.yaml", ["duration=3"])
    result = run_fleet(s, tmp_path / "run", realtime=True, show_progress=False)
    m = result.metrics
    assert m["engine"] == "fleet-realtime" and m["steps"] == s.steps
    assert 0.0 <= m["missed_period_fraction"] <= 1.0
    assert m["message_age_ms_p50_max"] is not None and m["message_age_ms_p50_max"] > 0
    # 3 robots at 40 Hz keep a small part of the machine busy, never more than it has
    assert m["cpu_cores"] == len(os.sched_getaffinity(0))
    assert m["machine_busy"] is None or 0.0 < m["machine_busy"] <= 1.0
    assert 0.0 < m["cpu_cores_used"] < m["cpu_cores"]
    reference = simulate(s).arrays()
    with np.load(tmp_path / "run" / "trajectory.npz") as fleet:
        gap = np.abs(fleet["pose"][..., :2] - reference["pose"][..., :2]).max()
    assert gap < 0.05


def test_a_realtime_run_is_told_when_the_cores_are_its_limit() -> None:
    """The cores a run kept busy are its processes' loop CPU and the routers' over the world's
    wall time; a run that missed periods with most of them busy is told the cores are the
    limit, and no other run is."""
    s = load_scenario(CONFIGS / "paper-3-line.yaml", ["duration=1"])
    procs = {"r1": {"loop_cpu_s": 2.0}, "r2": {"loop_cpu_s": 3.0}, "r3": {"loop_cpu_s": 1.5},
             "world": {"loop_cpu_s": 0.5, "wall_s": 4.0, "missed_commands": 60}}
    stats = {"processes": procs, "routers": {"local": {"cpu_s": 1.0}}}
    m = realtime_summary(stats, s, cores=2)
    assert m["cpu_cores_used"] == pytest.approx(2.0) and m["cpu_cores"] == 2
    assert m["missed_period_fraction"] == pytest.approx(60 / (s.steps * 3))
    assert "cpu_cores_used" not in realtime_summary(stats, s)      # processes elsewhere
    hint = cpu_bound_hint(m)
    assert hint is not None and "2.00 of this machine's 2 cores" in hint
    assert cpu_bound_hint({**m, "cpu_cores_used": 1.6}) is None              # room left
    assert cpu_bound_hint({**m, "missed_period_fraction": 0.005}) is None    # kept its clock
    assert cpu_bound_hint({k: v for k, v in m.items() if k != "cpu_cores"}) is None
    # the run's processes had room, but other work kept the machine busy
    stats["orchestrator"] = {"machine_busy": 0.97}
    m = {**realtime_summary(stats, s, cores=2), "cpu_cores_used": 0.93}
    assert m["machine_busy"] == 0.97
    assert "97 % busy" in cpu_bound_hint(m) and "other work" in cpu_bound_hint(m)
    assert cpu_bound_hint({**m, "machine_busy": 0.6}) is None


def test_the_machines_busy_share_comes_from_its_cpu_times(tmp_path) -> None:
    """/proc/stat's first line: user nice system idle iowait irq softirq steal; idle and I/O
    wait are not busy, steal is (the machine's processes could not have it)."""
    from protocol.shell import busy_fraction, machine_cpu_times
    stat = tmp_path / "stat"
    stat.write_text("cpu  100 0 50 800 40 5 5 0 0 0\ncpu0 1 2 3 4 5 6 7 8 9 10\n")
    before = machine_cpu_times(str(stat))
    assert before == (160, 1000)
    stat.write_text("cpu  400 0 150 900 40 5 5 100 0 0\n")
    after = machine_cpu_times(str(stat))
    assert after == (660, 1600)
    assert busy_fraction(before, after) == pytest.approx(500 / 600)
    assert busy_fraction(after, after) is None and busy_fraction(None, after) is None
    assert machine_cpu_times(str(tmp_path / "none")) is None
    here = machine_cpu_times()
    assert here is not None and 0 <= here[0] <= here[1]


FAULTS = ("faults=[{model: loss, probability: 0.25, kinds: [state]}, "
          "{model: bursty_loss, p: 0.05, r: 0.3, kinds: [cmd], senders: [r2]}, "
          "{model: latency, latency_ms: 60, jitter_ms: 30, kinds: [state], start: 1.0}, "
          "{model: stale_velocity, steps: 4, receivers: [r3]}]")


def test_lockstep_fleet_with_network_faults_equals_the_reference_run(tmp_path) -> None:
    s = load_scenario(CONFIGS / "paper-3-line.yaml", ["duration=6", FAULTS])
    result = run_fleet(s, tmp_path / "run", show_progress=False)
    _assert_equal_to_sim(s, tmp_path / "run")
    counts = [p["faults_on_received"] for name, p in result.stats["processes"].items()
              if name != "world"]
    assert sum(c["dropped"] for c in counts) > 0 and sum(c["delayed"] for c in counts) > 0
    assert sum(c["stale_velocity"] for c in counts) > 0
    assert result.stats["processes"]["world"]["commands_held_by_faults"] > 0
    # ...and the faults changed the run
    clean = simulate(load_scenario(CONFIGS / "paper-3-line.yaml", ["duration=6"])).arrays()
    with np.load(tmp_path / "run" / "trajectory.npz") as fleet:
        assert np.abs(fleet["pose"] - clean["pose"]).max() > 1e-3


SENSING_FAULTS = ("faults=[{model: loss, probability: 0.3, kinds: [sense]}, "
                  "{model: latency, latency_ms: 50, kinds: [sense], start: 2.0}, "
                  "{model: sensor, noise_std_m: 0.05, dropout_probability: 0.2}, "
                  "{model: corruption, probability: 0.1, kinds: [state, sense, cmd]}]")


def test_lockstep_fleet_with_sensing_faults_and_corruption_equals_the_reference_run(
        tmp_path) -> None:
    """Robots measure with stale sensing (lost, late), noisy and dropped-out readings; bit
    flips on every link are caught by the decoder, counted, and lost like drops."""
    s = load_scenario(CONFIGS / "paper-3-line.yaml", ["duration=6", SENSING_FAULTS])
    result = run_fleet(s, tmp_path / "run", show_progress=False)
    _assert_equal_to_sim(s, tmp_path / "run")
    procs = result.stats["processes"]
    for rid in s.robot_ids:
        f = procs[rid]["faults_on_received"]
        assert f["sense_stale"] > 0.3 * s.steps            # loss 0.3, then 2 steps late
        assert 0.1 * s.steps < f["sensor_dropout"] < 0.3 * s.steps
        checksum = sum(r.get("checksum", 0) for r in procs[rid]["rejected"].values())
        assert checksum == f["corrupted"] > 0               # every flip rejected, and counted
    world = procs["world"]
    assert sum(r.get("checksum", 0) for r in world["rejected"].values()) == \
        world["commands_corrupted"] > 0
    assert all(code == 0 for code in result.stats["orchestrator"]["exit_codes"].values())
    clean = simulate(load_scenario(CONFIGS / "paper-3-line.yaml", ["duration=6"])).arrays()
    with np.load(tmp_path / "run" / "trajectory.npz") as fleet:
        assert np.abs(fleet["pose"] - clean["pose"]).max() > 1e-3


def test_forged_and_garbage_payloads_are_rejected_and_counted_in_a_run(tmp_path) -> None:
    """An intruder on the orchestrator's session (every process is connected to it) sends
    garbage and forged messages onto a robot's sensing, a robot's state and a command key."""
    import msgpack

    from protocol.wire import keys
    from protocol.wire.messages import State, encode, seal
    s = load_scenario(CONFIGS / "paper-3-line.yaml", ["duration=6"])
    sent = {"malformed": 3, "checksum": 2, "version": 1, "non_finite": 1}

    def payloads(key: bytes, where: str) -> dict[str, list[bytes]]:
        """Made with the run's key (the orchestrator's session has it) for the key expression
        they go on: only the decoder's field checks stand between these and the loops."""
        state = State("r1", 1, 0.0, 3, 1, (0.0,) * 2, (0.0,) * 2, 0.0)
        forged_state = msgpack.unpackb(encode(state, key, where)[:-20])
        return {
            "malformed": [b"", b"\xc1\xc1", seal(b"\xc1garbage", key, where)],
            # the CRC's last byte changed (flipped: a byte set to 0 is no change at all when
            # it was 0, which the run id in the tag makes it for one run in 256)
            "checksum": [b"garbage" * 5, (lambda raw: raw[:-1] + bytes([raw[-1] ^ 0xFF]))(
                encode(state, key, where))],
            "version": [seal(msgpack.packb({**forged_state, "version": 1}), key, where)],
            "non_finite": [seal(msgpack.packb({**forged_state, "h": math.inf}), key, where)],
        }

    def intrude(transport, run: str) -> None:
        for where in (keys.sense(run, "r2"), keys.state(run, "r1"), keys.command(run, "r3")):
            made = payloads(transport.key, where)
            assert {reason: len(batch) for reason, batch in made.items()} == sent
            for batch in made.values():
                for payload in batch:
                    transport.session.put(where, payload)

    result = run_fleet(s, tmp_path / "run", show_progress=False, after_start=intrude)
    _assert_equal_to_sim(s, tmp_path / "run")
    procs, run = result.stats["processes"], result.stats["run"]
    r2_sense = procs["r2"]["rejected"][keys.sense(run, "r2")]
    r1_state_at_r2 = procs["r2"]["rejected"][keys.state(run, "r1")]
    r3_cmd = procs["world"]["rejected"][keys.command(run, "r3")]
    for counted in (r2_sense, r1_state_at_r2, r3_cmd):
        # the forged map is a State: on the sensing and command keys it is also the wrong type
        assert sum(counted.values()) == sum(sent.values()), counted
        assert counted["malformed"] == sent["malformed"]
        assert counted["checksum"] == sent["checksum"]
    assert r1_state_at_r2["version"] == 1 and r1_state_at_r2["non_finite"] == 1
    assert all(code == 0 for code in result.stats["orchestrator"]["exit_codes"].values())


def test_faulty_runs_replay_bit_for_bit_and_depend_on_the_seed() -> None:
    first = simulate(load_scenario(CONFIGS / "paper-4-agents.yaml", ["duration=8", FAULTS]))
    again = simulate(load_scenario(CONFIGS / "paper-4-agents.yaml", ["duration=8", FAULTS]))
    other = simulate(load_scenario(CONFIGS / "paper-4-agents.yaml",
                                   ["duration=8", FAULTS, "seed=1"]))
    for key, value in first.arrays().items():
        assert np.array_equal(value, again.arrays()[key]), key
    assert not np.array_equal(first.pose, other.pose)


KILL = ["process_events=[{action: kill, robot: r2, at: 4}]", "on_robot_loss.action=continue"]


@pytest.mark.parametrize("policy", [["on_robot_loss.command=stop"],
                                    ["on_robot_loss.command=hold", "on_robot_loss.hold_s=0.5"]],
                         ids=["stop", "hold"])
def test_a_killed_follower_is_survived_and_the_run_equals_the_reference(tmp_path,
                                                                        policy) -> None:
    """The nemesis kills r2 exactly at the step the world stops for; the world keeps its body
    (stopped, or after holding its last command) and the others go on without it; a path graph
    r1-r2-r3-r4 then falls apart, and the run says so."""
    s = load_scenario(CONFIGS / "paper-4-agents.yaml",
                      ["duration=8", "graph.edges=[[r1, r2], [r2, r3], [r3, r4]]",
                       *KILL, *policy])
    result = run_fleet(s, tmp_path / "run", show_progress=False)
    _assert_equal_to_sim(s, tmp_path / "run")
    orchestrator = result.stats["orchestrator"]
    (done,) = orchestrator["nemesis"]
    assert done["robot"] == "r2" and done["step"] == 160 and "SIGKILL" in done["result"]
    assert orchestrator["exit_codes"]["r2"] == -signal.SIGKILL
    assert all(orchestrator["exit_codes"][r] == 0 for r in ("world", "r1", "r3", "r4"))
    events = result.stats["processes"]["world"]["events"]
    assert {"step": 160, "t": 4.0, "event": "robot_lost", "robot": "r2"} in events
    assert {"step": 160, "event": "graph_disconnected",
            "components": [["r1"], ["r3", "r4"]]} in events
    with np.load(tmp_path / "run" / "trajectory.npz") as run:
        assert np.all(run["cmd"][160:, 1] == 0.0)           # r2 computes nothing any more
        moving = np.abs(np.diff(run["pose"][160:, 1, :2], axis=0)).max(axis=(1))
        hold_steps = 20 if "hold" in policy[0] else 0
        assert np.all(moving[hold_steps:] == 0.0)           # its body stops (after the hold)
        if hold_steps:
            assert moving[:hold_steps].max() > 0.0
        applied = run["cmd_applied"][:, 1]                   # what the world integrated
        assert np.all(applied[160:160 + hold_steps] == applied[159])
        assert np.all(applied[160 + hold_steps:] == 0.0)
    assert result.stats["processes"]["r3"]["steps"] == s.steps


def test_killing_a_robot_needs_the_continue_policy() -> None:
    from protocol.scenario.errors import ScenarioError
    with pytest.raises(ScenarioError, match="process_events: killing a robot needs"):
        load_scenario(CONFIGS / "paper-4-agents.yaml", KILL[:1])


def test_a_killed_robot_restarts_and_rejoins(tmp_path) -> None:
    s = load_scenario(CONFIGS / "paper-4-agents.yaml",
                      ["duration=7", "on_robot_loss.action=continue",
                       "process_events=[{action: kill, robot: r2, at: 2}, "
                       "{action: restart, robot: r2, at: 4}]"])
    result = run_fleet(s, tmp_path / "run", show_progress=False)
    _assert_equal_to_sim(s, tmp_path / "run")
    events = result.stats["processes"]["world"]["events"]
    assert [e["event"] for e in events if e.get("robot") == "r2"] == ["robot_lost",
                                                                     "robot_rejoined"]
    assert [(e["step"], e["robot"]) for e in events] == [(80, "r2"), (160, "r2")]
    nemesis = result.stats["orchestrator"]["nemesis"]
    assert [n["event"] for n in nemesis] == ["kill", "restart"]
    assert result.stats["orchestrator"]["exit_codes"]["r2"] == 0       # the restarted one
    assert result.stats["processes"]["r2"]["steps"] == s.steps - 160
    with np.load(tmp_path / "run" / "trajectory.npz") as run:
        assert np.all(run["cmd"][80:160, 1] == 0.0) and np.any(run["cmd"][160:, 1] != 0.0)
    for pid in _pids(tmp_path / "run").values():
        if pid != os.getpid():
            assert not _alive(pid)


FREEZE = ["duration=7", "on_robot_loss.action=continue", "on_robot_loss.command=hold",
          "process_events=[{action: freeze, robot: r2, at: 2}, {action: thaw, robot: r2, at: 4}]"]


def test_a_frozen_robot_is_noticed_by_its_lease_and_rejoins_when_thawed(tmp_path) -> None:
    """SIGSTOP at step 80: the world goes on once the lease has run out (the robot's body
    holds its command, then stops); SIGCONT at step 160: the robot rebuilds its session and
    rejoins with the memory it had, under network faults, equal to the reference run."""
    faulty = "faults=[{model: loss, probability: 0.2, kinds: [state, sense, cmd]}, " \
             "{model: latency, latency_ms: 60, jitter_ms: 30, kinds: [state, sense]}]"
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", [*FREEZE, faulty])
    result = run_fleet(s, tmp_path / "run", show_progress=False)
    _assert_equal_to_sim(s, tmp_path / "run")
    orchestrator = result.stats["orchestrator"]
    freeze, thaw = orchestrator["nemesis"]
    assert (freeze["event"], freeze["step"], thaw["event"], thaw["step"]) == \
        ("freeze", 80, "thaw", 160)
    assert "process state T" in freeze["result"] and "SIGCONT" in thaw["result"]
    assert thaw["wall"] - freeze["wall"] > 1.5          # the lease had to run out
    assert all(code == 0 for code in orchestrator["exit_codes"].values())   # r2 too
    events = result.stats["processes"]["world"]["events"]
    assert [(e["event"], e["step"]) for e in events] == [("robot_lost", 80),
                                                          ("robot_rejoined", 160)]
    assert result.stats["processes"]["r2"]["steps"] == s.steps - 80   # the same process
    # a thaw is not a restart: the robot comes back with its old memory
    restart = [*FREEZE[:3], "process_events=[{action: kill, robot: r2, at: 2}, "
               "{action: restart, robot: r2, at: 4}]", faulty]
    fresh = simulate(load_scenario(CONFIGS / "paper-4-agents.yaml", restart))
    with np.load(tmp_path / "run" / "trajectory.npz") as run:
        assert np.abs(run["pose"] - fresh.pose).max() > 1e-3


def test_an_interrupt_during_a_freeze_leaves_no_process(tmp_path) -> None:
    """The nemesis heals what it holds: a stopped robot is continued so it can be stopped.
    Its history is written as it goes: the freeze is on disk while r2 is frozen, and the
    interrupted run's history ends with the heal."""
    run, out = _start_fleet(tmp_path, "--set", "on_robot_loss.action=continue", "--set",
                            "process_events=[{action: freeze, robot: r2, at: 2}, "
                            "{action: thaw, robot: r2, at: 150}]")
    proc = run.proc
    pids = _pids(out)
    from orchestrator.run.history import read_history
    from protocol.shell import process_state

    def ops() -> list[tuple[str, str]]:
        return [(e["type"], e["action"]) for e in read_history(out / "history.jsonl")
                if e["event"] == "nemesis"]
    try:
        wait_for(lambda: process_state(pids["r2"]) == "T", 30, "r2 to be frozen")
        wait_for(lambda: ops() == [("invoke", "freeze"), ("ok", "freeze")], 5,
                  "the freeze in the history")
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=10)
    finally:
        os.killpg(proc.pid, signal.SIGKILL) if proc.poll() is None else None
    assert proc.returncode == 130
    wait_for(lambda: not any(_alive(p) for p in pids.values()), 5, "every process to exit")
    assert ops() == [("invoke", "freeze"), ("ok", "freeze"), ("invoke", "heal"), ("ok", "heal")]
    frozen = [e for e in read_history(out / "history.jsonl") if e["event"] == "nemesis"][1]
    assert (frozen["pid"], frozen["signal"], frozen["state"]) == (pids["r2"], "SIGSTOP", "T")


def test_realtime_process_faults_are_noticed_and_healed(tmp_path) -> None:
    """Realtime: the clock does not wait. A killed robot is lost at once, a frozen one when its
    lease runs out (2 s); the restarted and the thawed robot come back with their ready token
    and compute again."""
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", [
        "duration=10", "on_robot_loss.action=continue",
        "process_events=[{action: kill, robot: r2, at: 1.5}, {action: restart, robot: r2, "
        "at: 3}, {action: freeze, robot: r3, at: 3}, {action: thaw, robot: r3, at: 5.5}]"])
    result = run_fleet(s, tmp_path / "run", realtime=True, show_progress=False)
    events = {(e["event"], e["robot"]): e["t"] for e in
              result.stats["processes"]["world"]["events"] if "robot" in e}
    assert 1.5 <= events[("robot_lost", "r2")] < 2.0
    assert 3.0 + 1.5 <= events[("robot_lost", "r3")] < 3.0 + 3.0       # the 2 s lease
    assert 3.0 < events[("robot_rejoined", "r2")] < 8.0
    assert 5.5 <= events[("robot_rejoined", "r3")] < 8.0
    orchestrator = result.stats["orchestrator"]
    assert [n["event"] for n in orchestrator["nemesis"]] == ["kill", "restart", "freeze",
                                                             "thaw"]
    assert all(code == 0 for code in orchestrator["exit_codes"].values())
    back = round(events[("robot_rejoined", "r3")] / s.dt)
    with np.load(tmp_path / "run" / "trajectory.npz") as run:
        # both compute again after they are back, and a lost body stops (command policy stop)
        lost_r3 = round(events[("robot_lost", "r3")] / s.dt)
        away = run["pose"][lost_r3 + 1:back - 1, 2]
        assert np.all(away == away[0])
        frozen_unnoticed = run["pose"][round(3.0 / s.dt) + 2:lost_r3 - 2, 2, :2]
        assert np.abs(np.diff(frozen_unnoticed, axis=0)).max() > 0   # held its last command
        assert np.any(run["cmd"][back + 5:, 2] != 0.0) and np.any(run["cmd"][-40:, 1] != 0.0)
    assert result.stats["processes"]["r3"]["steps"] > 120 + 40


def test_realtime_runs_apply_the_same_fault_models(tmp_path) -> None:
    s = load_scenario(CONFIGS / "paper-3-line.yaml", [
        "duration=4", "faults=[{model: latency, latency_ms: 40, kinds: [state]}, "
        "{model: loss, probability: 0.3, kinds: [cmd]}, "
        "{model: duplication, probability: 0.5, kinds: [state]}, "
        "{model: loss, probability: 0.2, kinds: [sense]}, {model: sensor, noise_std_m: 0.01}]"])
    result = run_fleet(s, tmp_path / "run", realtime=True, show_progress=False)
    procs = result.stats["processes"]
    world = procs["world"]["faults_on_received"]
    commands = sum(procs["world"]["received"].values())
    assert 0.2 < world["dropped"] / commands < 0.4
    for rid in s.robot_ids:
        f = procs[rid]["faults_on_received"]
        states = sum(v for k, v in procs[rid]["received"].items() if k.endswith("/state"))
        assert f["delayed"] == states                       # every state got the latency
        senses = sum(v for k, v in procs[rid]["received"].items() if k.endswith("/sense"))
        assert 0.1 < f["dropped"] / senses < 0.3            # only sensing is lost
        assert f["sensor_noise"] > 0.5 * senses
        assert 0.35 < f["duplicated"] / states < 0.65
        # every copy that came due was applied once; what is missing is still in the delay
        # line at the stop: 40 ms of latency holds at most 2 steps per neighbour link
        in_flight = 2 * len(s.neighbours(rid)) + 1
        assert f["duplicated"] - in_flight <= f["duplicates_dropped"] <= f["duplicated"]
    # 40 ms of latency on a 25 ms period: the robots compute with stale neighbour states
    assert result.metrics["stale_input_periods"] > s.steps


@pytest.mark.parametrize("when", ["before the start", "mid-run"])
def test_no_process_outlives_a_sigkilled_orchestrator(tmp_path, when) -> None:
    """The orchestrator gets no chance to tear anything down. Before the start (the reviewer
    saw the world and robots run on for 36-43 s; here held there with `--hold`) and mid-run
    (held before step HELD_AT), every process it started leaves within 2 s of its death, and
    the world still saves what it had: exactly the steps before the hold."""
    out = tmp_path / "run"
    hold = ["--hold"] if when == "before the start" else ["--hold-at", str(HELD_AT)]
    run = WatchedRun(subprocess.Popen(
        [sys.executable, "-m", "orchestrator.cli", "run", str(CONFIGS / "paper-4-agents.yaml"),
         "--out", str(out), "--no-recording", "--no-figures", *hold], cwd=ROOT,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True))
    try:
        if when == "mid-run":
            assert run.wait_held(60) == HELD_AT
        else:
            run.wait_for_line("held before the start", "every process ready, held", 60)
            assert "world: started" not in (out / "logs" / "world.log").read_text()
        pids = {name: pid for name, pid in _pids(out).items() if name != "orchestrator"}
        assert len(pids) == 6                        # world, launcher, 4 robots
        killed = time.monotonic()
        os.killpg(run.proc.pid, signal.SIGKILL)
        run.wait(timeout=5)
        wait_for(lambda: not any(_alive(p) for p in pids.values()), 5,
                  "every process to go", what_else=lambda: sorted(
                      name for name, p in pids.items() if _alive(p)))
        assert time.monotonic() - killed < 2.0 + 0.5        # 0.5 s of polling slack
    finally:
        run.kill()
        for pid in _pids(out).values():
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
    # the launcher tore its robots down quietly (it wrote to a pipe nobody read any more)
    assert "Traceback" not in (out / "logs" / "launcher.log").read_text()
    if when == "mid-run":
        with np.load(out / "trajectory.npz") as saved:      # the world saved its steps
            assert saved["pose"].shape[0] == HELD_AT


def test_a_stopped_process_is_not_waited_for_at_the_end(tmp_path) -> None:
    """A process stopped from outside the run (SIGSTOP) can neither exit by itself nor act on
    SIGTERM: the end of a run kills it at once instead of waiting out the exit grace for it
    (a frozen robot held the end of a run 5-8 s after its loss was known). The process that
    is running is still given its grace and exits by itself."""
    from orchestrator.run.processes import spawn_process, stop_all
    from protocol.shell import process_state
    stopped = spawn_process("stopped", [sys.executable, "-c", "import time; time.sleep(60)"],
                            tmp_path / "stopped.log", bytes(32))
    polite = spawn_process("polite", [sys.executable, "-c", "import time; time.sleep(0.3)"],
                           tmp_path / "polite.log", bytes(32))
    try:
        os.kill(stopped.pid, signal.SIGSTOP)
        wait_for(lambda: process_state(stopped.pid) == "T", 10, "the process stopped")
        began = time.monotonic()
        stop_all([stopped, polite], grace_s=30.0)
        took = time.monotonic() - began
    finally:
        for p in (stopped, polite):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)
    assert stopped.poll() == -signal.SIGKILL
    assert polite.poll() == 0                  # it ended by itself, within its grace
    assert took < 30.0 / 2, took               # not the grace, which a stopped one cannot use


def test_a_paced_lockstep_run_takes_its_time_and_equals_the_reference(tmp_path) -> None:
    """`--pace 2`: 2 s of the 3-robot line take the world at least 1 s of wall time, however
    fast the machine (the pace is a floor: a slower machine only makes it longer), and the
    result is the reference bit for bit. A realtime run is not paced (refused)."""
    s = load_scenario(CONFIGS / "paper-3-line.yaml", ["duration=2"])
    result = run_fleet(s, tmp_path / "run", show_progress=False, pace=2.0)
    _assert_equal_to_sim(s, tmp_path / "run")
    assert result.stats["processes"]["world"]["wall_s"] >= 2.0 / 2 - s.dt / 2
    refused = subprocess.run([sys.executable, "-m", "orchestrator.cli", "run",
                              str(CONFIGS / "paper-3-line.yaml"), "--realtime", "--pace", "1",
                              "--out", str(tmp_path / "rt")], cwd=ROOT, capture_output=True,
                             text=True, timeout=60)
    assert refused.returncode == 2 and "a realtime run is at real time already" in \
        refused.stderr, refused.stderr
