"""A `fleet run` (or any command) whose stderr a thread reads as it comes, so that a test waits
for what the run says (its first step, `held before step K`, a host lost) instead of betting on
how fast the machine runs it, and still has all of stderr at the end."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import threading
import time

STEPPED_LINE = re.compile(r"^\s+[1-9]\d*/\d+ steps ")
"""A plain progress line of `fleet run` off a terminal once the world has done a step."""
HELD_LINE = re.compile(r"^fleet run: held before step (\d+)")
RELEASED_LINE = re.compile(r"^fleet run: released at step (\d+)")


class WatchedRun:
    """`proc`'s stderr (or `stream`, another of its text pipes) read line by line in a thread;
    waits fail naming what was waited for, with what it said so far."""

    def __init__(self, proc: subprocess.Popen, stream=None) -> None:
        self.proc = proc
        self.stream = stream if stream is not None else (proc.stderr or proc.stdout)
        self.lines: list[str] = []
        self._changed = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.stream is not None
        for line in self.stream:
            with self._changed:
                self.lines.append(line)
                self._changed.notify_all()
        with self._changed:
            self._changed.notify_all()

    def stderr(self) -> str:
        return "".join(self.lines)

    def mark(self) -> int:
        """How many lines have come so far (a wait `since` it looks only at later ones)."""
        with self._changed:
            return len(self.lines)

    def wait_for_line(self, pattern: re.Pattern | str, what: str, timeout: float = 120.0,
                      since: int = 0) -> re.Match:
        """The first line (from line `since`) that matches; fails if the run ends or `timeout`
        s pass first, naming `what`."""
        if isinstance(pattern, str):
            pattern = re.compile(pattern)
        deadline = time.monotonic() + timeout
        seen = since
        with self._changed:
            while True:
                for line in self.lines[seen:]:
                    found = pattern.search(line)
                    if found:
                        return found
                seen = len(self.lines)
                if not self._reader.is_alive():
                    raise AssertionError(f"the run ended ({self.proc.poll()}) before {what}: "
                                         f"{self.stderr()}")
                if time.monotonic() > deadline:
                    raise AssertionError(f"timed out after {timeout} s waiting for {what}: "
                                         f"{self.stderr()}")
                self._changed.wait(0.1)

    def wait_until_stepped(self, timeout: float = 120.0) -> None:
        """Until a progress line says the world has done a step (needs a run without
        `--quiet`)."""
        self.wait_for_line(STEPPED_LINE, "the world's first step", timeout)

    def wait_held(self, timeout: float = 120.0, since: int = 0) -> int:
        """Until the run says it is held; the step it is held before."""
        return int(self.wait_for_line(HELD_LINE, "the run held", timeout, since).group(1))

    def release(self) -> None:
        """SIGUSR1 to the orchestrator (a held run goes on; a running one is held). Wait for
        its effect before the next: the kernel merges a signal sent while one is pending."""
        self.proc.send_signal(signal.SIGUSR1)

    def wait(self, timeout: float) -> int:
        """Its exit code once it has ended, with all of stderr read."""
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"the run did not end within {timeout} s: {self.stderr()}")
        self._reader.join(10)
        return code

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)
