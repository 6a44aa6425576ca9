"""The nemesis: carries out the scenario's process faults when the world asks for them.

The world sends a `NemesisOp` (protocol/messages.py) on its own key for each scheduled process
event; `Nemesis.request` admits it only if it names a scheduled event exactly (its index,
action, robot and step) and that event has not been carried out yet, then records the
operation as invoked, hands it to the handler of its action and records what the handler
returns, the completed operation. Histories are Jepsen's: `invoke` when an operation starts,
then `ok` (it happened) or `fail` (it did not: the process was already gone, a signal did not
take, a restart could not start). Every entry goes to the history (`history.jsonl`) as it
happens.

A handler is one small function, `(op, target) -> completed op`, over the handles of the
process it acts on and its host (`orchestrator.run.processes.Host`: a `LocalHost` on this machine or a
`RemoteHost` through its `fleet host` daemon): it acts and observes, nothing else. What the run
keeps about it (the robot is gone, it was restarted as another process, it is frozen) is
`Nemesis`' part, so the handlers can be tested against a fake host.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from orchestrator.run.processes import Host, ProcessHandle, describe_exit
from orchestrator.run.process_spec import ProcessSpec
from orchestrator.hosts.client import HostError
from protocol.rules.steps import step_of
from protocol.wire.messages import NemesisOp
from protocol.scenario.spec import Scenario

ACTIONS = ("kill", "restart", "freeze", "thaw")
KILL_WAIT_S = 2.0
"""How long a killed process gets to be reaped before the kill is recorded as failed."""
STATE_WAIT_S = 2.0
"""How long the kernel (or a remote host) gets to show a stopped process as stopped (T), or a
continued one as running, before the operation is recorded as failed."""


@dataclass(frozen=True)
class Op:
    """One operation of the nemesis as the history holds it."""

    type: str
    """invoke | ok | fail"""
    action: str
    """kill | restart | freeze | thaw, or heal (a frozen process continued at the end)"""
    robot: str
    step: int | None
    """The step it was asked for at (None: not asked for, e.g. a heal)"""
    index: int | None
    """The scheduled event it carries out (its index in the scenario's process_events)"""
    at: float | None
    """That event's scheduled time [s]"""
    wall: float | None
    """When the entry was made (orchestrator wall clock) [s]"""
    pid: int | None = None
    """The process acted on (a restart: the new one)"""
    signal: str | None = None
    """The signal sent, if any"""
    state: str | None = None
    """The process's state after it, as its host reads it (T: stopped; None: gone/unknown)"""
    result: str = ""
    """What was done, in words (as `stats.json` has it)"""
    process: ProcessHandle | None = field(default=None, compare=False, repr=False)
    """A restart's new process (for the run's bookkeeping, not in the history)"""

    def completed(self, type: str, **done: Any) -> "Op":
        return replace(self, type=type, wall=time.time(), **done)

    def line(self) -> dict[str, Any]:
        """The history entry."""
        return {"event": "nemesis", **{f.name: getattr(self, f.name) for f in fields(self)
                                       if f.name != "process"}}

    def stats_entry(self) -> dict[str, Any]:
        """The entry of `stats.json`'s `orchestrator.run.nemesis` (a shorter
        form than the history's)."""
        entry: dict[str, Any] = {"event": self.action, "robot": self.robot}
        if self.step is not None:
            entry["step"] = self.step
        return {**entry, "wall": self.wall, "result": self.result}


@dataclass(frozen=True)
class Target:
    """What a handler acts on."""

    robot: str
    process: ProcessHandle | None
    """The robot's current process (None: never started)"""
    host: Host
    """The host it is placed on (a restart starts the new process there)"""
    spec: ProcessSpec | None
    """Its spec as first launched (a restart joins the running fleet with it)"""
    log_path: Path
    """Where a restarted process's output goes"""
    key: bytes
    """The run key, handed to a restarted process"""


def _gone(target: Target) -> bool:
    return target.process is None or target.process.poll() is not None


def _already_gone(op: Op, target: Target) -> Op:
    return op.completed("fail", pid=target.process.pid if target.process else None,
                        result="already gone")


def kill(op: Op, target: Target) -> Op:
    """SIGKILL, then wait for the process to be reaped."""
    if _gone(target):
        return _already_gone(op, target)
    p = target.process
    assert p is not None
    p.send_signal(signal.SIGKILL)
    p.wait(KILL_WAIT_S)
    code = p.poll()
    if code is None:
        return op.completed("fail", pid=p.pid, signal="SIGKILL", state=p.state(),
                            result="still running")
    return op.completed("ok", pid=p.pid, signal="SIGKILL", result=describe_exit(code))


def restart(op: Op, target: Target) -> Op:
    """A new process of the robot, on its host, that joins the running fleet afresh."""
    if target.spec is None:
        return op.completed("fail", result="no spec to start it from")
    try:
        new = target.host.spawn(replace(target.spec, join=True), target.log_path, target.key)
    except (HostError, OSError) as err:
        return op.completed("fail", result=f"could not start: {err}")
    return op.completed("ok", pid=new.pid, state=None, result=f"restarted as pid {new.pid}",
                        process=new)


def _signal_and_wait(op: Op, target: Target, sig: signal.Signals, stopped: bool) -> Op:
    """Send `sig` and wait until the host shows the process stopped (or no longer stopped):
    a SIGSTOP takes effect asynchronously, and on a remote host the state is read through
    its daemon."""
    if _gone(target):
        return _already_gone(op, target)
    p = target.process
    assert p is not None
    p.send_signal(sig)
    deadline = time.monotonic() + STATE_WAIT_S
    while (state := p.state()) is not None and (state == "T") != stopped and \
            time.monotonic() < deadline:
        time.sleep(0.01)
    took = state is not None and (state == "T") == stopped
    return op.completed("ok" if took else "fail", pid=p.pid, signal=sig.name, state=state,
                        result=f"{sig.name} sent; process state {state or 'unknown'}")


def freeze(op: Op, target: Target) -> Op:
    """SIGSTOP: the process stays, but does nothing (the fleet notices by its lease)."""
    return _signal_and_wait(op, target, signal.SIGSTOP, stopped=True)


def thaw(op: Op, target: Target) -> Op:
    """SIGCONT: a frozen process goes on (and rejoins the fleet)."""
    return _signal_and_wait(op, target, signal.SIGCONT, stopped=False)


HANDLERS: dict[str, Callable[[Op, Target], Op]] = {
    "kill": kill, "restart": restart, "freeze": freeze, "thaw": thaw}


def refusal(s: Scenario, request: NemesisOp, done: set[int]) -> str | None:
    """Why the nemesis does not carry out a request (None: it does): an action that is not
    one (`malformed`), anything but a scheduled event named exactly, by its index, action,
    robot and step (`unscheduled`), or one already carried out (`repeated`)."""
    if request.action not in ACTIONS:
        return "malformed"
    if not 0 <= request.event < len(s.process_events):
        return "unscheduled"
    event = s.process_events[request.event]
    if (event.action, event.robot, step_of(event.at, s.dt)) != \
            (request.action, request.robot, request.step):
        return "unscheduled"
    if request.event in done:
        return "repeated"
    return None


@dataclass
class RunProcesses:
    """The nemesis' view of the run's processes: the launcher's own collections, shared, so a
    restart replaces the robot's process where the launcher looks for it."""

    processes: dict[str, ProcessHandle]
    gone: set[str]
    """Robots the run goes on without"""
    host_of: Callable[[str], Host]
    specs: dict[str, ProcessSpec]
    logs: Path
    key: bytes
    started: Callable[[str, int], None] = lambda name, pid: None
    """Called with (name, pid) for each process the nemesis starts (pids.json)"""

    def target(self, robot: str) -> Target:
        return Target(robot, self.processes.get(robot), self.host_of(robot),
                      self.specs.get(robot), self.logs / f"{robot}.restart.log", self.key)


class Nemesis:
    """Admits the world's requests, carries them out through the handlers and keeps what the
    run needs to know: `log` (stats.json's `orchestrator.run.nemesis`), `refused`, `killed`,
    `retired` (killed processes, reaped at the end) and `frozen`."""

    def __init__(self, s: Scenario, fleet: RunProcesses,
                 record: Callable[[dict[str, Any]], None] = lambda entry: None) -> None:
        self.scenario = s
        self.fleet = fleet
        self.record = record
        """Where each history entry goes as it is made (HistoryLog.append)"""
        self.done: set[int] = set()
        self.ops: list[Op] = []
        """Completed operations, in order"""
        self.log: list[dict[str, Any]] = []
        self.refused: list[dict[str, Any]] = []
        self.killed: list[str] = []
        self.retired: list[ProcessHandle] = []
        self.frozen: set[str] = set()

    def request(self, request: NemesisOp) -> Op | str:
        """Carry out the event a request names, or refuse it: the completed op, or the
        reason it was refused."""
        reason = refusal(self.scenario, request, self.done)
        if reason is not None:
            self.refuse(request, reason)
            return reason
        self.done.add(request.event)
        event = self.scenario.process_events[request.event]
        target = self.fleet.target(event.robot)
        acting_on = target.process.pid if target.process is not None and \
            event.action != "restart" else None          # a restart's pid is the new one's
        invoked = Op("invoke", event.action, event.robot, request.step, request.event,
                     event.at, time.time(), pid=acting_on)
        self.record(invoked.line())
        op = HANDLERS[event.action](invoked, target)
        self._keep(op)
        return op

    def refuse(self, request: NemesisOp, reason: str) -> None:
        entry = {"step": request.step, "reason": reason,
                 "detail": f"{request.action[:32]} {request.robot[:64]} (event {request.event})",
                 "wall": time.time()}
        self.refused.append(entry)
        self.record({"event": "nemesis_refused", **entry})

    def _keep(self, op: Op) -> None:
        """What the run keeps of a completed operation; then the history and the log."""
        fleet, robot = self.fleet, op.robot
        if op.action == "kill" and op.signal is not None:
            # sent to a live process: the robot is gone even if it was not reaped in time
            fleet.gone.add(robot)
            self.killed.append(robot)
            if (handle := fleet.processes.get(robot)) is not None:
                self.retired.append(handle)
        elif op.action == "restart" and op.process is not None:
            fleet.processes[robot] = op.process
            fleet.gone.discard(robot)
            fleet.started(f"{robot}.restart", op.process.pid)
        elif op.action == "freeze" and op.signal is not None:
            self.frozen.add(robot)
        elif op.action in ("thaw", "heal") and op.signal is not None:
            self.frozen.discard(robot)
        self.ops.append(op)
        self.log.append(op.stats_entry())
        self.record(op.line())

    def heal(self) -> None:
        """Undo what the nemesis still holds at the end: a frozen process is continued (it
        could not even act on a SIGTERM)."""
        for robot in sorted(self.frozen):
            invoked = Op("invoke", "heal", robot, None, None, None, time.time())
            self.record(invoked.line())
            handle = self.fleet.processes[robot]
            handle.send_signal(signal.SIGCONT)
            self._keep(invoked.completed("ok", pid=handle.pid, signal="SIGCONT",
                                         result="SIGCONT sent at the end of the run"))

    def exited(self, robot: str, code: int) -> None:
        """A robot process ended by itself (the run goes on without it): not the nemesis'
        doing, but `stats.json` has always listed it with the nemesis' operations."""
        entry = {"event": "process_exit", "robot": robot, "exit": describe_exit(code),
                 "wall": time.time()}
        self.log.append(entry)
        self.record(entry)


def in_process_ops(s: Scenario) -> list[Op]:
    """The operations the in-process engine (`fleet sim`) carries out: every scheduled event,
    at its step, by construction (it has no processes to signal)."""
    return [Op("ok", e.action, e.robot, step_of(e.at, s.dt), i, e.at, None,
               result="carried out by the in-process engine")
            for i, e in enumerate(s.process_events)]


def as_lines(ops: list[Op]) -> list[dict[str, Any]]:
    return [op.line() for op in ops]

