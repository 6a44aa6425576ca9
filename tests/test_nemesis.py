"""The nemesis without a fleet: its handlers against a fake host, its admission rules, the
history it writes as it goes, and the NemesisOp message on the wire."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import pytest

from conftest import CONFIGS
from orchestrator.run import nemesis
from orchestrator.run.history import HistoryLog, end_lines, parse_history, read_history
from orchestrator.run.nemesis import RunProcesses, Nemesis, Op, Target, in_process_ops, refusal
from orchestrator.run.process_spec import ProcessSpec
from orchestrator.hosts.client import HostError
from protocol.wire import keys
from protocol.wire.messages import NemesisOp, Rejected, decode, encode, new_run_key
from protocol.scenario.loading import load_scenario

EVENTS = ["on_robot_loss.action=continue", "process_events=[{action: kill, robot: r2, at: 1}, "
          "{action: restart, robot: r2, at: 2}, {action: freeze, robot: r3, at: 2}, "
          "{action: thaw, robot: r3, at: 3}]"]


class FakeProcess:
    """A process as a host shows it: signals change its state as the kernel would, unless it
    is `stubborn` (the signal is sent but nothing happens)."""

    def __init__(self, pid: int, stubborn: bool = False) -> None:
        self.name, self.pid, self.stubborn = "r", pid, stubborn
        self.code: int | None = None
        self.run_state = "S"
        self.signals: list[int] = []

    def poll(self) -> int | None:
        return self.code

    def send_signal(self, sig: int) -> None:
        self.signals.append(sig)
        if self.stubborn or self.code is not None:
            return
        if sig == signal.SIGKILL:
            self.code = -signal.SIGKILL
        elif sig == signal.SIGSTOP:
            self.run_state = "T"
        elif sig == signal.SIGCONT:
            self.run_state = "S"

    def wait(self, timeout: float) -> int | None:
        return self.code

    def state(self) -> str | None:
        return None if self.code is not None else self.run_state


class FakeHost:
    name = "fake"

    def __init__(self, fail: bool = False) -> None:
        self.fail = fail
        self.spawned: list[tuple[ProcessSpec, Path, bytes]] = []

    def reserve(self, run: str, names: list[str]) -> dict[str, str]:
        return {}

    def spawn(self, spec: ProcessSpec, log_path: Path, key: bytes) -> FakeProcess:
        if self.fail:
            raise HostError("host fake did not answer 'spawn' in 5 s")
        self.spawned.append((spec, log_path, key))
        return FakeProcess(1000 + len(self.spawned))


def _spec(name: str) -> ProcessSpec:
    return ProcessSpec("run-1", name, "agent", ())


def _invoked(action: str, robot: str = "r2") -> Op:
    return Op("invoke", action, robot, 40, 0, 1.0, 0.0)


def _target(process: FakeProcess | None, host: FakeHost | None = None) -> Target:
    return Target("r2", process, host or FakeHost(), _spec("r2"), Path("logs/r2.restart.log"),
                  b"k" * 32)


@pytest.fixture(autouse=True)
def quick(monkeypatch) -> None:
    monkeypatch.setattr(nemesis, "STATE_WAIT_S", 0.05)


def test_kill_sends_sigkill_and_says_how_the_process_ended() -> None:
    p = FakeProcess(7)
    op = nemesis.kill(_invoked("kill"), _target(p))
    assert (op.type, op.signal, op.pid, op.result) == ("ok", "SIGKILL", 7, "killed by SIGKILL")
    assert p.signals == [signal.SIGKILL]
    assert (op.action, op.robot, op.step, op.index, op.at) == ("kill", "r2", 40, 0, 1.0)
    stubborn = nemesis.kill(_invoked("kill"), _target(FakeProcess(8, stubborn=True)))
    assert (stubborn.type, stubborn.result, stubborn.state) == ("fail", "still running", "S")
    gone = nemesis.kill(_invoked("kill"), _target(p))
    assert (gone.type, gone.signal, gone.result) == ("fail", None, "already gone")
    assert p.signals == [signal.SIGKILL]                     # nothing sent to a dead process


def test_restart_spawns_a_joining_process_on_the_robots_host() -> None:
    host = FakeHost()
    op = nemesis.restart(_invoked("restart"), _target(None, host))
    ((spec, log, key),) = host.spawned
    assert spec.join and spec.name == "r2" and log == Path("logs/r2.restart.log")
    assert key == b"k" * 32
    assert (op.type, op.pid, op.result) == ("ok", 1001, "restarted as pid 1001")
    assert op.process is not None and op.process.pid == 1001
    assert "process" not in op.line()                        # the handle is not history
    failed = nemesis.restart(_invoked("restart"), _target(None, FakeHost(fail=True)))
    assert failed.type == "fail" and "did not answer" in failed.result


def test_freeze_and_thaw_wait_for_the_state_the_host_shows() -> None:
    p = FakeProcess(9)
    frozen = nemesis.freeze(_invoked("freeze"), _target(p))
    assert (frozen.type, frozen.signal, frozen.state) == ("ok", "SIGSTOP", "T")
    assert frozen.result == "SIGSTOP sent; process state T"
    thawed = nemesis.thaw(_invoked("thaw"), _target(p))
    assert (thawed.type, thawed.signal, thawed.state) == ("ok", "SIGCONT", "S")
    assert thawed.result == "SIGCONT sent; process state S"
    ignored = nemesis.freeze(_invoked("freeze"), _target(FakeProcess(10, stubborn=True)))
    assert (ignored.type, ignored.state) == ("fail", "S")    # never showed as stopped
    assert nemesis.thaw(_invoked("thaw"), _target(None)).result == "already gone"


def test_only_a_scheduled_event_named_exactly_is_admitted_once() -> None:
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", ["duration=5", *EVENTS])

    def op(step: int, event: int, action: str, robot: str) -> NemesisOp:
        return NemesisOp(keys.WORLD, 1, 0.0, step, event, action, robot)

    assert refusal(s, op(40, 0, "kill", "r2"), set()) is None
    assert refusal(s, op(40, 0, "kill", "r2"), {0}) == "repeated"
    assert refusal(s, op(41, 0, "kill", "r2"), set()) == "unscheduled"      # another step
    assert refusal(s, op(40, 0, "kill", "r3"), set()) == "unscheduled"      # another robot
    assert refusal(s, op(40, 1, "kill", "r2"), set()) == "unscheduled"      # another event
    assert refusal(s, op(40, 0, "freeze", "r2"), set()) == "unscheduled"    # another action
    assert refusal(s, op(40, 9, "kill", "r2"), set()) == "unscheduled"      # no such event
    assert refusal(s, op(40, -1, "kill", "r2"), set()) == "unscheduled"
    assert refusal(s, op(40, 0, "explode", "r2"), set()) == "malformed"


def test_the_nemesis_records_each_operation_as_invoked_and_completed(tmp_path) -> None:
    """Against a fake fleet: the history is on disk after each request, each operation as
    `invoke` then its completion; the run's bookkeeping follows (a killed robot is gone, a
    restarted one replaced, a frozen one healed at the end)."""
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", ["duration=5", *EVENTS])
    processes = {r: FakeProcess(i + 1) for i, r in enumerate(s.robot_ids)}
    old_r2 = processes["r2"]
    gone: set[str] = set()
    started: list[tuple[str, int]] = []
    host = FakeHost()
    log = HistoryLog(tmp_path / "history.jsonl")
    n = Nemesis(s, RunProcesses(processes, gone, lambda robot: host, {r: _spec(r) for r in processes},
                         tmp_path / "logs", b"k" * 32, lambda name, pid: started.append(
                             (name, pid))), log.append)

    def ask(step: int, event: int, action: str, robot: str) -> Op | str:
        return n.request(NemesisOp(keys.WORLD, 1, 0.0, step, event, action, robot))

    kill = ask(40, 0, "kill", "r2")
    assert isinstance(kill, Op) and kill.type == "ok"
    written = read_history(tmp_path / "history.jsonl")      # already on disk, not at the end
    assert [(e["type"], e["action"]) for e in written] == [("invoke", "kill"), ("ok", "kill")]
    assert gone == {"r2"} and n.killed == ["r2"] and n.retired == [old_r2]
    assert ask(40, 0, "kill", "r2") == "repeated"
    assert ask(80, 1, "restart", "r2").type == "ok"
    assert processes["r2"] is not old_r2 and processes["r2"].pid == 1001 and gone == set()
    assert started == [("r2.restart", 1001)]
    assert host.spawned[0][1] == tmp_path / "logs" / "r2.restart.log"
    assert ask(80, 2, "freeze", "r3").type == "ok" and n.frozen == {"r3"}
    n.heal()                                                # the thaw never came
    assert n.frozen == set() and processes["r3"].state() == "S"
    n.exited("r4", 1)
    log.close()
    history = read_history(tmp_path / "history.jsonl")
    assert [(e["event"], e.get("type"), e.get("action")) for e in history] == [
        ("nemesis", "invoke", "kill"), ("nemesis", "ok", "kill"),
        ("nemesis_refused", None, None),
        ("nemesis", "invoke", "restart"), ("nemesis", "ok", "restart"),
        ("nemesis", "invoke", "freeze"), ("nemesis", "ok", "freeze"),
        ("nemesis", "invoke", "heal"), ("nemesis", "ok", "heal"),
        ("process_exit", None, None)]
    assert history[1]["signal"] == "SIGKILL" and history[0]["pid"] == history[1]["pid"] == 2
    assert history[3]["pid"] is None and history[4]["pid"] == 1001      # the new process
    assert history[2]["reason"] == "repeated" and n.refused[0]["reason"] == "repeated"
    # stats.json's orchestrator.run.nemesis keeps its format
    assert [(e["event"], e.get("step")) for e in n.log] == [
        ("kill", 40), ("restart", 80), ("freeze", 80), ("heal", None), ("process_exit", None)]
    assert set(n.log[0]) == {"event", "robot", "step", "wall", "result"}
    assert n.log[3]["result"] == "SIGCONT sent at the end of the run"
    assert n.log[4]["exit"] == "exited with code 1"


def test_the_in_process_engine_carries_out_every_scheduled_event_at_its_step() -> None:
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", ["duration=5", *EVENTS])
    assert [(op.type, op.action, op.robot, op.step, op.index, op.at)
            for op in in_process_ops(s)] == [
        ("ok", "kill", "r2", 40, 0, 1.0), ("ok", "restart", "r2", 80, 1, 2.0),
        ("ok", "freeze", "r3", 80, 2, 2.0), ("ok", "thaw", "r3", 120, 3, 3.0)]


def test_a_history_line_is_whole_or_left_out(tmp_path) -> None:
    """One write per line with O_APPEND: a crash can only cut the last line short, and a
    reader leaves that one out."""
    path = tmp_path / "history.jsonl"
    log = HistoryLog(path)
    log.append({"event": "a", "n": 1})
    log.append({"event": "b", "n": 2})
    assert path.read_text() == '{"event": "a", "n": 1}\n{"event": "b", "n": 2}\n'
    with open(path, "a") as f:
        f.write('{"event": "c", "n"')                        # a write cut short
    assert parse_history(path.read_text()) == [{"event": "a", "n": 1}, {"event": "b", "n": 2}]
    log.close()


def test_a_history_that_cannot_be_written_says_so_and_stops(tmp_path) -> None:
    (tmp_path / "not-a-folder").write_text("")
    log = HistoryLog(tmp_path / "not-a-folder" / "history.jsonl")
    log.append({"event": "a"})
    assert log.error is not None and "not-a-folder" in str(log.error.filename)
    first = log.error
    log.append({"event": "b"})                      # stopped: the first error is kept
    assert log.error is first


def test_end_lines_are_what_the_processes_reported() -> None:
    stats = {"processes": {"world": {"events": [
        {"step": 80, "t": 2.0, "event": "robot_lost", "robot": "r2"}]}},
        "links": [{"key": "k", "to": "r1", "sent": 1, "received": 1}],
        "orchestrator": {"exit_codes": {"world": 0}}}
    assert end_lines(stats) == [
        {"event": "world", "what": "robot_lost", "step": 80, "t": 2.0, "robot": "r2"},
        {"event": "messages", "links": stats["links"]},
        {"event": "processes", "exit_codes": {"world": 0}}]


def test_a_nemesis_op_round_trips_and_is_decoded_strictly() -> None:
    key = new_run_key()
    where = keys.nemesis("run-1")
    op = NemesisOp(keys.WORLD, 3, 1.5, 40, 0, "kill", "r2")
    assert decode(encode(op, key, where), NemesisOp, keys.WORLD, key, where) == op
    as_robot = decode(encode(NemesisOp("r2", 3, 1.5, 40, 0, "kill", "r2"), key, where),
                      NemesisOp, keys.WORLD, key, where)
    assert isinstance(as_robot, Rejected) and as_robot.reason == "sender"
    other_key = decode(encode(op, new_run_key(), where), NemesisOp, keys.WORLD, key, where)
    assert isinstance(other_key, Rejected) and other_key.reason == "auth"
    import msgpack
    from protocol.wire.messages import WIRE_VERSION, seal
    body = {"version": WIRE_VERSION, "type": "nemesis", "sender": "world", "seq": 1,
            "sent": 0.0, "step": 40, "event": "0", "action": "kill", "robot": "r2"}
    wrong = decode(seal(msgpack.packb(body), key, where), NemesisOp, keys.WORLD, key, where)
    assert isinstance(wrong, Rejected) and wrong.reason == "type"
    body["event"] = 0
    del body["robot"]
    short = decode(seal(msgpack.packb(body), key, where), NemesisOp, keys.WORLD, key, where)
    assert isinstance(short, Rejected) and short.reason == "shape"
    assert keys.nemesis("run-1") == "fleet/run-1/world/nemesis"
    assert json.loads(json.dumps(Op("ok", "kill", "r2", 1, 0, 0.1, 2.0).line()))["event"] == \
        "nemesis"


def test_the_start_waits_for_the_worlds_alive_token_as_well_as_every_ready_one() -> None:
    """The orchestrator hears the ready and the alive tokens through two subscriptions, each
    on a thread of its own, so the world's ready token can come first. It takes the world's
    reports and nemesis requests only while it has seen the world alive: the wait before the
    start lasts until it has, or a request put just after the start is refused as
    `sender_absent` (seen once, under load, in tests/test_intruders.py)."""
    from orchestrator.run.inbox import RunInbox
    from orchestrator.run.outcome import FleetError
    from protocol.session.transport import LivelinessChange

    s = load_scenario(CONFIGS / "paper-4-agents.yaml")
    run = "wait-ready"
    tokens = [LivelinessChange(keys.ready(run, who), True)
              for who in (keys.WORLD, *s.robot_ids)]
    tokens += [None, None, LivelinessChange(keys.alive(run, keys.WORLD), True), None]

    class Tokens:
        """A transport whose inbox holds those tokens, in that order."""
        polled = 0

        def poll(self, timeout: float):
            self.polled += 1
            return tokens.pop(0) if tokens else None

    transport = Tokens()
    inbox = RunInbox(s, run, transport, None, {}, set(), None, None, False,  # type: ignore
                     None)
    inbox.wait_ready({keys.WORLD, *s.robot_ids}, timeout=10.0)
    assert keys.WORLD in inbox.alive
    assert transport.polled == len(s.robot_ids) + 4       # not one poll before the world's

    # every ready token and no alive one: not started, and the error names the world
    tokens[:] = [LivelinessChange(keys.ready(run, who), True) for who in (keys.WORLD, *s.robot_ids)]
    inbox = RunInbox(s, run, Tokens(), None, {}, set(), None, None, False,  # type: ignore
                     None)
    with pytest.raises(FleetError, match=r"not connected: world$"):
        inbox.wait_ready({keys.WORLD, *s.robot_ids}, timeout=0.2)
