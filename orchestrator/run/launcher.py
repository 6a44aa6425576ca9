"""A robot launcher: one process that imports the robot's code once and forks each robot.

A robot process started from scratch spends most of its start-up importing (numpy, Zenoh,
msgspec, the scenario schema: about 0.3-0.4 s of CPU), and 100 of them on 2 cores queue for it.
The launcher imports all of it before any Zenoh session exists, then forks one child per robot
on request; each child runs exactly what `python -m agent` runs (`agent.__main__.main`) in a
session and process group of its own, its output in its log and the run key on its standard
input, so a forked robot is indistinguishable from a spawned one: its own OS process, signals
and `/proc` entry.

The launcher has one thread (forking a process with several would copy locks that other threads
hold). It talks to the orchestrator in JSON lines on its standard input and output:

- request `{"spawn": name, "argv": [...], "log": path, "key": hex}`, answered with
  `{"spawned": name, "pid": pid}` or `{"spawned": name, "error": why}`;
- report `{"exited": pid, "code": code}` when a child ends (its exit code, or minus the
  signal that ended it, as `subprocess` says).

When its standard input closes or its parent goes, it sends SIGTERM to every child still running
and leaves; each child also watches the launcher (`protocol.shell.leave_when_orphaned`), so no
robot outlives the orchestrator.
"""

from __future__ import annotations

import collections
import json
import os
import queue
import select
import selectors
import signal
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import IO, Any

CHILD_GRACE_S = 1.0
"""How long the launcher waits for its children after SIGTERM before it SIGKILLs them."""


