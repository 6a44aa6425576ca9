"""Whether the world still answers, as the orchestrator sees it.

The world's liveliness token goes when its process exits, and also when the process is there
but does not answer for a Zenoh lease: frozen (SIGSTOP) or cut off. Its robots leave as soon as
they see the token go, each with an error exit of its own, so the run's error must name the
world, not them: once the token has gone while the process is still there, the world has
stopped answering at once if the kernel says its process is stopped, else if it has not
exited within `EXIT_GRACE_S` (a world that is ending takes a moment to close its session);
meanwhile no other process's exit is blamed. The first time the orchestrator learns that the
world is gone (its token went before it reported its end, its process exited, or it stopped
answering) `on_gone` is called: the robots over ROS 2 are stopped (`ros2_stop`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from orchestrator.run.processes import ProcessHandle

EXIT_GRACE_S = 2.0
"""How long a world whose token went may take to exit before it counts as not answering (its
session's close takes up to `protocol.shell.CLOSE_DEADLINE_S`)."""


class WorldWatch:
    """The world's token and process, and what the orchestrator does once it is gone."""

    def __init__(self, process: Callable[[], ProcessHandle | None]) -> None:
        """`process()`: the world's process, once it is spawned (else None)."""
        self.process = process
        self.on_gone: Callable[[], None] = lambda: None
        self.went_at: float | None = None
        """When its token went (monotonic; None while it is up)."""
        self.ended = False
        """It reported the end of the run (done or error): its leaving is no news."""
        self.gone = False
        self._lock = threading.Lock()

    def token(self, alive: bool) -> None:
        """The world's alive token came (True) or went."""
        self.went_at = None if alive else time.monotonic()
        if not alive and not self.ended:
            self._gone()

    def follow(self) -> None:
        """Once the world is spawned on this machine: a thread that waits on its process and
        calls `on_gone` the moment it exits. The token's loss and the orchestrator's next look
        can come late on a busy machine (0.9 s once), and a killed world's robots drive on
        until someone stops them."""
        popen = getattr(self.process(), "popen", None)
        if popen is not None:
            threading.Thread(target=self._await_exit, args=(popen,), name="world-exit",
                             daemon=True).start()

    def _await_exit(self, popen: Any) -> None:
        popen.wait()
        self._gone()

    def _gone(self) -> None:
        with self._lock:            # once, from whichever thread learns it first
            if self.gone:
                return
            self.gone = True
        self.on_gone()

    def silence(self) -> str | None:
        """Why the world no longer answers though its process is there, said as the run's
        error says it (None: it answers, has exited, or may still be exiting). An exited
        world is gone too: `on_gone` is called."""
        p = self.process()
        if p is None:
            return None
        if p.poll() is not None:
            self._gone()
            return None
        if self.went_at is None:
            return None
        remote = getattr(getattr(p, "host", None), "remote", False)
        stopped = not remote and p.state() == "T"
        waited = time.monotonic() - self.went_at
        if not stopped and waited <= EXIT_GRACE_S:
            return None
        self._gone()
        how = ("its process is stopped (SIGSTOP)" if stopped else
               f"its process is still there {waited:.1f} s later (frozen, or cut off)")
        return (f"the world (pid {p.pid}) stopped answering: its liveliness token lapsed and "
                f"{how}; see logs/world.log")

    def settling(self) -> bool:
        """Its token went a moment ago and its process is still there: it may be exiting, and
        the robots leaving because of it are not to blame."""
        p = self.process()
        return self.went_at is not None and p is not None and p.poll() is None and \
            time.monotonic() - self.went_at <= EXIT_GRACE_S
