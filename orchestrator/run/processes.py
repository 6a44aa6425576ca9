"""Where robot processes run. A host can spawn a process, signal it and reap it.

`LocalHost` runs them on this machine, each in a process group of its own (so a signal reaches
the process and anything it started, and a Ctrl-C in the terminal reaches only the
orchestrator, which then tears the fleet down in order) within the orchestrator's session. Not
a session of its own: where the kernel groups scheduling by session (`sched_autogroup`), a busy
machine is shared equally between sessions, and the world, which does the work of every robot
in one process, got one robot's share (at 50 realtime robots it took twice the run's time for
its ticks). A host daemon on other machines implements the same small interface.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from orchestrator.run.launcher import RobotLauncher
from orchestrator.run.process_spec import ProcessSpec, command_line, process_args
from protocol.shell import process_state
from protocol.wire import keys


class ProcessHandle(Protocol):
    name: str
    pid: int

    def poll(self) -> int | None: ...
    def send_signal(self, sig: int) -> None: ...
    def wait(self, timeout: float) -> int | None: ...
    def state(self) -> str | None:
        """The kernel's one-letter state of the process (T: stopped), None if gone."""
        ...


class Host(Protocol):
    name: str

    def reserve(self, run: str, names: list[str]) -> dict[str, str]:
        """An endpoint of this host for each process name (where it will listen)."""
        ...

    def spawn(self, spec: ProcessSpec, log_path: Path, key: bytes) -> ProcessHandle:
        """Start the fleet process a spec describes (listening on its reserved endpoint) and
        hand it the run key on its standard input."""
        ...


@dataclass
class LocalProcess:
    name: str
    popen: subprocess.Popen
    log: object = field(repr=False)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def poll(self) -> int | None:
        code = self.popen.poll()
        if code is not None:
            self._close_log()
        return code

    def send_signal(self, sig: int) -> None:
        if self.popen.poll() is None:
            try:
                os.killpg(self.popen.pid, sig)
            except ProcessLookupError:
                pass

    def wait(self, timeout: float) -> int | None:
        try:
            code = self.popen.wait(timeout=max(timeout, 0.0))
        except subprocess.TimeoutExpired:
            return None
        self._close_log()
        return code

    def state(self) -> str | None:
        return process_state(self.popen.pid) if self.popen.poll() is None else None

    def _close_log(self) -> None:
        if not self.log.closed:  # type: ignore[attr-defined]
            self.log.close()  # type: ignore[attr-defined]


class LocalHost:
    """This machine, on loopback. Robots are forked by a launcher that has imported their code
    once (`orchestrator.run.launcher`: a fleet is ready several times sooner), started with the
    first robot and ended by `close`; `fork_robots=False` spawns each from scratch."""

    name = "local"
    address = "127.0.0.1"

    def __init__(self, fork_robots: bool = True) -> None:
        self.fork_robots = fork_robots
        self.launcher: RobotLauncher | None = None

    def reserve(self, run: str, names: list[str]) -> dict[str, str]:
        return {n: f"tcp/{self.address}:{p}" for n, p in zip(names, free_ports(len(names)))}

    def spawn(self, spec: ProcessSpec, log_path: Path, key: bytes) -> ProcessHandle:
        if spec.role != "agent" or not self.fork_robots:
            return spawn_process(spec.name, command_line(spec), log_path, key)
        args = process_args(spec)
        if self.launcher is None:
            self.launcher = RobotLauncher(log_path.parent / "launcher.log")
        return self.launcher.spawn(spec.name, args, log_path, key)

    def close(self) -> None:
        """End the launcher, after every robot (it stops any still running)."""
        if self.launcher is not None:
            self.launcher.close()
            self.launcher = None


def free_ports(count: int, address: str = "127.0.0.1") -> list[int]:
    """Distinct free TCP ports on `address` (held open together so none repeats)."""
    socks = []
    try:
        for _ in range(count):
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            sock.bind((address, 0))
            socks.append(sock)
        return [sock.getsockname()[1] for sock in socks]
    finally:
        for sock in socks:
            sock.close()


def spawn_process(name: str, argv: list[str], log_path: Path, key: bytes) -> LocalProcess:
    """Start one fleet process on this machine in its own process group (see above), output to
    its log, the run key on its standard input."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    log = open(log_path, "wb")
    # the child leaves when its parent is gone (protocol.shell.leave_when_orphaned); it is
    # told who that is, in case the parent dies before the child has looked
    env = dict(os.environ, PYTHONUNBUFFERED="1", FLEET_PARENT_PID=str(os.getpid()))
    popen = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=log,
                             stderr=subprocess.STDOUT, process_group=0, env=env)
    # the key goes through a pipe only this child holds: never on a command line, in the
    # environment or in a file (65 bytes fit in any pipe buffer, so this cannot block)
    assert popen.stdin is not None
    try:
        popen.stdin.write(key.hex().encode() + b"\n")
        popen.stdin.close()
    except BrokenPipeError:    # it died at once; its exit code and log will say why
        pass
    return LocalProcess(name, popen, log)


def describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exited with code {code}"


def exits_note(processes: dict[str, ProcessHandle], wait_s: float = 0.5) -> str:
    """Which processes have exited, giving a just-killed one a moment to be reaped."""
    deadline = time.monotonic() + wait_s
    while True:
        dead = [f"{'the world' if n == keys.WORLD else 'robot ' + n} (pid {p.pid}) "
                f"{describe_exit(code)}" for n, p in processes.items()
                if (code := p.poll()) is not None]
        if dead or time.monotonic() > deadline:
            return f"; {'; '.join(dead)}" if dead else ""
        time.sleep(0.02)


def stop_all(processes: list[ProcessHandle], grace_s: float = 1.0) -> None:
    """Wait up to grace_s for processes to exit by themselves, then SIGTERM, then SIGKILL. A
    process stopped by a signal (SIGSTOP from outside the run: the nemesis continues what it
    froze) cannot exit by itself nor act on SIGTERM: it is killed at once, not waited for."""
    for p in processes:         # local ones only: a remote one's state is a round trip
        remote = getattr(getattr(p, "host", None), "remote", False)
        if not remote and p.poll() is None and p.state() == "T":
            p.send_signal(signal.SIGKILL)
    deadline = time.monotonic() + grace_s
    for p in processes:
        p.wait(deadline - time.monotonic())
    alive = [p for p in processes if p.poll() is None]
    for p in alive:
        p.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + 0.5
    for p in alive:
        p.wait(deadline - time.monotonic())
    for p in alive:
        if p.poll() is None:
            p.send_signal(signal.SIGKILL)
            p.wait(1.0)