def _child(request: dict[str, Any], launcher_pid: int, go: tuple[int, int]) -> None:
    """In the forked child: become the robot process the request names; never returns. It
    begins once the launcher has forked every robot asked for with it (`go` closes)."""
    code = 1
    try:
        os.close(go[1])              # the batch's go pipe ends when the launcher closes its end
        os.setpgid(0, 0)             # its own group, as a spawned process has (`hosts`); the
        signal.set_wakeup_fd(-1)     # launcher sets it too, whichever of the two runs first
        for sig in (signal.SIGCHLD, signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, signal.SIG_DFL)
        log = os.open(request["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(log, 1)
        os.dup2(log, 2)
        os.close(log)
        key_in, key_out = os.pipe()  # the key on its standard input, as `spawn_process` does
        os.write(key_out, request["key"].encode("ascii") + b"\n")
        os.close(key_out)
        os.dup2(key_in, 0)
        os.read(go[0], 1)            # until the launcher has forked the whole batch
        os.closerange(3, 4096)       # the launcher's pipes and selector are not the robot's
        os.environ["FLEET_PARENT_PID"] = str(launcher_pid)
        from agent.__main__ import main
        code = main(list(request["argv"]))
    except SystemExit as done:       # argparse's errors and --help
        code = done.code if isinstance(done.code, int) else 1
    except KeyboardInterrupt:
        code = 130
    except BaseException:  # noqa: B902 (whatever it was goes to the log, then the exit code)
        traceback.print_exc()
        code = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


class _Launcher:
    def __init__(self, parent: int) -> None:
        self.parent = parent
        self.pid = os.getpid()
        self.children: set[int] = set()
        self.buffer = b""
        self.orchestrator_gone = False

    def say(self, message: dict[str, Any]) -> None:
        """A line to the orchestrator; once it is gone (its end of the pipe closed: it was
        killed), nothing more, and the launcher tears down quietly."""
        if self.orchestrator_gone:
            return
        try:
            os.write(1, json.dumps(message).encode() + b"\n")
        except BrokenPipeError:
            self.orchestrator_gone = True

    def spawn(self, request: dict[str, Any], go: tuple[int, int]) -> None:
        name = str(request.get("spawn", ""))
        argv = list(request.get("argv", []))
        if "--scenario" in argv[:-1]:     # parsed here once, not in every robot
            from protocol.scenario.errors import ScenarioError
            from protocol.scenario.loading import remember_scenario
            try:
                remember_scenario(argv[argv.index("--scenario") + 1])
            except ScenarioError:
                pass                       # the robot says what is wrong with it
        try:
            pid = os.fork()
        except OSError as err:
            self.say({"spawned": name, "error": f"fork: {err.strerror}"})
            return
        if pid == 0:
            _child(request, self.pid, go)
        # answered once the child leads its own group: a signal sent to the group at once (a
        # kill right after the start) must not miss it. Set here as well as in the child (the
        # usual way to close that race), so that the answer does not wait until the child is
        # scheduled: with 100 robots starting on 2 cores, that wait was most of each spawn.
        try:
            os.setpgid(pid, pid)
        except ProcessLookupError:   # it has already ended (the reaper reports it)
            pass
        self.children.add(pid)
        self.say({"spawned": name, "pid": pid})

    def reap(self) -> None:
        while self.children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                return
            if pid == 0:
                return
            self.children.discard(pid)
            self.say({"exited": pid, "code": os.waitstatus_to_exitcode(status)})

    def read_requests(self) -> bool:
        """Every whole request line waiting on standard input, and those that come while it
        forks; False at its end. The robots of one such batch begin together, once all are
        forked: a child that began at once would take the CPU from the forks still to come
        (100 robots starting on 2 cores made each fork of the launcher wait 25-35 ms)."""
        go = os.pipe()
        try:
            while True:
                chunk = os.read(0, 65536)
                if not chunk:
                    return False
                self.buffer += chunk
                *lines, self.buffer = self.buffer.split(b"\n")
                for line in lines:
                    if line.strip():
                        self.spawn(json.loads(line), go)
                if not select.select([0], [], [], 0)[0]:
                    return True
        finally:
            os.close(go[0])
            os.close(go[1])            # the batch begins

    def stop_children(self) -> None:
        for pid in self.children:
            try:
                os.killpg(pid, signal.SIGTERM)
            except (ProcessLookupError, PermissionError):
                pass
        deadline = time.monotonic() + CHILD_GRACE_S
        while self.children and time.monotonic() < deadline:
            self.reap()
            time.sleep(0.02)
        for pid in self.children:
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass

    def run(self) -> int:
        from protocol.shell import PARENT_POLL_S
        wake_in, wake_out = os.pipe()
        os.set_blocking(wake_in, False)
        os.set_blocking(wake_out, False)
        signal.signal(signal.SIGCHLD, lambda *_: None)    # wakes the select below
        signal.set_wakeup_fd(wake_out)
        selector = selectors.DefaultSelector()
        selector.register(0, selectors.EVENT_READ, "requests")
        selector.register(wake_in, selectors.EVENT_READ, "wake")
        self.say({"ready": self.pid})
        try:
            while os.getppid() == self.parent and not self.orchestrator_gone:
                for event, _ in selector.select(PARENT_POLL_S):
                    if event.data == "wake":
                        try:
                            os.read(wake_in, 4096)
                        except BlockingIOError:
                            pass
                    elif not self.read_requests():
                        return 0
                self.reap()
            return 0
        except KeyboardInterrupt:
            return 130
        finally:
            self.stop_children()


READY_TIMEOUT_S = 60.0
"""How long the orchestrator waits for the launcher's imports and each fork's answer."""


class LauncherError(RuntimeError):
    """The launcher could not be started or did not answer."""


class RobotLauncher:
    """The orchestrator's end: starts the launcher process and hands out `LaunchedProcess`
    handles, whose exit codes come from the launcher's reports (read by one thread here)."""

    def __init__(self, log_path: Path) -> None:
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(log_path, "wb")
        env = dict(os.environ, PYTHONUNBUFFERED="1", FLEET_PARENT_PID=str(os.getpid()))
        self.popen = subprocess.Popen([sys.executable, "-m", "orchestrator.run.launcher"],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      stderr=self._log, process_group=0, env=env)
        self.pid = self.popen.pid
        self._answers: queue.SimpleQueue[dict[str, Any]] = queue.SimpleQueue()
        self._exits: dict[int, int] = {}
        self._ended = threading.Condition()
        self._gone = False
        self._lock = threading.Lock()
        self._unanswered: collections.deque[LaunchedProcess] = collections.deque()
        """Handles whose spawn was asked for and not yet answered, in the order asked (the
        launcher answers in that order)."""
        assert self.popen.stdout is not None
        threading.Thread(target=self._read, args=(self.popen.stdout,), daemon=True,
                         name="launcher-reports").start()
        self._answer("ready")

    def _read(self, reports: IO[bytes]) -> None:
        for line in reports:
            try:
                report = json.loads(line)
            except ValueError:
                continue
            if "exited" in report:
                with self._ended:
                    self._exits[int(report["exited"])] = int(report["code"])
                    self._ended.notify_all()
            else:
                self._answers.put(report)
        with self._ended:
            self._gone = True
            self._ended.notify_all()
        self._answers.put({})

    def _answer(self, kind: str) -> dict[str, Any]:
        if self._gone and self._answers.empty():     # nothing more will come
            raise LauncherError(f"the robot launcher ended (see {self._log.name})")
        try:
            answer = self._answers.get(timeout=READY_TIMEOUT_S)
        except queue.Empty:
            raise LauncherError(f"the robot launcher gave no answer in {READY_TIMEOUT_S:.0f} s "
                                f"(see {self._log.name})") from None
        if kind not in answer:
            raise LauncherError(f"the robot launcher ended (see {self._log.name})")
        return answer

    def spawn(self, name: str, argv: list[str], log_path: Path, key: bytes
              ) -> "LaunchedProcess":
        """Fork the robot `python -m agent <argv>` would start; output to `log_path`. The
        answer is read when the handle's pid is first asked for, so that the spawns of a
        fleet go out one after the other without each waiting for its answer (with 100 robots
        starting on 2 cores, that round trip was 20 ms a robot)."""
        log_path.parent.mkdir(parents=True, exist_ok=True)
        request = {"spawn": name, "argv": argv, "log": str(log_path), "key": key.hex()}
        handle = LaunchedProcess(name, self)
        with self._lock:
            assert self.popen.stdin is not None
            try:
                self.popen.stdin.write(json.dumps(request).encode() + b"\n")
                self.popen.stdin.flush()
            except BrokenPipeError:
                raise LauncherError(f"the robot launcher ended (see {self._log.name})") from None
            self._unanswered.append(handle)
        return handle

    def pid_of(self, handle: "LaunchedProcess") -> int:
        """The pid the launcher answered for `handle` (reading the answers up to it); a
        LauncherError if it could not fork it or has ended."""
        with self._lock:
            while handle.forked is None:
                first = self._unanswered.popleft()
                try:
                    answer = self._answer("spawned")
                except LauncherError as err:
                    first.forked = err
                    continue
                first.forked = LauncherError(f"{first.name}: {answer['error']}") \
                    if "error" in answer else int(answer["pid"])
        if isinstance(handle.forked, LauncherError):
            raise handle.forked
        return handle.forked

    def exit_code(self, pid: int, timeout: float = 0.0) -> int | None:
        """The child's exit code once it has ended (waiting up to `timeout`). If the launcher
        itself is gone, a child that is gone too counts as killed (nobody could reap it)."""
        deadline = time.monotonic() + timeout
        with self._ended:
            while pid not in self._exits:
                if self._gone:
                    from protocol.shell import process_state
                    return -signal.SIGKILL if process_state(pid) in (None, "Z") else None
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._ended.wait(remaining)
            return self._exits[pid]

    def close(self) -> None:
        """End the launcher (it stops any child still running first)."""
        if self.popen.poll() is None:
            try:
                assert self.popen.stdin is not None
                self.popen.stdin.close()
            except OSError:
                pass
            try:
                self.popen.wait(CHILD_GRACE_S + 2.0)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        self._log.close()


class LaunchedProcess:
    """A robot the launcher forked: the `orchestrator.run.processes.ProcessHandle` of a spawned one."""

    def __init__(self, name: str, launcher: RobotLauncher) -> None:
        self.name, self.launcher = name, launcher
        self.forked: int | LauncherError | None = None
        """The launcher's answer: the pid, or why it could not fork (None: not read yet)."""

    @property
    def pid(self) -> int:
        return self.forked if isinstance(self.forked, int) else self.launcher.pid_of(self)

    def poll(self) -> int | None:
        return self.launcher.exit_code(self.pid)

    def wait(self, timeout: float) -> int | None:
        return self.launcher.exit_code(self.pid, max(timeout, 0.0))

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            try:
                os.killpg(self.pid, sig)
            except ProcessLookupError:
                pass

    def state(self) -> str | None:
        from protocol.shell import process_state
        return process_state(self.pid) if self.poll() is None else None


def _interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def main() -> int:
    parent = int(os.environ.get("FLEET_PARENT_PID", "0") or 0) or os.getppid()
    signal.signal(signal.SIGTERM, _interrupt)
    signal.signal(signal.SIGINT, _interrupt)
    # everything a robot imports, once, before any Zenoh session exists (see the module's doc)
    import agent.__main__  # noqa: F401
    import agent.process  # noqa: F401
    import protocol.scenario.loading  # noqa: F401
    import protocol.session.params  # noqa: F401
    import protocol.session.tls_files  # noqa: F401
    return _Launcher(parent).run()


if __name__ == "__main__":
    sys.exit(main())
