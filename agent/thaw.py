"""Noticing a thaw: the robot process was continued after a SIGSTOP (the nemesis' freeze).

Python runs signal handlers in the main thread only, and a turn in Zenoh's thread may come
first: just after a thaw that thread delivers what the stale session had buffered while the
main thread waits for the GIL. The C-level handler writes the signal's number to the wake-up
pipe at once, so a turn reads it there."""

from __future__ import annotations

import os
import select
import signal
import time

THAW_GAP_S = 0.1
"""A turn asks the signal pipe for a thaw only this long after the last turn asked."""


class ThawWatch:
    def __init__(self) -> None:
        self.thawed = False        # set by the SIGCONT handler (`agent.process.main_agent`)
        self.fd: int | None = None    # the signal wake-up pipe's read end
        self.poll: select.poll | None = None
        self.last_turn = 0.0      # when `was_continued` was last asked (monotonic)

    def listen(self, fd: int) -> None:
        """Take the thaws from `fd`, the read end of the signal wake-up pipe."""
        self.fd = fd
        self.poll = select.poll()
        self.poll.register(fd, select.POLLIN)

    def was_continued(self) -> bool:
        """Whether a SIGCONT has come. Only after a gap since the last turn asked: a freeze
        lasts until the fleet has noticed it (a Zenoh lease), and a process continued sooner
        kept its session (the main thread's handler still sees it). Asked with poll, not by
        reading: a read of the empty pipe raised an OSError whose message was decoded from the
        locale each time (4 % of a robot's CPU)."""
        if self.thawed:
            return True
        now = time.monotonic()
        gap, self.last_turn = now - self.last_turn, now
        if gap > THAW_GAP_S:
            self.thawed = self.continued_since_asked()
        return self.thawed

    def continued_since_asked(self) -> bool:
        """Whether a SIGCONT's byte is in the signal pipe (taking what the pipe holds)."""
        if self.poll is None or not self.poll.poll(0):
            return False
        assert self.fd is not None
        try:
            return signal.SIGCONT in os.read(self.fd, 64)
        except BlockingIOError:         # another thread took the bytes first
            return False

    def rejoined(self) -> None:
        """The rejoin is done: this thaw's byte, if still in the pipe, is taken."""
        self.continued_since_asked()
        self.thawed = False
